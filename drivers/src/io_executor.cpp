#include "contourd/drivers/io_executor.hpp"

#include <boost/asio/post.hpp>
#include <future>

namespace contourd::drivers {

void IoExecutor::start(const std::function<void()>& on_thread) {
  if (thread_.joinable()) return;
  io_.restart();
  work_.emplace(io_.get_executor());
  active_ = true;
  std::promise<void> started;
  auto started_future = started.get_future();
  thread_ = std::thread([this, &on_thread, &started] {
    thread_id_ = std::this_thread::get_id();
    if (on_thread) on_thread();
    started.set_value();
    io_.run();
  });
  started_future.wait();
}

void IoExecutor::stop(std::function<void()> last) {
  if (!thread_.joinable()) return;
  boost::asio::post(io_, [this, last = std::move(last)] {
    if (last) last();
    active_ = false;
    work_.reset();
  });
  thread_.join();
  active_ = false;
  thread_id_ = std::thread::id{};
}

void IoExecutor::post(std::function<void()> fn) { boost::asio::post(io_, std::move(fn)); }

void IoExecutor::run(const std::function<void()>& fn) {
  if (on_io_thread() || !active_) {
    fn();
    return;
  }
  std::promise<void> done;
  auto done_future = done.get_future();
  boost::asio::post(io_, [&] {
    fn();
    done.set_value();
  });
  done_future.wait();
}

}  // namespace contourd::drivers
