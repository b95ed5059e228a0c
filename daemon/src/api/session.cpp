// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
#include "contourd/daemon/api/session.hpp"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <boost/asio/co_spawn.hpp>
#include <boost/asio/detached.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/read.hpp>
#include <boost/asio/redirect_error.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <boost/asio/write.hpp>
#include <chrono>
#include <vector>

#include "contourd/daemon/api_convert.hpp"

namespace contourd::daemon::api {

namespace asio = boost::asio;
namespace v1 = contour::v1;
using asio::awaitable;
using asio::use_awaitable;
using namespace std::chrono_literals;
using wire::FrameDecoder;

namespace {

std::chrono::steady_clock::duration seconds(double s) {
  return std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(s));
}

std::string suppressed_note(std::uint64_t n) {
  return n == 0 ? std::string() : fmt::format(" ({} more like it not logged)", n);
}

}  // namespace

bool LogLimiter::allow(std::uint64_t& suppressed, Clock::time_point now) {
  if (burst_ < burst_max_ || now - last_ >= seconds(interval_s_)) {
    if (burst_ < burst_max_) ++burst_;
    last_ = now;
    suppressed = suppressed_;
    suppressed_ = 0;
    return true;
  }
  ++suppressed_;
  return false;
}

Session::Session(asio::io_context& io, RequestSink& sink, Socket socket, std::uint64_t id,
                 std::string peer, std::size_t max_frame_bytes, const IoConfig& io_config,
                 std::function<void(Session&)> on_finished)
    : Session(io, sink, Transport::plain(std::move(socket)), id, std::move(peer), max_frame_bytes,
              io_config, std::move(on_finished)) {}

Session::Session(asio::io_context& io, RequestSink& sink, std::unique_ptr<Transport> transport,
                 std::uint64_t id, std::string peer, std::size_t max_frame_bytes,
                 const IoConfig& io_config, std::function<void(Session&)> on_finished)
    : io_(io),
      sink_(sink),
      transport_(std::move(transport)),
      id_(id),
      peer_(std::move(peer)),
      max_frame_bytes_(max_frame_bytes),
      cfg_(io_config),
      on_finished_(std::move(on_finished)),
      decoder_(max_frame_bytes),
      wake_(io),
      work_(io),
      drained_(io),
      room_(io),
      push_timer_(io),
      discard_timer_(io),
      idle_timer_(io),
      write_timer_(io),
      frame_log_(io_config.log_interval_s),
      estop_log_(io_config.log_interval_s),
      own_handshake_log_(io_config.log_interval_s) {}

void Session::start() {
  if (transport_->is_tls()) {
    asio::co_spawn(
        io_, [self = shared_from_this()]() { return self->handshake_then_run(); }, asio::detached);
    return;
  }
  run();
}

awaitable<void> Session::handshake_then_run() {
  auto self = shared_from_this();
  // A client that connects and never completes the handshake holds a slot: it is cut off.
  idle_timer_.expires_after(seconds(cfg_.handshake_timeout_s));
  idle_timer_.async_wait([self](boost::system::error_code ec) {
    if (ec || self->established_) return;
    self->handshake_timed_out_ = true;
    // Logged before the close, so the line is there when the client sees the connection end.
    if (std::uint64_t n = 0; self->handshake_log_->allow(n))
      spdlog::warn(
          "client {} ({}): no TLS handshake within {} s (io.handshake_timeout_s): closed{}",
          self->id_, self->peer_, self->cfg_.handshake_timeout_s, suppressed_note(n));
    self->transport_->close();
  });
  boost::system::error_code ec;
  try {
    co_await transport_->handshake();
  } catch (const boost::system::system_error& e) {
    ec = e.code();
  }
  idle_timer_.cancel();
  if (!ec && !closing_) {
    established_ = true;
    spdlog::info("client {} ({}): TLS established, {}", id_, peer_, transport_->describe());
    run();
    co_return;
  }
  if (std::uint64_t n = 0; !handshake_timed_out_ && handshake_log_->allow(n)) {
    if (closing_)
      spdlog::info("client {} ({}): closed during the TLS handshake{}", id_, peer_,
                   suppressed_note(n));
    else
      spdlog::warn("client {} ({}): TLS handshake failed: {}: closed{}", id_, peer_, ec.message(),
                   suppressed_note(n));
  }
  closing_ = true;
  reader_done_ = processor_done_ = writer_done_ = true;
  finish();
}

