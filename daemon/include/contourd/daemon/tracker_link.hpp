#pragma once
// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
/// @file
/// The I/O thread's end of the command link to the tracker thread: sends typed commands,
/// matches each reply to its command by id (or times it out), destroys what replies hand back,
/// and delivers the tracker's events. It waits on the channel's eventfd: no polling.

#include <boost/asio/awaitable.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/posix/stream_descriptor.hpp>
#include <boost/asio/steady_timer.hpp>
#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>

#include "contourd/daemon/tracker_thread.hpp"

namespace contourd::daemon {

/// How a touch through the link ended.
struct TouchOutcome {
  enum class Kind : std::uint8_t {
    kDone,     ///< ended with a result; `result.found` says whether it touched the part
    kRefused,  ///< not started (busy, a bad request): `message` says why
    kFault,    ///< a fault ended it after the back-off: `fault`, and `message` says what
    kAborted,  ///< aborted (a client, a shutdown) before a result
    kNoReply,  ///< the link stopped, or no end came within the timeout (the touch is aborted)
  };
  Kind kind = Kind::kNoReply;
  tracker::TouchResult result;  ///< kDone only
  tracker::FaultCode fault = tracker::FaultCode::kNone;
  std::string message;  ///< the tracker's sentence for how it ended, or why it did not start
};

/// How long a touch may take before the link gives up on it: the moves above the part and the
/// bias, and the travel there and back at the touch speed, with a wide margin (wall time; a
/// simulator at real-time speed or faster).
[[nodiscard]] std::chrono::steady_clock::duration touch_timeout(const tracker::TouchRequest& r);

class TrackerLink {
 public:
  using EventHandler = std::function<void(const TrackerEvent&)>;
  static constexpr std::chrono::milliseconds kReplyTimeout{5000};

  /// `channel` must outlive this object. Events go to `on_event` (on the I/O thread).
  /// @throws std::system_error if the channel's eventfd cannot be duplicated.
  TrackerLink(boost::asio::io_context& io, TrackerChannel& channel, EventHandler on_event);
  ~TrackerLink();
  TrackerLink(const TrackerLink&) = delete;
  TrackerLink& operator=(const TrackerLink&) = delete;

  /// Starts waiting for replies and events.
  void start();
  /// Stops waiting: calls in flight return nullopt.
  void stop();

  /// Sends a command and waits for its reply: nullopt if the queue is full, too many commands
  /// are outstanding, the link stopped or no reply came within `timeout` (a late reply is
  /// still taken in, and what it hands back destroyed, when it comes).
  boost::asio::awaitable<std::optional<CommandReply>> call(
      CommandBody body, std::chrono::steady_clock::duration timeout = kReplyTimeout);

  /// Sends a command whose reply nobody waits for (it is taken in and dropped): false if the
  /// queue is full, too many commands are outstanding or the link stopped.
  bool post(CommandBody body);

  /// Starts a guarded touch on the tracker thread and waits for its end (on the I/O thread; no
  /// polling: the tracker thread sends the end, which wakes the link). One touch at a time.
  boost::asio::awaitable<TouchOutcome> touch(tracker::TouchRequest request,
                                             std::chrono::steady_clock::duration timeout);
  boost::asio::awaitable<TouchOutcome> touch(tracker::TouchRequest request) {
    const auto timeout = touch_timeout(request);
    return touch(request, timeout);
  }

  /// Takes in every queued reply and event now.
  void drain();
  /// Commands sent whose reply has not been taken in yet.
  [[nodiscard]] std::size_t outstanding() const noexcept { return outstanding_; }

 private:
  struct Pending {
    explicit Pending(boost::asio::io_context& io) : timer(io) {}
    boost::asio::steady_timer timer;
    std::optional<CommandReply> reply;
  };
  void wait_for_wake();
  boost::asio::awaitable<std::optional<CommandReply>> call_as(
      std::uint64_t id, CommandBody body,
      std::chrono::steady_clock::duration timeout = kReplyTimeout);

  boost::asio::io_context& io_;
  TrackerChannel& channel_;
  EventHandler on_event_;
  boost::asio::posix::stream_descriptor wake_;
  std::uint64_t wake_count_ = 0;  ///< the eventfd's counter, read into here
  struct PendingTouch {
    explicit PendingTouch(boost::asio::io_context& io) : timer(io) {}
    boost::asio::steady_timer timer;
    std::optional<TouchEnd> end;
  };
  std::map<std::uint64_t, std::shared_ptr<Pending>> pending_;
  std::map<std::uint64_t, std::shared_ptr<PendingTouch>> touches_;
  std::uint64_t next_id_ = 1;
  std::size_t outstanding_ = 0;
  bool stopped_ = false;
};

}  // namespace contourd::daemon
