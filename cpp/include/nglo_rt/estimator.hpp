// The whole pipeline behind one object: NGL (oriented field), the side rule, then GVO on every
// point, sharing one kd-tree, one thread pool and one onnxruntime session.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include "nglo_rt/cancel.hpp"
#include "nglo_rt/export.h"
#include "nglo_rt/ngl.hpp"

namespace nglo {

struct NGLO_API EstimatorOptions {
  std::string model_dir;            // holds gvo.onnx (needed when refine)
  std::string onnxruntime_library;  // path of libonnxruntime.so; "" = the loader's search path
  int num_threads = 0;              // <= 0: all hardware threads; at most kMaxThreads
  bool refine = true;               // false: NGL's normals alone (no model is loaded)
  NglOptions ngl;                   // its seed is ignored: each call brings its own
};

// How the side of the normals is chosen.
enum class Orient {
  Auto,       // closed clouds outward; open ones by the documented rule (see EstimateInfo)
  Outward,    // closed surfaces: away from the enclosed inside
  Direction,  // towards EstimateOptions::direction (terrain: (0, 0, 1), "up")
  Viewpoint,  // towards the sensor: one position for all points, or one per point
};

// Clouds of more points than EstimateOptions::tile_points are estimated tile by tile.
constexpr std::size_t kDefaultTilePoints = 2000000;
constexpr std::size_t kMinTilePoints = 10000;  // the smallest limit accepted (0: never tile)

struct NGLO_API EstimateOptions {
  std::uint64_t seed = 0;
  Orient orient = Orient::Auto;
  double direction[3] = {0, 0, 1};    // Orient::Direction: any non-zero vector
  const double* viewpoints = nullptr;  // Orient::Viewpoint: 1 x 3 or n x 3, the cloud's units
  std::size_t viewpoint_count = 0;     // 1 or n
  // Above this many points the cloud is cut into spatial tiles of at most this many points (plus
  // an overlap margin), estimated one after another, and their sides reconciled (docs/design.md,
  // "Tiles"). 0: never tile; otherwise at least kMinTilePoints. Clouds at or below the limit are
  // estimated whole.
  std::size_t tile_points = kDefaultTilePoints;
  // Polled on the calling thread every few milliseconds; returning true ends the call with
  // nglo::Cancelled.
  std::function<bool()> interrupted;
};

// What the side rule decided.
enum class SideRule {
  Outward,    // closed (or too noisy to tell, not terrain-like): extreme points face away
  Up,         // an open, terrain-like sheet: towards +z
  Bulge,      // an open surface of an object: towards the side it bulges to (convex side)
  View,       // one open view of an object (a range image): every normal towards the viewer
  Direction,  // as asked
  Viewpoint,  // as asked
  Inward,     // a scene seen from within (a street, a room without its ceiling): the inside the
              // ray check found is open to the sky; normals face into it
};

// Wall-clock seconds of the pipeline's stages besides NGL's (EstimateInfo::ngl.seconds).
struct NGLO_API EstimateSeconds {
  double index = 0;        // validation, scaling and the kd-tree
  double gvo_fits = 0;     // GVO's multi-scale plane fits
  double gvo_network = 0;  // the GVO network (onnxruntime) and the blend
  double side = 0;         // the side rule
  double total = 0;
};

struct NGLO_API EstimateInfo {
  SideRule side = SideRule::Outward;
  bool closed = false;            // the ray check found an inside (>= half its rays decided),
                                  // unless a terrain-like cloud is open to the sky (design.md)
  bool parity_checked = false;    // the ray check ran (not on clouds noisier than their spacing)
  double rays_decided = 0;        // share of rays whose parity decided (closed: >= 0.5)
  double vertical_share = 0;      // share of normals within 30 deg of the z axis
  double turned = 0;              // share of normals the side rule turned round point by point
  double sheet_turned = 0;        // open clouds: share turned to make each connected sheet agree
  std::size_t tiles = 1;          // tiles the cloud was estimated in (1: whole)
  std::size_t largest_tile = 0;   // points of the largest tile with its margin (whole: n)
  double tiles_turned = 0;        // tiled: share of points whose tile the reconciliation turned
  NglReport ngl;
  EstimateSeconds seconds;
};

NGLO_API const char* side_rule_name(SideRule rule);

class TiledPlan;
class TileReconciler;
struct TileJob;
struct TileReport;

class NGLO_API Estimator {
 public:
  explicit Estimator(const EstimatorOptions& options);
  ~Estimator();
  Estimator(const Estimator&) = delete;
  Estimator& operator=(const Estimator&) = delete;

  int num_threads() const;
  bool refine() const;
  std::size_t min_points() const;  // 512 with refine, else 16

  // Oriented unit normals (n x 3 float32) of n points (n x 3 float64) in input order and, if not
  // null, a confidence in [0, 1] per point (needs refine). Deterministic for a given seed and
  // thread count; safe to call from several threads at once.
  EstimateInfo estimate(const double* points, std::size_t n, const EstimateOptions& options,
                        float* normals, float* confidence = nullptr) const;

  // The steps of a tiled estimate, for running one cloud's tiles elsewhere (nglo_rt/tiled.hpp):
  // the plan (n > options.tile_points > 0; the checks of estimate), and one tile's normals
  // (m x 3) and confidence (m, if not null) for its rows (TiledPlan::tile_rows, m x 3 float64).
  // An estimator with the same thread count, refine and NGL options gives the same bits.
  TiledPlan plan_tiles(const double* points, std::size_t n, const EstimateOptions& options) const;
  TileReport estimate_tile(const TileJob& job, const double* points, std::size_t m,
                           float* normals, float* confidence = nullptr,
                           const std::function<bool()>& interrupted = {}) const;

 private:
  friend class TileReconciler;
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace nglo