void Session::run() {
  established_ = true;
  auto self = shared_from_this();
  asio::co_spawn(
      io_, [self]() { return self->reader(); }, asio::detached);
  asio::co_spawn(
      io_, [self]() { return self->processor(); }, asio::detached);
  asio::co_spawn(
      io_, [self]() { return self->writer(); }, asio::detached);
  asio::co_spawn(
      io_, [self]() { return self->idle_watch(); }, asio::detached);
}

void Session::send(const v1::ServerMessage& m, bool droppable) {
  if (writer_done_ || (closing_ && droppable)) return;
  if (droppable && queued_bytes_ > cfg_.max_queued_bytes) {
    ++dropped_;
    return;
  }
  std::string f = wire::encode_frame(m);
  queued_bytes_ += f.size();
  outq_.push_back(std::move(f));
  wake_.cancel();
}

void Session::send_event(const v1::ServerMessage& m) {
  if (writer_done_ || closing_) return;
  if (queued_bytes_ > 4 * static_cast<std::size_t>(cfg_.max_queued_bytes)) {
    spdlog::warn(
        "client {}: not reading its pushes ({} bytes queued, io.max_queued_bytes {}): events "
        "would be lost; closing the connection",
        id_, queued_bytes_, cfg_.max_queued_bytes);
    close();
    return;
  }
  send(m);
}

void Session::subscribe(double rate_hz, bool events, bool points) {
  rate_hz_ = rate_hz;
  events_ = events;
  points_ = points;
  points_at_ = {};
  ++points_gen_;
  const bool was = subscribed_;
  subscribed_ = true;
  if (!was) {
    auto self = shared_from_this();
    const std::uint64_t gen = ++sub_gen_;
    asio::co_spawn(
        io_, [self, gen]() { return self->pusher(gen); }, asio::detached);
  }
}

void Session::unsubscribe() {
  subscribed_ = false;
  events_ = false;
  points_ = false;
  ++points_gen_;
  ++sub_gen_;
  push_timer_.cancel();
  last_request_ = std::chrono::steady_clock::now();
}

void Session::close() {
  closing_ = true;
  transport_->close();
  wake_.cancel();
  work_.cancel();
  drained_.cancel();
  room_.cancel();
  push_timer_.cancel();
  discard_timer_.cancel();
  idle_timer_.cancel();
  write_timer_.cancel();
  ++sub_gen_;
}

awaitable<void> Session::wait_drained() {
  while (queued_bytes_ > cfg_.max_queued_bytes && !writer_done_) {
    if (!backpressure_logged_) {
      spdlog::warn("client {}: not reading its responses ({} bytes queued); pausing its requests",
                   id_, queued_bytes_);
      backpressure_logged_ = true;
    }
    room_.expires_at(asio::steady_timer::time_point::max());
    boost::system::error_code ec;
    co_await room_.async_wait(asio::redirect_error(use_awaitable, ec));
  }
}

