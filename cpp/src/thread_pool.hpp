// Worker threads that live across many parallel loops, and the per-call context (pool and
// interrupt check) that the parallel loops of one estimate share.
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

namespace nglo::detail {

// Up to `threads - 1` persistent workers plus the calling thread. If the system refuses to start
// a thread (resource limits), the pool simply has fewer: every loop over it still covers all
// work, and results do not depend on the thread count.
class ThreadPool {
 public:
  explicit ThreadPool(int threads);
  ~ThreadPool();
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  int size() const { return static_cast<int>(workers_.size()) + 1; }

  // Runs task(w) for w in [0, count) (count <= size()), the caller as w = 0; returns once all
  // have returned. `task` must not throw. Only the thread that owns the pool calls run.
  void run(int count, const std::function<void(std::size_t)>& task);

 private:
  void work(std::size_t id);

  std::vector<std::thread> workers_;
  std::mutex mutex_;
  std::condition_variable wake_, done_;
  const std::function<void(std::size_t)>* task_ = nullptr;
  int count_ = 0, pending_ = 0;
  std::uint64_t generation_ = 0;
  bool stop_ = false;
};

// What the parallel loops started on this thread use while a scope is alive: the pool (nullptr:
// threads are started per loop) and the interrupt check (empty: never interrupted).
struct RunContext {
  ThreadPool* pool = nullptr;
  std::function<bool()> interrupted;  // polled on the calling thread only
  bool in_pool_run = false;           // a loop on the pool is running (nested loops spawn)
  std::chrono::steady_clock::time_point next_poll{};
};

class RunScope {
 public:
  explicit RunScope(RunContext& context);
  ~RunScope();
  RunScope(const RunScope&) = delete;
  RunScope& operator=(const RunScope&) = delete;

 private:
  RunContext* previous_;
};

// The context of the calling thread's innermost scope, or nullptr.
RunContext* current_context();

// Throws nglo::Cancelled if the calling thread's scope says the run was interrupted. Polls the
// check at most every few milliseconds, so it is cheap to call often.
void check_interrupt();

}  // namespace nglo::detail
