// NGL: a per-cloud MLP f: R^3 -> R whose normalised gradient gives consistently oriented normals.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "nglo_rt/export.h"

namespace nglo {

// A ReLU MLP 3 -> width x depth -> 1 with its parameters in one flat float vector, laid out
// layer by layer as W (out x in, row-major) then b (out).
struct NGLO_API MlpShape {
  int width = 64;
  int depth = 3;  // hidden layers
  std::size_t parameter_count() const;
};

// Fitting settings. The cloud is normalised first (bounding-box centre, largest extent 1), so
// none of these depends on the input's units.
struct NGLO_API NglOptions {
  MlpShape shape;
  int steps = 1200;          // Adam steps
  int batch = 1024;          // queries per step (clouds under 16k points use max(256, n/16))
  int k_target = 32;         // neighbours averaged into each query's target vector
  int k_sigma = 50;          // query jitter sigma = distance to this neighbour
  double queries_per_point = 1.0;  // size of the precomputed query pool, relative to N
  double learning_rate = 3e-3;     // decays by cosine to 5 % over the run
  double init_radius = 0.3;        // geometric initialisation: f starts as |x| - r
  // What the normals' direction comes from: the field's gradient itself, or (default) the local
  // multi-scale PCA axis, turned to the side the gradient points to. The field is smooth and
  // coarse; the PCA axis is accurate where the surface is resolved (ablation in docs/benchmarks.md).
  bool gradient_axis = false;
  // After the global outward vote, turn round the patches that rays say face inward (thin parts
  // the smooth field gets wrong; see ray_parity.hpp).
  bool ray_parity = true;
  std::uint64_t seed = 0;
};

// Wall-clock seconds of NGL's stages (for profiles; the results never depend on them).
struct NGLO_API NglSeconds {
  double neighbours = 0;  // one self-kNN pass: jitter sigma, multi-scale PCA axes, parity rows
  double queries = 0;     // the query pool and its kNN targets
  double fit = 0;         // the Adam steps
  double field = 0;       // the field's gradient at every point
  double side = 0;        // the outward vote and the ray-parity check
};

struct NGLO_API NglReport {
  double first_loss = 0, last_loss = 0;  // mean loss over the first / last 5 % of steps
  bool flipped = false;                  // the field's sign was reversed to face outward
  double outward_vote = 0;               // support for the chosen side, in [0, 1]
  double parity_flipped = 0;             // share of points the ray-parity check turned round
  bool parity_scattered = false;         // points lie >= 0.45 spacings off their surface (16
                                         // nearest): no point-by-point turns (ray_parity.hpp)
  bool parity_checked = false;           // the check ran (not on scattered clouds noisier than
                                         // their spacing)
  double parity_decided = 0;             // share of its rays whose parity decided a side
  bool closed = false;                   // enough rays decided: the cloud encloses an inside
  NglSeconds seconds;
};

// Oriented unit normals (n x 3 float32) for n points (n x 3 float64): grad f / |grad f| at each
// point, with the global sign chosen so that the extreme points of the cloud face away from it.
// Deterministic for given options; independent of num_threads.
NGLO_API NglReport ngl_normals(const double* points, std::size_t n, const NglOptions& options,
                               int num_threads, float* normals);

// Low-level access for tests and ablations ------------------------------------------------------

// f and grad f at m points (m x 3 float32) for the given parameters.
NGLO_API void mlp_eval(const MlpShape& shape, const float* params, const float* x, std::size_t m,
                       float* f, float* grad);

// Mean NGL loss over m queries, || f(q) grad f(q)/|grad f(q)| - t(q) ||, and its gradient with
// respect to the parameters (same layout as params). t: m x 3 target vectors.
NGLO_API double mlp_loss_and_gradient(const MlpShape& shape, const float* params, const float* q,
                                      const float* targets, std::size_t m, float* param_grad);

// The ray-parity side check ngl_normals runs last (options.ray_parity): turns round, in place,
// the patches of n x 3 unit normals that rays through the cloud's occupancy say face inward.
// Runs until a pass turns nothing (at most 3 passes). Returns how many normals changed side.
// Needs at least 9 points.
NGLO_API std::size_t turn_inward_patches(const double* points, std::size_t n, int num_threads,
                                         float* normals);

// The geometric initialisation used by ngl_normals.
NGLO_API std::vector<float> mlp_initial_parameters(const MlpShape& shape, double radius,
                                                   std::uint64_t seed);

}  // namespace nglo
