#pragma once
// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
/// @file
/// One API client connection: reads framed requests and hands them to a RequestSink one at a
/// time, writes responses and pushes in order, pauses a client that does not read its answers
/// (back-pressure), drops status pushes above a queue limit, and pushes status at the rate the
/// client subscribed to. Thread: the I/O thread.

#include <boost/asio/awaitable.hpp>
#include <boost/asio/generic/stream_protocol.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/steady_timer.hpp>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <string>

#include "contour/v1/api.pb.h"
#include "contour/v1/framing.hpp"
#include "contourd/daemon/api/auth.hpp"

namespace contourd::daemon::api {

using Socket = boost::asio::generic::stream_protocol::socket;

class Session;

/// What a session hands its requests to.
class RequestSink {
 public:
  virtual ~RequestSink() = default;
  /// Handles one request; the response goes out through s.send().
  virtual boost::asio::awaitable<void> handle(Session& s, const contour::v1::Request& req) = 0;
  /// The status a push to `s` carries.
  virtual void fill_status_for(const Session& s, contour::v1::Status& out) = 0;
};

class Session : public std::enable_shared_from_this<Session> {
 public:
  /// Status pushes are dropped while more than this is queued; requests pause above it.
  static constexpr std::size_t kMaxQueuedBytes = 4U << 20;

  Session(boost::asio::io_context& io, RequestSink& sink, Socket socket, std::uint64_t id,
          std::string peer, std::size_t max_frame_bytes, std::function<void(Session&)> on_finished);

  void start();
  /// Queues `m`; a droppable message (a push) is dropped above kMaxQueuedBytes.
  void send(const contour::v1::ServerMessage& m, bool droppable = false);
  void subscribe(double rate_hz, bool events);
  void unsubscribe();
  [[nodiscard]] bool wants_events() const noexcept { return subscribed_ && events_; }
  void close();
  [[nodiscard]] std::uint64_t id() const noexcept { return id_; }
  [[nodiscard]] const std::string& peer() const noexcept { return peer_; }
  /// Who the client is and what it has proved (auth.hpp); set at accept.
  [[nodiscard]] ConnectionAuth& auth() noexcept { return auth_; }
  [[nodiscard]] const ConnectionAuth& auth() const noexcept { return auth_; }

 private:
  boost::asio::awaitable<void> reader();
  void finish_reader();
  boost::asio::awaitable<void> writer();
  boost::asio::awaitable<void> pusher(std::uint64_t gen);
  void finish();

  boost::asio::io_context& io_;
  RequestSink& sink_;
  Socket socket_;
  std::uint64_t id_;
  std::string peer_;
  std::size_t max_frame_bytes_;
  std::function<void(Session&)> on_finished_;
  wire::FrameDecoder decoder_;
  std::deque<std::string> outq_;
  std::size_t queued_bytes_ = 0;
  std::uint64_t dropped_ = 0;
  boost::asio::steady_timer wake_;
  boost::asio::steady_timer push_timer_;
  boost::asio::steady_timer discard_timer_;
  bool closing_ = false;
  bool backpressure_logged_ = false;
  bool reader_done_ = false;
  bool writer_done_ = false;
  bool finished_ = false;
  bool subscribed_ = false;
  bool events_ = false;
  double rate_hz_ = 10.0;
  std::uint64_t sub_gen_ = 0;
  ConnectionAuth auth_;
};

/// The connected sessions by id.
class Sessions {
 public:
  void add(std::shared_ptr<Session> s) { by_id_[s->id()] = std::move(s); }
  void remove(std::uint64_t id) { by_id_.erase(id); }
  [[nodiscard]] std::size_t size() const noexcept { return by_id_.size(); }
  /// Sends `m` as a push to every session subscribed to events.
  void push_event(const contour::v1::ServerMessage& m) {
    for (auto& [id, s] : by_id_)
      if (s->wants_events()) s->send(m, true);
  }
  void close_all() {
    for (auto& [id, s] : std::map(by_id_)) s->close();
  }

 private:
  std::map<std::uint64_t, std::shared_ptr<Session>> by_id_;
};

}  // namespace contourd::daemon::api
