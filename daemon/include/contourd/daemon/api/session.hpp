#pragma once
// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
/// @file
/// One API client connection, bounded in what it may cost: it reads framed requests ahead of
/// answering them (an EStop among them is handled at once, ahead of the queued ones), answers
/// at most io.requests_per_batch before other clients get a turn, stops reading while its
/// answers are not read (back-pressure) or its queued requests exceed one read, drops status
/// pushes above io.max_queued_bytes but never an event (a client that lets events pile up to
/// four times that is disconnected) nor a point (points wait in the store while that much is
/// queued, and go a page per push), closes an idle connection (no request, no subscription)
/// and one whose write does not finish in io.write_timeout_s. A connection in a reserve slot
/// (Listener) is answered EStop and GetStatus only. Over TLS (tls.hpp) nothing is read before
/// the handshake, which must end within io.handshake_timeout_s; a failed one closes only its
/// connection and is logged at a rate limit shared by all connections. Thread: the I/O thread.

#include <boost/asio/awaitable.hpp>
#include <boost/asio/generic/stream_protocol.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/steady_timer.hpp>
#include <chrono>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>

#include "contour/v1/api.pb.h"
#include "contour/v1/framing.hpp"
#include "contourd/daemon/api/auth.hpp"
#include "contourd/daemon/api/tls.hpp"
#include "contourd/daemon/config.hpp"

namespace contourd::daemon::api {

class Session;

/// How far a points subscriber (Subscribe.points) has been sent the contour being recorded.
struct PointsCursor {
  std::int64_t contour_id = 0;  ///< the contour its points came from; 0: none sent yet
  std::uint32_t offset = 0;     ///< points of `contour_id` sent: the index of the next one
};

/// What a session hands its requests to.
class RequestSink {
 public:
  virtual ~RequestSink() = default;
  /// Handles one request; the response goes out through s.send().
  virtual boost::asio::awaitable<void> handle(Session& s, const contour::v1::Request& req) = 0;
  /// The status a push to `s` carries; false: no push now (an earlier event is still held
  /// until its record is committed, and the status must not overtake it).
  virtual bool fill_status_for(const Session& s, contour::v1::Status& out) = 0;
  /// The points of the contour being recorded (or the last one) that follow `from`, at most
  /// `max_points`, as far as the store has committed them, into `out` (none: nothing new);
  /// returns the cursor after them. A cursor on another contour starts at the current one's
  /// first point.
  virtual boost::asio::awaitable<PointsCursor> next_points(PointsCursor from,
                                                           std::uint32_t max_points,
                                                           contour::v1::PointsUpdate& out) = 0;
};

/// Logs the first `burst` of a kind of line, then at most one per interval with a count of
/// those left out.
class LogLimiter {
 public:
  using Clock = std::chrono::steady_clock;
  static constexpr int kBurst = 5;
  explicit LogLimiter(double interval_s, int burst = kBurst)
      : interval_s_(interval_s), burst_max_(burst) {}
  /// True if this line may be logged; `suppressed` is then how many were left out before it.
  bool allow(std::uint64_t& suppressed) { return allow(suppressed, Clock::now()); }
  /// The same at `now` (the caller's clock, for tests).
  bool allow(std::uint64_t& suppressed, Clock::time_point now);

 private:
  double interval_s_;
  int burst_max_;
  int burst_ = 0;
  std::uint64_t suppressed_ = 0;
  Clock::time_point last_{};
};

class Session : public std::enable_shared_from_this<Session> {
 public:
  /// Requests read ahead of answering are bounded by this many bytes (one read's worth).
  static constexpr std::size_t kMaxPendingRequestBytes = 64U << 10;
  /// A points push carries at most this many points (about 70 kB); the rest follow in the next
  /// pushes, and none is read while io.max_queued_bytes are queued.
  static constexpr std::uint32_t kPointsPerPush = 500;