awaitable<void> Session::reader() {
  auto self = shared_from_this();
  std::vector<char> buf(65536);
  bool sync_lost = false;
  try {
    for (;;) {
      bool need_more = false;
      // Every complete frame is taken in ahead of answering, so an EStop behind a backlog is
      // seen at once; what waits is bounded by kMaxPendingRequestBytes.
      while (pending_bytes_ < kMaxPendingRequestBytes) {
        const auto r = decoder_.next();
        if (r == FrameDecoder::Result::kNeedMore) {
          need_more = true;
          break;
        }
        if (r == FrameDecoder::Result::kFrame) {
          v1::Request req;
          const auto f = decoder_.frame();
          if (!req.ParseFromArray(f.data(), static_cast<int>(f.size()))) {
            if (std::uint64_t n = 0; frame_log_.allow(n))
              spdlog::warn("client {}: malformed frame ({} bytes) ignored{}", id_, f.size(),
                           suppressed_note(n));
            // Answered in its place among the queued requests.
            pending_bytes_ += f.size();
            pending_.push_back({v1::Request(), f.size(), true, std::nullopt});
            work_.cancel();
            continue;
          }
          last_request_ = std::chrono::steady_clock::now();
          if (req.body_case() == v1::Request::kEstop && !estop_in_flight_) {
            estop_in_flight_ = true;
            asio::co_spawn(
                io_, [self, req]() { return self->estop_now(req); }, asio::detached);
            continue;
          }
          pending_bytes_ += f.size();
          pending_.push_back({std::move(req), f.size(), false, std::nullopt});
          work_.cancel();
          continue;
        }
        v1::ServerMessage m;
        if (r == FrameDecoder::Result::kTooLarge) {
          spdlog::warn("client {}: frame of {} bytes exceeds the limit of {} bytes; closing", id_,
                       decoder_.declared_size(), max_frame_bytes_);
          set_error(
              *m.mutable_response(), v1::Error::FRAME_TOO_LARGE, "",
              fmt::format("frame of {} bytes exceeds the limit of {} bytes; closing the connection",
                          decoder_.declared_size(), max_frame_bytes_));
        } else {
          spdlog::warn("client {}: invalid length prefix; closing", id_);
          set_error(*m.mutable_response(), v1::Error::MALFORMED_FRAME, "",
                    "invalid varint32 length prefix; closing the connection");
        }
        pending_.push_back({v1::Request(), 0, false, std::move(m)});
        work_.cancel();
        sync_lost = true;
        break;
      }
      if (sync_lost) break;
      // Back-pressure: a client that does not read its answers, or whose requests wait
      // unanswered beyond one read, is not read until they drain (its memory stays bounded;
      // the other clients are unaffected).
      while (!writer_done_ && !closing_ &&
             (pending_bytes_ >= kMaxPendingRequestBytes || queued_bytes_ > cfg_.max_queued_bytes)) {
        drained_.expires_at(asio::steady_timer::time_point::max());
        boost::system::error_code ec;
        co_await drained_.async_wait(asio::redirect_error(use_awaitable, ec));
      }
      if (writer_done_ || closing_) break;
      if (!need_more) continue;  // frames still buffered from the last read
      const std::size_t n = co_await transport_->read_some(asio::buffer(buf));
      decoder_.append(buf.data(), n);
    }
    if (!sync_lost) co_return finish_reader();
    // The stream is out of sync: the requests before the bad frame are answered, then the
    // error (processor()); meanwhile what the client still sends is discarded, so closing
    // does not reset the connection before it reads the error.
    for (;;) (void)co_await transport_->read_some(asio::buffer(buf));
  } catch (const boost::system::system_error& e) {
    if (!sync_lost && decoder_.buffered() > 0)
      spdlog::warn(
          "client {}: connection ended inside a frame ({} bytes buffered{}): truncated frame "
          "dropped",
          id_, decoder_.buffered(),
          decoder_.pending_size() ? fmt::format(" of {}", decoder_.pending_size()) : std::string());
    else if (e.code() != asio::error::eof && e.code() != asio::error::operation_aborted &&
             e.code() != asio::error::bad_descriptor)
      spdlog::debug("client {}: read: {}", id_, e.code().message());
  } catch (const std::exception& e) {
    spdlog::error("client {}: {}", id_, e.what());
  }
  finish_reader();
}

void Session::close_after_sync_loss() {
  // The writer delivers what is queued, the error last, then shuts down its side; a client
  // that never closes is cut off after a few seconds.
  closing_ = true;
  wake_.cancel();
  discard_timer_.expires_after(3s);
  discard_timer_.async_wait([self = shared_from_this()](boost::system::error_code ec) {
    if (!ec) self->transport_->close();
  });
}

void Session::finish_reader() {
  reader_done_ = true;
  discard_timer_.cancel();
  work_.cancel();
  if (pending_.empty() && !answering_ && !estop_in_flight_) {
    closing_ = true;
    wake_.cancel();
  }
  if (writer_done_ && processor_done_) finish();
}

awaitable<void> Session::answer(const v1::Request& req) {
  if (reserve_ && req.body_case() != v1::Request::kEstop &&
      req.body_case() != v1::Request::kGetStatus) {
    v1::ServerMessage m;
    m.mutable_response()->set_request_id(req.request_id());
    set_error(*m.mutable_response(), v1::Error::UNAVAILABLE, "",
              fmt::format("this connection has a reserve slot ({}): only EStop and GetStatus are "
                          "answered on it; close other connections, or raise {}",
                          reserve_why_, "api.max_clients or io.max_clients_per_uid"));
    send(m);
    co_return;
  }
  co_await sink_.handle(*this, req);
}

