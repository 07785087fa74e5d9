// A minimal parallel-for: contiguous blocks handed out dynamically to std::threads.
#pragma once

#include <algorithm>
#include <atomic>
#include <cstddef>
#include <exception>
#include <mutex>
#include <thread>
#include <vector>

namespace nglo::detail {

// Calls body(worker, begin, end) over [0, n) in blocks of `block` items on at most `threads`
// threads; `worker` in [0, threads) is unique among concurrently running calls (for scratch).
// The first exception thrown by any block is rethrown on the calling thread.
template <class Body>
void parallel_for_workers(std::size_t n, std::size_t block, int threads, Body&& body) {
  if (n == 0) return;
  block = std::max<std::size_t>(block, 1);
  const std::size_t blocks = (n + block - 1) / block;
  const std::size_t workers = std::min<std::size_t>(std::max(threads, 1), blocks);
  if (workers <= 1) {
    body(std::size_t{0}, std::size_t{0}, n);
    return;
  }
  std::atomic<std::size_t> next{0};
  std::exception_ptr error;
  std::mutex error_mutex;
  auto run = [&](std::size_t worker) {
    for (;;) {
      const std::size_t b = next.fetch_add(1, std::memory_order_relaxed);
      if (b >= blocks) return;
      try {
        body(worker, b * block, std::min(n, (b + 1) * block));
      } catch (...) {
        std::lock_guard<std::mutex> lock(error_mutex);
        if (!error) error = std::current_exception();
        next.store(blocks);  // stop handing out work
      }
    }
  };
  std::vector<std::thread> pool;
  pool.reserve(workers - 1);
  for (std::size_t t = 1; t < workers; ++t) pool.emplace_back(run, t);
  run(0);
  for (auto& th : pool) th.join();
  if (error) std::rethrow_exception(error);
}

// The same without the worker index.
template <class Body>
void parallel_for(std::size_t n, std::size_t block, int threads, Body&& body) {
  parallel_for_workers(n, block, threads,
                       [&](std::size_t, std::size_t b, std::size_t e) { body(b, e); });
}

}  // namespace nglo::detail
