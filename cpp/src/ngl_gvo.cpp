#include "ngl_gvo.hpp"

#include <exception>
#include <optional>
#include <thread>
#include <vector>

#include "gvo_chunks.hpp"
#include "ngl_fit.hpp"
#include "nglo_rt/scales.hpp"
#include "thread_pool.hpp"

namespace nglo::detail {

NglReport ngl_then_gvo(const KnnIndex& index, const NglOptions& ngl, int threads,
                       const GvoRefiner& gvo, float* coarse, float* normals, float* confidence,
                       double gvo_seconds[2]) {
  const std::size_t n = index.size();
  if (threads < 2 || ngl.gradient_axis || n < kGvoBesideMinPoints || n > kGvoBesideMaxPoints) {
    NglReport report = ngl_fit(index, ngl, threads, coarse);
    gvo.refine(index, coarse, normals, confidence, gvo_seconds);
    return report;
  }
  std::vector<float> guides;
  std::optional<GvoChunks> chunks;
  std::thread beside;
  std::exception_ptr beside_error;
  // However this ends (NGL cancelled or failing included), the thread beside stops and is
  // joined before what it uses goes.
  struct Join {
    std::optional<GvoChunks>& chunks;
    std::thread& thread;
    ~Join() {
      if (chunks) chunks->stop();
      if (thread.joinable()) thread.join();
    }
  } join{chunks, beside};
  const AxesReady start = [&](const std::vector<float>& axes) {
    guides = axes;
    chunks.emplace(gvo, index, guides.data(), normals, confidence);
    try {
      beside = std::thread([&] {
        // Its loops poll the stop flag as the caller's poll its interrupt check, so a
        // cancelled call waits for it a few milliseconds, not for a whole chunk.
        RunContext context;
        context.interrupted = [&] { return chunks->stopped(); };
        const RunScope scope(context);
        try {
          chunks->work(1);
        } catch (...) {
          beside_error = std::current_exception();
        }
      });
    } catch (...) {
      return threads;  // the system refused a thread: GVO waits for the fit
    }
    return threads - 1;
  };
  NglReport report = ngl_fit(index, ngl, threads, coarse, &start);
  if (!chunks) {  // ngl_fit calls start unless it fails first
    gvo.refine(index, coarse, normals, confidence, gvo_seconds);
    return report;
  }
  const bool started = beside.joinable();
  chunks->work(started ? threads - 1 : threads);
  if (started) beside.join();
  if (beside_error) std::rethrow_exception(beside_error);
  turn_to_sides(normals, coarse, n);
  gvo_seconds[0] += chunks->fits_seconds();
  gvo_seconds[1] += chunks->network_seconds();
  return report;
}

}  // namespace nglo::detail
