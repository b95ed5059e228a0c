// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
#include "contourd/daemon/store_worker.hpp"

namespace contourd::daemon {

StoreWorker::StoreWorker(boost::asio::io_context& io) : io_(io), thread_([this] { loop(); }) {}

StoreWorker::~StoreWorker() { stop(); }

void StoreWorker::stop() {
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
  }
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();
}

bool StoreWorker::enqueue(std::function<void()> job) {
  {
    std::lock_guard lock(mutex_);
    if (stop_) return false;
    jobs_.push_back(std::move(job));
  }
  cv_.notify_one();
  return true;
}

std::uint64_t StoreWorker::jobs_run() const {
  std::lock_guard lock(mutex_);
  return run_;
}

void StoreWorker::loop() {
  std::unique_lock lock(mutex_);
  for (;;) {
    cv_.wait(lock, [this] { return stop_ || !jobs_.empty(); });
    if (jobs_.empty()) return;  // stopping, and nothing left
    auto job = std::move(jobs_.front());
    jobs_.pop_front();
    lock.unlock();
    job();
    lock.lock();
    ++run_;
  }
}

}  // namespace contourd::daemon
