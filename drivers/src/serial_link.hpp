#pragma once
// Private to drivers/: a serial port with its own io_context, used synchronously by one thread
// at a time (a driver's lifecycle call or its I/O thread). A read is always outstanding; the
// bytes go to a consumer callback as they arrive, and run_until() turns the io_context until a
// condition holds, a deadline passes or the device hangs up. This gives the drivers straight-
// line transaction code (write, then wait for the reply with a timeout) on top of Asio.
//
// Deadlines are times on the driver's Clock and every wait is a drivers::Timer on the link's
// io_context: on a ManualClock a wait ends when the test advances the clock to its deadline
// (ManualClock::advance() runs the expiry on the thread waiting here), never on wall time.

#include <array>
#include <atomic>
#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/post.hpp>
#include <chrono>
#include <cstdint>
#include <functional>
#include <span>
#include <string>
#include <system_error>

#include "contourd/drivers/device.hpp"
#include "contourd/drivers/serial/serial_port.hpp"
#include "contourd/drivers/timer.hpp"
#include "contourd/drivers/transport_error.hpp"

namespace contourd::drivers::detail {

class SerialLink {
 public:
  using Duration = Clock::Duration;
  using Consumer = std::function<void(std::span<const std::uint8_t>)>;

  SerialLink(serial::SerialConfig config, const Clock& clock)
      : config_(std::move(config)), clock_(clock), port_(io_), timer_(io_, clock) {}
  ~SerialLink() { close(); }
  SerialLink(const SerialLink&) = delete;
  SerialLink& operator=(const SerialLink&) = delete;

  /// Where received bytes go (set before open()).
  void set_consumer(Consumer c) { consumer_ = std::move(c); }

  [[nodiscard]] const Clock& clock() const noexcept { return clock_; }
  [[nodiscard]] Duration now() const noexcept { return clock_.now(); }
  /// The clock's time `s` seconds from now (a config value in seconds as a deadline).
  [[nodiscard]] Duration after_s(double s) const noexcept { return now() + from_seconds(s); }

  /// Opens the port and starts reading. On failure fills `why` with the port's message.
  std::error_code open(std::string* why) {
    close();
    if (auto ec = port_.try_open(config_, why)) return ec;
    hung_up_ = false;
    link_error_ = {};
    reading_ = false;
    arm_read();
    return {};
  }

  /// Closes the port and drains the aborted read.
  void close() noexcept {
    if (!port_.is_open() && !reading_) return;
    port_.close();
    drain([this] { return !reading_; });
    reading_ = false;
  }

  [[nodiscard]] bool is_open() const noexcept { return port_.is_open(); }
  /// True once a read reported the device gone (EIO / EOF) or failed otherwise.
  [[nodiscard]] bool link_down() const noexcept { return hung_up_; }
  [[nodiscard]] std::error_code link_error() const noexcept { return link_error_; }
  [[nodiscard]] const serial::SerialConfig& config() const noexcept { return config_; }

  /// Discards buffered input and output.
  void flush() noexcept { (void)port_.flush(); }

  /// Writes all of `bytes`, waiting until `deadline` (a write is never cut short by
  /// abort_waits(): half a packet on the line would garble the next one).
  std::error_code write(std::span<const std::uint8_t> bytes, Duration deadline) {
    if (hung_up_) return link_error_;
    bool done = false;
    std::error_code result;
    port_.async_write(bytes, [&](std::error_code ec) {
      done = true;
      result = ec;
    });
    auto written = [&] { return done; };
    if (!wait(deadline, written, Ends::kOnHangUp) && !done) {
      // A write that cannot complete (nobody drains the line, or the device hung up): close to
      // abort it safely, so that its handler does not outlive this call.
      port_.close();
      if (!hung_up_) {
        hung_up_ = true;
        link_error_ = std::make_error_code(std::errc::timed_out);
      }
      drain(written);
      return link_error_;
    }
    if (result && result == make_error_code(TransportErrc::kHangUp)) {
      hung_up_ = true;
      link_error_ = result;
    }
    return result;
  }

