// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
#include "contourd/daemon/device_health.hpp"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <boost/asio/post.hpp>
#include <boost/asio/redirect_error.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <chrono>
#include <future>
#include <memory>

namespace contourd::daemon {

namespace asio = boost::asio;
using namespace std::chrono_literals;

DeviceHealth::DeviceHealth(asio::io_context& io, drivers::Backend& backend,
                           std::string arm_description, std::string force_description)
    : io_(io),
      backend_(backend),
      arm_description_(std::move(arm_description)),
      force_description_(std::move(force_description)),
      timer_(io) {
  if (arm_description_.empty()) arm_description_ = backend_.name() + " arm";
  if (force_description_.empty()) force_description_ = backend_.name() + " force table";
}

std::string DeviceHealth::describe() const {
  std::string s;
  auto add = [&s](const drivers::Device& d, const char* role, const std::string& what) {
    const auto st = d.state();
    if (st == drivers::DeviceState::kActive) return;
    std::string text = d.last_error();
    if (text.empty()) text = fmt::format("state {}", drivers::to_string(st));
    s += fmt::format("{}{} ({}): {}", s.empty() ? "" : "; ", role, what, text);
  };
  add(backend_.arm(), "arm", arm_description_);
  add(backend_.force_sensor(), "force table", force_description_);
  return s;
}

DeviceFault DeviceHealth::fault() const {
  if (backend_.arm().state() != drivers::DeviceState::kActive) return DeviceFault::kArm;
  if (backend_.force_sensor().state() == drivers::DeviceState::kActive) return DeviceFault::kNone;
  return backend_.force_sensor().force_fault() == drivers::ForceFault::kSaturated
             ? DeviceFault::kForceRange
             : DeviceFault::kForceStale;
}

asio::awaitable<void> DeviceHealth::monitor() {
  std::string last;
  while (!stopped_) {
    const std::string now = describe();
    if (now != last) {
      if (!now.empty())
        spdlog::error("device fault: {}", now);
      else
        spdlog::info("devices ok again ({} arm and force table active)", backend_.name());
      last = now;
    }
    timer_.expires_after(50ms);
    boost::system::error_code ec;
    co_await timer_.async_wait(asio::redirect_error(asio::use_awaitable, ec));
  }
}

void DeviceHealth::stop() {
  stopped_ = true;
  timer_.cancel();
}

asio::awaitable<DeviceResetReport> DeviceHealth::reset_faulted() {
  const bool arm_fault = backend_.arm().state() == drivers::DeviceState::kFault;
  const bool force_fault = backend_.force_sensor().state() == drivers::DeviceState::kFault;
  if (!arm_fault && !force_fault) co_return DeviceResetReport{};
  // The reset thread fills `report` and then wakes this coroutine through the I/O thread.
  auto report = std::make_shared<DeviceResetReport>();
  auto done = std::make_shared<asio::steady_timer>(io_, asio::steady_timer::time_point::max());
  // std::async: should the I/O thread end first, destroying the future waits for the job.
  auto job = std::async(std::launch::async, [this, arm_fault, force_fault, report, done] {
    auto reset_one = [&report](drivers::Device& d, const char* role) {
      const auto ec = d.reset();
      const std::string line =
          ec ? fmt::format("{} reset failed: {} ({})", role, ec.message(), d.last_error())
             : fmt::format("{} reset: {}", role, drivers::to_string(d.state()));
      if (ec) {
        spdlog::error("ResetFault: {}", line);
        report->failed = true;
      } else {
        spdlog::info("ResetFault: {}", line);
      }
      report->text += (report->text.empty() ? "" : "; ") + line;
    };
    if (arm_fault) reset_one(backend_.arm(), "arm");
    if (force_fault) reset_one(backend_.force_sensor(), "force table");
    asio::post(io_, [done] { done->cancel(); });
  });
  boost::system::error_code ec;
  co_await done->async_wait(asio::redirect_error(asio::use_awaitable, ec));
  job.get();  // it has posted its wake-up: it is finishing
  co_return std::move(*report);
}

}  // namespace contourd::daemon