awaitable<void> Session::estop_now(v1::Request req) {
  auto self = shared_from_this();
  if (std::uint64_t n = 0; estop_log_.allow(n))
    spdlog::warn("client {} ({}): EMERGENCY STOP{}", id_, peer_, suppressed_note(n));
  try {
    co_await answer(req);
  } catch (const std::exception& e) {
    spdlog::error("client {}: EStop: {}", id_, e.what());
  }
  estop_in_flight_ = false;
  // The client may have closed its side while the EStop was answered: its answer is out, so
  // the writer may finish once the rest is.
  if (reader_done_ && pending_.empty() && !answering_) {
    closing_ = true;
    wake_.cancel();
  }
}

awaitable<void> Session::processor() {
  auto self = shared_from_this();
  std::uint32_t in_batch = 0;
  try {
    for (;;) {
      if (closing_) break;
      if (pending_.empty()) {
        if (reader_done_) break;
        in_batch = 0;
        work_.expires_at(asio::steady_timer::time_point::max());
        boost::system::error_code ec;
        co_await work_.async_wait(asio::redirect_error(use_awaitable, ec));
        continue;
      }
      co_await wait_drained();
      if (writer_done_) break;
      Pending p = std::move(pending_.front());
      pending_bytes_ -= p.bytes;
      pending_.pop_front();
      if (p.fatal) {
        send(*p.fatal);
        close_after_sync_loss();
        break;
      }
      if (p.malformed) {
        v1::ServerMessage m;
        set_error(*m.mutable_response(), v1::Error::MALFORMED_FRAME, "",
                  fmt::format("a {}-byte frame did not parse as contour.v1.Request", p.bytes));
        send(m);
        if (++in_batch >= cfg_.requests_per_batch) {
          in_batch = 0;
          co_await asio::post(io_, use_awaitable);
        }
        continue;
      }
      const v1::Request& req = p.req;
      drained_.cancel();  // the reader may read again
      if (req.body_case() == v1::Request::kEstop) {
        if (std::uint64_t n = 0; estop_log_.allow(n))
          spdlog::warn("client {} ({}): EMERGENCY STOP{}", id_, peer_, suppressed_note(n));
      }
      answering_ = true;
      co_await answer(req);
      answering_ = false;
      last_request_ = std::chrono::steady_clock::now();
      if (writer_done_) break;
      // A turn for the other clients, the timers and the tracker's events.
      if (++in_batch >= cfg_.requests_per_batch) {
        in_batch = 0;
        co_await asio::post(io_, use_awaitable);
      }
    }
  } catch (const std::exception& e) {
    spdlog::error("client {}: {}", id_, e.what());
  }
  answering_ = false;
  processor_done_ = true;
  pending_.clear();
  pending_bytes_ = 0;
  if (reader_done_ && !estop_in_flight_) {
    closing_ = true;
    wake_.cancel();
  }
  if (reader_done_ && writer_done_) finish();
}

awaitable<void> Session::writer() {
  auto self = shared_from_this();
  try {
    for (;;) {
      if (outq_.empty()) {
        if (closing_) break;
        wake_.expires_at(asio::steady_timer::time_point::max());
        boost::system::error_code ec;
        co_await wake_.async_wait(asio::redirect_error(use_awaitable, ec));
        continue;
      }
      std::string f = std::move(outq_.front());
      outq_.pop_front();
      // A client that stops reading with a write in flight is cut off after the write timeout.
      write_timer_.expires_after(seconds(cfg_.write_timeout_s));
      write_timer_.async_wait(
          [self, id = id_, t = cfg_.write_timeout_s](boost::system::error_code ec) {
            if (ec) return;
            spdlog::warn("client {}: a write did not finish in {} s (io.write_timeout_s): closing",
                         id, t);
            self->close();
          });
      co_await transport_->write(asio::buffer(f));
      write_timer_.cancel();
      queued_bytes_ -= f.size();
      if (queued_bytes_ <= cfg_.max_queued_bytes) {
        drained_.cancel();
        room_.cancel();
      }
    }
    // TLS's close_notify exchange is bounded by the write timeout as a write is.
    write_timer_.expires_after(seconds(cfg_.write_timeout_s));
    write_timer_.async_wait([self](boost::system::error_code ec) {
      if (!ec) self->transport_->close();
    });
    co_await transport_->end_sending(reader_done_);
  } catch (const boost::system::system_error& e) {
    if (e.code() != asio::error::operation_aborted && e.code() != asio::error::bad_descriptor)
      spdlog::debug("client {}: write: {}", id_, e.code().message());
    transport_->close();
  }
  write_timer_.cancel();
  writer_done_ = true;
  outq_.clear();
  queued_bytes_ = 0;
  drained_.cancel();
  room_.cancel();
  work_.cancel();
  if (reader_done_ && processor_done_) finish();
}