  /// Runs the io_context until `done()` is true (returns true), or the deadline passes, the
  /// link goes down or abort_waits() is called (returns false).
  template <typename Pred>
  bool run_until(Duration deadline, Pred&& done) {
    return wait(deadline, done, Ends::kOnHangUpOrAbort);
  }

  /// Waits until `deadline`, taking in received bytes meanwhile (whether the link is up or
  /// not). Returns true at the deadline, false when abort_waits() cut it short.
  bool sleep_until(Duration deadline) {
    wait(
        deadline, [] { return false; }, Ends::kOnAbort);
    return !aborting_.load();
  }

  /// Makes the waits in progress and to come return false at once (run_until, sleep_until;
  /// not write), until allow_waits(): how a driver stops its I/O thread without waiting for a
  /// reply or the end of a back-off. Thread: any.
  void abort_waits() {
    aborting_ = true;
    boost::asio::post(io_, [] {});  // wakes a wait blocked in run_one()
  }
  void allow_waits() noexcept { aborting_ = false; }
  [[nodiscard]] bool aborted() const noexcept { return aborting_.load(); }

  /// Lets the io_context process what is ready (received bytes) without waiting.
  void poll() {
    io_.restart();
    io_.poll();
  }

 private:
  enum class Ends { kOnHangUp, kOnHangUpOrAbort, kOnAbort };

  template <typename Pred>
  bool wait(Duration deadline, Pred&& done, Ends ends) {
    const bool on_hangup = ends != Ends::kOnAbort;
    const bool on_abort = ends != Ends::kOnHangUp;
    auto over = [&] { return (on_hangup && hung_up_) || (on_abort && aborting_.load()); };
    if (done()) return true;
    if (over()) return false;
    if (clock_.now() >= deadline) {
      // This thread ran late (descheduled past the deadline before it could wait): what has
      // arrived or completed by now was in time for the device, so it is taken in before the
      // wait counts as timed out. A silent device still times out.
      io_.restart();
      io_.poll();
      return done();
    }
    timer_expired_ = false;
    timer_pending_ = true;
    timer_.expires_at(deadline);
    timer_.async_wait([this](std::error_code ec) {
      timer_pending_ = false;
      if (!ec) timer_expired_ = true;
    });
    // The work guard keeps run_one() waiting while no read is outstanding (a closed port in a
    // back-off) and the timer is not an Asio one (a ManualClock's).
    auto work = boost::asio::make_work_guard(io_);
    io_.restart();
    while (!done() && !timer_expired_ && !over()) io_.run_one();
    // At the deadline, what had arrived by then still counts: the read completion may be
    // queued behind the expiry (a ManualClock's expiry is posted from the advancing thread).
    if (timer_expired_ && !done() && !over()) io_.poll();
    const bool ok = done();
    if (timer_pending_) {
      timer_.cancel();
      while (timer_pending_) io_.run_one();  // the handler refers to this wait
    }
    return ok;
  }

  /// Runs completions already due (an aborted operation's) until `done()`; bounded, since a
  /// completion that is not due would never come.
  template <typename Pred>
  void drain(Pred&& done) {
    for (int i = 0; i < 100 && !done(); ++i) {
      io_.restart();
      io_.run_one_for(std::chrono::milliseconds(10));
    }
  }

  void arm_read() {
    if (!port_.is_open()) return;
    reading_ = true;
    port_.async_read_some(rx_, [this](std::error_code ec, std::size_t n) {
      reading_ = false;
      if (ec) {
        // An error while we still hold the port open is the device's (EIO, EOF, ...); an
        // aborted read after our own close() is not.
        if (port_.is_open()) {
          hung_up_ = true;
          link_error_ = ec;
        }
        return;
      }
      if (consumer_) consumer_(std::span<const std::uint8_t>(rx_.data(), n));
      arm_read();
    });
  }

  serial::SerialConfig config_;
  const Clock& clock_;
  boost::asio::io_context io_;
  serial::SerialPort port_;
  Timer timer_;
  Consumer consumer_;
  std::array<std::uint8_t, 512> rx_{};
  bool reading_ = false;
  bool hung_up_ = false;
  bool timer_pending_ = false;
  bool timer_expired_ = false;
  std::atomic<bool> aborting_{false};
  std::error_code link_error_;
};

}  // namespace contourd::drivers::detail
