// GVO's refinement of one cloud in chunks (kd order) that several threads can share: each call
// of work() takes the next chunk not yet taken until none is left. GvoRefiner::refine is one
// such call; the pipeline (ngl_gvo.cpp) starts one on a thread of its own beside NGL's fit and
// joins in from the fit's thread once the fit is done.
#pragma once

#include <atomic>
#include <cstddef>
#include <mutex>

#include "nglo_rt/gvo.hpp"
#include "nglo_rt/knn.hpp"

namespace nglo::detail {

class GvoChunks {
 public:
  // guides: index.size() x 3 unit, the guided fits' directions (signs do not matter); each blend
  // is turned to its guide's side. normals (n x 3) and confidence (n, or nullptr) receive the
  // rows of every chunk. All must outlive every work() call.
  GvoChunks(const GvoRefiner& gvo, const KnnIndex& index, const float* guides, float* normals,
            float* confidence);

  // Refines chunks on `threads` threads (the calling thread's RunScope pool when > 1) until none
  // is left or stop() was called. Safe to call from several threads at once.
  void work(int threads);
  void stop() { stop_.store(true); }
  bool stopped() const { return stop_.load(); }

  // Thread-seconds spent in the fits and in the network (with blending), summed over calls.
  double fits_seconds() const;
  double network_seconds() const;

 private:
  const GvoRefiner& gvo_;
  const KnnIndex& index_;
  const float* guides_;
  float* normals_;
  float* confidence_;
  std::size_t chunk_;
  std::atomic<std::size_t> next_{0};
  std::atomic<bool> stop_{false};
  mutable std::mutex seconds_mutex_;
  double seconds_[2] = {0, 0};
};

}  // namespace nglo::detail
