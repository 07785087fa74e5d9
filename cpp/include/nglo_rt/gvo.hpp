// GVO refinement and the whole pipeline (NGL, then GVO on every point), run by onnxruntime.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "nglo_rt/export.h"
#include "nglo_rt/knn.hpp"
#include "nglo_rt/ngl.hpp"

namespace nglo {

// Runtime settings of the shipped model. The defaults are the ones it was trained and tuned for
// (its card, models/gvo_card.json, records the same values; a test checks they agree).
struct NGLO_API GvoOptions {
  std::string model_dir;            // holds gvo_encoder.onnx and gvo_head.onnx
  std::string onnxruntime_library;  // path of libonnxruntime.so; "" = the loader's search path
  // Patch levels (PatchBuilder): counts[l] nearest points of a 1/factors[l] subsample.
  std::vector<std::size_t> counts{32, 16, 16}, factors{1, 8, 64};
  std::size_t candidates = 16;      // vectors scored per point
  double spread_deg = 30.0;         // their cap's half-angle around the weighted-plane normal
  double score_power = 2.0;         // plane weights = inlier score ^ this
  int selection = 2;                // 0: solve from angles, 1: argmin, 2: weighted plane only
                                    // (README, selection table: the plane is the most accurate)
  std::size_t chunk = 2048;         // points per onnxruntime call (bounds memory)
};

class NGLO_API GvoRefiner {
 public:
  GvoRefiner(const GvoOptions& options, int num_threads);
  ~GvoRefiner();
  GvoRefiner(const GvoRefiner&) = delete;
  GvoRefiner& operator=(const GvoRefiner&) = delete;

  const GvoOptions& options() const;
  std::size_t code_size() const;
  std::size_t patch_size() const;   // m = sum of counts
  std::size_t min_points() const;   // the smallest cloud it refines (4 m)

  // Unit normals (n x 3) of the indexed points on the side of `coarse` (n x 3 unit, their NGL
  // normals) and, if not null, a confidence in [0, 1] per point. Safe from several threads.
  void refine(const KnnIndex& index, const float* coarse, std::uint64_t seed, float* normals,
              float* confidence) const;

  // The two graphs, for tests: features (count x m x kPatchFeatures) -> code (count x
  // code_size()) and scores (count x m); code + candidates (count x K x 3) -> angles (count x K).
  void encode(const float* features, std::size_t count, float* code, float* scores) const;
  void angles(const float* code, const float* candidates, std::size_t count, std::size_t K,
              float* angles) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// NGL then GVO: oriented unit normals (n x 3) and, if not null, confidence (n) for n points.
NGLO_API void estimate_normals(const double* points, std::size_t n, const NglOptions& ngl,
                               const GvoRefiner& gvo, std::uint64_t seed, int num_threads,
                               float* normals, float* confidence);

}  // namespace nglo