  Session(boost::asio::io_context& io, RequestSink& sink, std::unique_ptr<Transport> transport,
          std::uint64_t id, std::string peer, std::size_t max_frame_bytes,
          const IoConfig& io_config, std::function<void(Session&)> on_finished);
  /// A plain stream over `socket`.
  Session(boost::asio::io_context& io, RequestSink& sink, Socket socket, std::uint64_t id,
          std::string peer, std::size_t max_frame_bytes, const IoConfig& io_config,
          std::function<void(Session&)> on_finished);

  void start();
  /// Queues a response (or another message that must not be lost); `droppable`: a status push,
  /// dropped above io.max_queued_bytes.
  void send(const contour::v1::ServerMessage& m, bool droppable = false);
  /// Queues an event push: never dropped; a client with four times io.max_queued_bytes queued
  /// is not reading and is disconnected.
  void send_event(const contour::v1::ServerMessage& m);
  /// Starts (or changes) the pushes; `points`: PointsUpdates too, from the first point of the
  /// contour being recorded on.
  void subscribe(double rate_hz, bool events, bool points = false);
  void unsubscribe();
  [[nodiscard]] bool wants_events() const noexcept { return subscribed_ && events_; }
  void close();
  /// A reserve slot: only EStop and GetStatus are answered, closed after io.reserve_timeout_s.
  void set_reserve(std::string why) {
    reserve_ = true;
    reserve_why_ = std::move(why);
  }
  [[nodiscard]] bool reserve() const noexcept { return reserve_; }
  /// Where failed TLS handshakes are counted (shared by a listener's connections); without one
  /// the session's own limiter is used. `limiter` must outlive the session.
  void set_handshake_log(LogLimiter& limiter) noexcept { handshake_log_ = &limiter; }
  /// False until a TLS connection's handshake succeeded (true at once on a plain stream).
  [[nodiscard]] bool established() const noexcept { return established_; }
  [[nodiscard]] std::uint64_t id() const noexcept { return id_; }
  [[nodiscard]] const std::string& peer() const noexcept { return peer_; }
  /// Who the client is and what it has proved (auth.hpp); set at accept.
  [[nodiscard]] ConnectionAuth& auth() noexcept { return auth_; }
  [[nodiscard]] const ConnectionAuth& auth() const noexcept { return auth_; }
  /// Outgoing bytes queued (responses and pushes not yet written).
  [[nodiscard]] std::size_t queued_bytes() const noexcept { return queued_bytes_; }

 private:
  /// TLS: the handshake within io.handshake_timeout_s, then the other coroutines.
  boost::asio::awaitable<void> handshake_then_run();
  void run();
  boost::asio::awaitable<void> reader();
  boost::asio::awaitable<void> processor();
  boost::asio::awaitable<void> writer();
  boost::asio::awaitable<void> pusher(std::uint64_t gen);
  /// One points push: what the store has committed since the last one, a page at most.
  boost::asio::awaitable<void> push_points(std::uint64_t gen);
  boost::asio::awaitable<void> idle_watch();
  boost::asio::awaitable<void> estop_now(contour::v1::Request req);
  boost::asio::awaitable<void> answer(const contour::v1::Request& req);
  /// Waits until the outgoing queue is below io.max_queued_bytes (or the writer ended).
  boost::asio::awaitable<void> wait_drained();
  void finish_reader();
  void close_after_sync_loss();
  void finish();