awaitable<void> Session::idle_watch() {
  auto self = shared_from_this();
  const auto started = std::chrono::steady_clock::now();
  while (!finished_ && !closing_) {
    const auto limit = seconds(reserve_ ? cfg_.reserve_timeout_s : cfg_.idle_timeout_s);
    const auto from = reserve_ ? started : last_request_;
    idle_timer_.expires_at(from + limit);
    boost::system::error_code ec;
    co_await idle_timer_.async_wait(asio::redirect_error(use_awaitable, ec));
    if (finished_ || closing_) break;
    if (ec) continue;
    const auto now = std::chrono::steady_clock::now();
    if (reserve_) {
      spdlog::info("client {}: reserve slot held {} s (io.reserve_timeout_s): closing", id_,
                   cfg_.reserve_timeout_s);
      close();
      break;
    }
    // A subscriber waits for pushes, and a request being answered is not idleness.
    if (subscribed_ || answering_ || !pending_.empty() || estop_in_flight_) {
      last_request_ = now;
      continue;
    }
    if (now - last_request_ < limit) continue;
    spdlog::info("client {}: no request and no subscription for {} s (io.idle_timeout_s): closing",
                 id_, cfg_.idle_timeout_s);
    close();
    break;
  }
}

awaitable<void> Session::pusher(std::uint64_t gen) {
  auto self = shared_from_this();
  while (subscribed_ && gen == sub_gen_ && !writer_done_) {
    push_timer_.expires_after(seconds(1.0 / rate_hz_));
    boost::system::error_code ec;
    co_await push_timer_.async_wait(asio::redirect_error(use_awaitable, ec));
    if (!subscribed_ || gen != sub_gen_ || writer_done_) break;
    v1::ServerMessage m;
    if (sink_.fill_status_for(*this, *m.mutable_status_update())) send(m, true);
    // Points are never dropped: while the client does not read, they wait in the store.
    if (points_ && queued_bytes_ <= cfg_.max_queued_bytes) co_await push_points(gen);
  }
}

awaitable<void> Session::push_points(std::uint64_t gen) {
  const std::uint64_t points_gen = points_gen_;
  v1::ServerMessage m;
  const PointsCursor next =
      co_await sink_.next_points(points_at_, kPointsPerPush, *m.mutable_points());
  // A Subscribe while the store was read starts over; the read's result is not this one's.
  if (!subscribed_ || gen != sub_gen_ || writer_done_ || points_gen != points_gen_) co_return;
  points_at_ = next;
  if (m.points().points_size() > 0) send(m);
}

void Session::finish() {
  if (finished_) return;
  finished_ = true;
  transport_->close();
  push_timer_.cancel();
  idle_timer_.cancel();
  write_timer_.cancel();
  ++sub_gen_;
  if (dropped_ > 0)
    spdlog::info("client {}: {} status updates dropped (slow reader)", id_, dropped_);
  if (on_finished_) on_finished_(*this);
}

// ---------------------------------------------------------------------------------------------

void Sessions::deliver(const v1::ServerMessage& m) {
  for (auto& [id, s] : by_id_)
    if (s->wants_events()) s->send_event(m);
}

void Sessions::push_event(const v1::ServerMessage& m, std::uint64_t store_ends) {
  const bool ready = !committed_ || store_ends == 0 || committed_() >= store_ends;
  if (held_.empty() && ready) {
    deliver(m);
    return;
  }
  held_.push_back({m, committed_ ? store_ends : 0});
  release();
}

void Sessions::release() {
  while (!held_.empty()) {
    const Held& h = held_.front();
    if (h.store_ends != 0 && committed_ && committed_() < h.store_ends) break;
    deliver(h.m);
    held_.pop_front();
  }
  if (!held_.empty()) poll_later();
}

void Sessions::poll_later() {
  if (polling_ || !poll_) return;
  polling_ = true;
  // The store thread commits within its batch interval; checking every 2 ms adds little to it.
  poll_->expires_after(2ms);
  poll_->async_wait([this](boost::system::error_code ec) {
    polling_ = false;
    if (ec) return;
    release();
  });
}

}  // namespace contourd::daemon::api
