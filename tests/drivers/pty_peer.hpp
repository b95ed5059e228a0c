#pragma once
// A serial device played by a test: the master end of a pseudo-terminal, whose slave path a
// driver opens as it would open /dev/ttyUSB0. The test reads what the driver wrote and writes
// the device's answers, in lock-step with a ManualClock the driver runs on. The wall-clock
// timeouts here only bound a failing test; no assertion depends on them.
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <termios.h>
#include <unistd.h>

#include <chrono>
#include <cstdint>
#include <functional>
#include <optional>
#include <span>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "contourd/drivers/manual_clock.hpp"

namespace contourd::testing {

class PtyPeer {
 public:
  PtyPeer() {
    char name[256];
    if (::openpty(&master_, &slave_, name, nullptr, nullptr) != 0) {
      throw std::runtime_error("openpty failed");
    }
    path_ = name;
    ::termios t{};
    ::tcgetattr(master_, &t);
    ::cfmakeraw(&t);
    ::tcsetattr(master_, TCSANOW, &t);
    // The slave stays open here too: the driver's close and reopen do not hang the pty up.
  }
  ~PtyPeer() {
    if (master_ >= 0) ::close(master_);
    if (slave_ >= 0) ::close(slave_);
  }
  PtyPeer(const PtyPeer&) = delete;
  PtyPeer& operator=(const PtyPeer&) = delete;

  [[nodiscard]] const std::string& path() const { return path_; }
  /// Up to `n` bytes, waiting at most `timeout_s` for them (fewer on a timeout).
  std::vector<std::uint8_t> read(std::size_t n, double timeout_s = 2.0) {
    std::vector<std::uint8_t> out;
    const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
    while (out.size() < n) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
          end - std::chrono::steady_clock::now());
      ::pollfd p{master_, POLLIN, 0};
      if (::poll(&p, 1, static_cast<int>(std::max<long>(left.count(), 0))) <= 0) break;
      std::uint8_t buf[512];
      const ssize_t r = ::read(master_, buf, std::min(sizeof buf, n - out.size()));
      if (r <= 0) break;
      out.insert(out.end(), buf, buf + r);
    }
    return out;
  }
  /// What is there, waiting at most `timeout_s` for a first byte.
  std::vector<std::uint8_t> read_some(double timeout_s) {
    ::pollfd p{master_, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(timeout_s * 1e3)) <= 0) return {};
    std::uint8_t buf[1024];
    const ssize_t r = ::read(master_, buf, sizeof buf);
    if (r <= 0) return {};
    return {buf, buf + r};
  }
  /// What the driver has written so far, without waiting.
  std::vector<std::uint8_t> drain() { return read(1 << 16, 0.0); }

  void write(std::span<const std::uint8_t> bytes) {
    std::size_t done = 0;
    while (done < bytes.size()) {
      const ssize_t r = ::write(master_, bytes.data() + done, bytes.size() - done);
      if (r <= 0) throw std::runtime_error("pty write failed");
      done += static_cast<std::size_t>(r);
    }
  }

 private:
  int master_ = -1;
  int slave_ = -1;
  std::string path_;
};

/// Polls `pred` until it holds or `timeout_s` of wall time pass (a failing test's bound).
inline bool eventually(const std::function<bool()>& pred, double timeout_s = 2.0) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  while (std::chrono::steady_clock::now() < end) {
    if (pred()) return true;
    std::this_thread::sleep_for(std::chrono::microseconds(200));
  }
  return pred();
}

/// Blocks until the driver waits on `clock` (it has armed its next deadline and acted on all it
/// was given), or `also()` holds (it stopped waiting: a fault). False after 2 s of wall time.
inline bool driver_waits(
    const drivers::ManualClock& clock, const std::function<bool()>& also = [] { return false; }) {
  return eventually([&] { return clock.waiting() >= 1 || also(); });
}

}  // namespace contourd::testing
