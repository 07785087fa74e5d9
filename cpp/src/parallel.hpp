// A minimal parallel-for: contiguous blocks handed out dynamically to worker threads, those of
// the calling thread's RunScope pool when there is one (an estimate keeps its threads across all
// its loops), else threads started for this loop.
#pragma once

#include <algorithm>
#include <atomic>
#include <cstddef>
#include <exception>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

#include "thread_pool.hpp"

namespace nglo::detail {

// Calls body(worker, begin, end) over [0, n) in blocks of `block` items on at most `threads`
// threads; `worker` in [0, threads) is unique among concurrently running calls (for scratch).
// The first exception thrown by any block is rethrown on the calling thread; so is Cancelled when
// the scope's interrupt check fires (checked by the calling thread between its blocks). Fewer
// threads than asked for (a pool that could not start them all, or a system that refuses new
// threads) only make it slower.
template <class Body>
void parallel_for_workers(std::size_t n, std::size_t block, int threads, Body&& body) {
  if (n == 0) return;
  check_interrupt();
  block = std::max<std::size_t>(block, 1);
  const std::size_t blocks = (n + block - 1) / block;
  const std::size_t workers = std::min<std::size_t>(std::max(threads, 1), blocks);
  std::atomic<std::size_t> next{0};
  std::exception_ptr error;
  std::mutex error_mutex;
  auto fail = [&](std::exception_ptr e) {
    std::lock_guard<std::mutex> lock(error_mutex);
    if (!error) error = e;
    next.store(blocks);  // stop handing out work
  };
  std::function<void(std::size_t)> run = [&](std::size_t worker) {
    for (;;) {
      const std::size_t b = next.fetch_add(1, std::memory_order_relaxed);
      if (b >= blocks) return;
      try {
        if (worker == 0 && b > 0) check_interrupt();  // only the calling thread polls
        body(worker, b * block, std::min(n, (b + 1) * block));
      } catch (...) {
        fail(std::current_exception());
      }
    }
  };
  RunContext* context = current_context();
  if (workers <= 1) {
    run(0);
  } else if (context != nullptr && context->pool != nullptr && !context->in_pool_run) {
    context->in_pool_run = true;
    context->pool->run(static_cast<int>(workers), run);
    context->in_pool_run = false;
  } else {
    std::vector<std::thread> pool;
    try {
      pool.reserve(workers - 1);
      for (std::size_t t = 1; t < workers; ++t) pool.emplace_back(run, t);
    } catch (...) {
      // The system refused a thread: the ones started (and this one) do all the blocks.
    }
    run(0);
    for (auto& th : pool) th.join();
  }
  if (error) std::rethrow_exception(error);
}

// The same without the worker index.
template <class Body>
void parallel_for(std::size_t n, std::size_t block, int threads, Body&& body) {
  parallel_for_workers(n, block, threads,
                       [&](std::size_t, std::size_t b, std::size_t e) { body(b, e); });
}

}  // namespace nglo::detail
