// GVO refinement (the pipeline is nglo::Estimator, estimator.hpp), run by onnxruntime.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>

#include "nglo_rt/export.h"
#include "nglo_rt/knn.hpp"
#include "nglo_rt/ngl.hpp"

namespace nglo {

namespace detail {
class GvoChunks;
}  // namespace detail

struct NGLO_API GvoOptions {
  std::string model_dir;            // holds gvo.onnx
  std::string onnxruntime_library;  // path of libonnxruntime.so; "" = the loader's search path
  std::size_t chunk = 8192;         // points per fit + onnxruntime call (bounds memory)
};

// The GVO network scores each point's candidate normals, its plane fits at the scales of
// scales.hpp (plain and guided by the NGL normals) and its jets (quadric fits): a predicted
// unoriented angle per candidate,
// and from those the weights of a blend.
class NGLO_API GvoRefiner {
 public:
  GvoRefiner(const GvoOptions& options, int num_threads);
  ~GvoRefiner();
  GvoRefiner(const GvoRefiner&) = delete;
  GvoRefiner& operator=(const GvoRefiner&) = delete;

  const GvoOptions& options() const;
  std::size_t min_points() const;  // the smallest cloud it refines (the largest scale)

  // Unit normals (n x 3) of the indexed points on the side of `coarse` (n x 3 unit, their NGL
  // normals, which also guide the guided fits; the model was trained on NGL's) and, if not null,
  // a confidence in [0, 1] per point (the cosine of the blend's predicted angle). Deterministic;
  // safe from several threads.
  // seconds, if not null, receives the time of the plane fits and of the network (with blending).
  void refine(const KnnIndex& index, const float* coarse, float* normals, float* confidence,
              double seconds[2] = nullptr) const;

  // The network, for tests: features (count x kCandidateCount x kScaleFeatures) -> predicted
  // angles (radians) and blend weights (each count x kCandidateCount).
  void score(const float* features, std::size_t count, float* angles, float* weights) const;

 private:
  friend class detail::GvoChunks;  // refine() in parts, shared between threads
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace nglo
