#include "thread_pool.hpp"

#include "nglo_rt/cancel.hpp"

namespace nglo::detail {

namespace {
thread_local RunContext* t_context = nullptr;
constexpr std::chrono::milliseconds kPollInterval{5};
}  // namespace

ThreadPool::ThreadPool(int threads) {
  const int extra = threads > 1 ? threads - 1 : 0;
  try {
    workers_.reserve(static_cast<std::size_t>(extra));
    for (int t = 0; t < extra; ++t) workers_.emplace_back(&ThreadPool::work, this, workers_.size() + 1);
  } catch (...) {
    // Out of threads or memory: keep the workers that started.
  }
}

ThreadPool::~ThreadPool() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  wake_.notify_all();
  for (auto& w : workers_) w.join();
}

void ThreadPool::work(std::size_t id) {
  std::uint64_t seen = 0;
  for (;;) {
    std::unique_lock<std::mutex> lock(mutex_);
    wake_.wait(lock, [&] { return stop_ || generation_ != seen; });
    if (stop_) return;
    seen = generation_;
    if (static_cast<int>(id) >= count_) continue;
    const auto* task = task_;
    lock.unlock();
    (*task)(id);
    lock.lock();
    if (--pending_ == 0) done_.notify_one();
  }
}

void ThreadPool::run(int count, const std::function<void(std::size_t)>& task) {
  if (count > size()) count = size();
  if (count <= 1) {
    task(0);
    return;
  }
  {
    std::lock_guard<std::mutex> lock(mutex_);
    task_ = &task;
    count_ = count;
    pending_ = count - 1;
    ++generation_;
  }
  wake_.notify_all();
  task(0);
  std::unique_lock<std::mutex> lock(mutex_);
  done_.wait(lock, [&] { return pending_ == 0; });
  task_ = nullptr;
}

RunScope::RunScope(RunContext& context) : previous_(t_context) { t_context = &context; }
RunScope::~RunScope() { t_context = previous_; }

RunContext* current_context() { return t_context; }

void check_interrupt() {
  RunContext* c = t_context;
  if (c == nullptr || !c->interrupted) return;
  const auto now = std::chrono::steady_clock::now();
  if (now < c->next_poll) return;
  c->next_poll = now + kPollInterval;
  if (c->interrupted()) throw Cancelled();
}

}  // namespace nglo::detail
