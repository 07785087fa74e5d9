// The pipeline's two stages on one index, NGL then GVO, for the whole cloud (estimator.cpp) and
// for each tile (tiled.cpp).
#pragma once

#include <cstddef>

#include "nglo_rt/gvo.hpp"
#include "nglo_rt/knn.hpp"
#include "nglo_rt/ngl.hpp"

namespace nglo::detail {

// GVO's fits need only NGL's multi-scale PCA axes (its guides, whose signs they ignore), which
// exist before NGL's Adam steps; the steps use two threads less well than the fits (their
// per-step serial parts). From kGvoBesideMinPoints points on, GVO therefore starts on a thread
// of its own beside the rest of NGL's fit, which goes on with one thread less, and the fit's
// thread joins GVO when done; each blend is then turned from its guide's side to NGL's normal's.
// Same bits either way. Below that size GVO is too short to cover the steps, which then run
// best on every thread; above kGvoBesideMaxPoints GVO's buffers would add to NGL's memory peak.
constexpr std::size_t kGvoBesideMinPoints = 60000;
constexpr std::size_t kGvoBesideMaxPoints = 1000000;

// NGL's normals of the indexed points into coarse (n x 3), and GVO's refinement of them into
// normals (n x 3) and confidence (n, or nullptr), on `threads` threads of the calling thread's
// RunScope. gvo_seconds[0..1] += the thread-seconds of GVO's fits and network.
NglReport ngl_then_gvo(const KnnIndex& index, const NglOptions& ngl, int threads,
                       const GvoRefiner& gvo, float* coarse, float* normals, float* confidence,
                       double gvo_seconds[2]);

}  // namespace nglo::detail