  boost::asio::io_context& io_;
  RequestSink& sink_;
  std::unique_ptr<Transport> transport_;
  std::uint64_t id_;
  std::string peer_;
  std::size_t max_frame_bytes_;
  const IoConfig& cfg_;
  std::function<void(Session&)> on_finished_;
  wire::FrameDecoder decoder_;
  /// A request read and not answered yet.
  struct Pending {
    contour::v1::Request req;
    std::size_t bytes = 0;   ///< its frame's size
    bool malformed = false;  ///< did not parse: answered MALFORMED_FRAME in its turn
    /// The stream lost sync here (bad length prefix, frame too large): this error is sent in
    /// its turn, after the answers to the requests before it, and the connection then closes.
    std::optional<contour::v1::ServerMessage> fatal;
  };
  std::deque<Pending> pending_;
  std::size_t pending_bytes_ = 0;
  std::deque<std::string> outq_;
  std::size_t queued_bytes_ = 0;
  std::uint64_t dropped_ = 0;
  boost::asio::steady_timer wake_;        ///< the writer waits on it for output
  boost::asio::steady_timer work_;        ///< the processor waits on it for requests
  boost::asio::steady_timer drained_;     ///< the reader waits on it to read again
  boost::asio::steady_timer room_;        ///< the processor waits on it for room in the queue
  boost::asio::steady_timer push_timer_;  ///< the pusher's tick
  boost::asio::steady_timer discard_timer_;
  boost::asio::steady_timer idle_timer_;
  boost::asio::steady_timer write_timer_;
  std::chrono::steady_clock::time_point last_request_ = std::chrono::steady_clock::now();
  LogLimiter frame_log_;
  LogLimiter estop_log_;
  LogLimiter own_handshake_log_;
  LogLimiter* handshake_log_ = &own_handshake_log_;
  bool established_ = false;
  bool handshake_timed_out_ = false;
  std::string reserve_why_;
  bool reserve_ = false;
  bool estop_in_flight_ = false;
  bool answering_ = false;
  bool closing_ = false;
  bool backpressure_logged_ = false;
  bool reader_done_ = false;
  bool processor_done_ = false;
  bool writer_done_ = false;
  bool finished_ = false;
  bool subscribed_ = false;
  bool events_ = false;
  bool points_ = false;
  PointsCursor points_at_;
  std::uint64_t points_gen_ = 0;  ///< changes with each Subscribe: a read in flight is stale
  double rate_hz_ = 10.0;
  std::uint64_t sub_gen_ = 0;
  ConnectionAuth auth_;
};

/// The connected sessions by id, and the order of event pushes: an event that must wait for
/// the store (its contour's end committed) holds every later event and status push back.
class Sessions {
 public:
  void add(std::shared_ptr<Session> s) { by_id_[s->id()] = std::move(s); }
  void remove(std::uint64_t id) { by_id_.erase(id); }
  [[nodiscard]] std::size_t size() const noexcept { return by_id_.size(); }
  [[nodiscard]] std::shared_ptr<Session> find(std::uint64_t id) const {
    const auto it = by_id_.find(id);
    return it == by_id_.end() ? nullptr : it->second;
  }
  /// How many contour ends the store has committed (StoreWriter::ended()), and the timer that
  /// polls it while an event waits. Without it nothing is held.
  void set_store_ends(std::function<std::uint64_t()> committed,
                      std::shared_ptr<boost::asio::steady_timer> poll) {
    committed_ = std::move(committed);
    poll_ = std::move(poll);
  }
  /// Pushes `m` to every session subscribed to events, in order, once the store has committed
  /// `store_ends` contour ends (0: at once, unless an earlier event still waits).
  void push_event(const contour::v1::ServerMessage& m, std::uint64_t store_ends = 0);
  /// True while an event waits for the store (status pushes wait with it).
  [[nodiscard]] bool holding() const noexcept { return !held_.empty(); }
  void close_all() {
    for (auto& [id, s] : std::map(by_id_)) s->close();
    if (poll_) poll_->cancel();
  }

 private:
  struct Held {
    contour::v1::ServerMessage m;
    std::uint64_t store_ends = 0;
  };
  void deliver(const contour::v1::ServerMessage& m);
  void release();
  void poll_later();
  std::map<std::uint64_t, std::shared_ptr<Session>> by_id_;
  std::function<std::uint64_t()> committed_;
  std::shared_ptr<boost::asio::steady_timer> poll_;
  std::deque<Held> held_;
  bool polling_ = false;
};

}  // namespace contourd::daemon::api
