// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
#include "contourd/daemon/api/session.hpp"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <boost/asio/co_spawn.hpp>
#include <boost/asio/detached.hpp>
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

Session::Session(asio::io_context& io, RequestSink& sink, Socket socket, std::uint64_t id,
                 std::string peer, std::size_t max_frame_bytes,
                 std::function<void(Session&)> on_finished)
    : io_(io),
      sink_(sink),
      socket_(std::move(socket)),
      id_(id),
      peer_(std::move(peer)),
      max_frame_bytes_(max_frame_bytes),
      on_finished_(std::move(on_finished)),
      decoder_(max_frame_bytes),
      wake_(io),
      push_timer_(io),
      discard_timer_(io) {}

void Session::start() {
  auto self = shared_from_this();
  asio::co_spawn(
      io_, [self]() { return self->reader(); }, asio::detached);
  asio::co_spawn(
      io_, [self]() { return self->writer(); }, asio::detached);
}

void Session::send(const v1::ServerMessage& m, bool droppable) {
  if (writer_done_ || (closing_ && droppable)) return;
  if (droppable && queued_bytes_ > kMaxQueuedBytes) {
    ++dropped_;
    return;
  }
  std::string f = wire::encode_frame(m);
  queued_bytes_ += f.size();
  outq_.push_back(std::move(f));
  wake_.cancel();
}

void Session::subscribe(double rate_hz, bool events) {
  rate_hz_ = rate_hz;
  events_ = events;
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
  ++sub_gen_;
  push_timer_.cancel();
}

void Session::close() {
  boost::system::error_code ec;
  socket_.close(ec);
  wake_.cancel();
  push_timer_.cancel();
  discard_timer_.cancel();
  ++sub_gen_;
}

awaitable<void> Session::reader() {
  auto self = shared_from_this();
  std::vector<char> buf(65536);
  bool sync_lost = false;
  try {
    for (;;) {
      for (;;) {
        const auto r = decoder_.next();
        if (r == FrameDecoder::Result::kNeedMore) break;
        if (r == FrameDecoder::Result::kFrame) {
          v1::Request req;
          const auto f = decoder_.frame();
          if (!req.ParseFromArray(f.data(), static_cast<int>(f.size()))) {
            spdlog::warn("client {}: malformed frame ({} bytes) ignored", id_, f.size());
            v1::ServerMessage m;
            set_error(*m.mutable_response(), v1::Error::MALFORMED_FRAME, "",
                      fmt::format("a {}-byte frame did not parse as contour.v1.Request", f.size()));
            send(m);
            continue;
          }
          co_await sink_.handle(*this, req);
          if (writer_done_) co_return finish_reader();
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
        send(m);
        sync_lost = true;
        break;
      }
      if (sync_lost) break;
      // Back-pressure: a client that sends requests but does not read the answers stops
      // being read until its queue drains (its memory stays bounded; others are unaffected).
      while (queued_bytes_ > kMaxQueuedBytes && !writer_done_) {
        if (!backpressure_logged_) {
          spdlog::warn(
              "client {}: not reading its responses ({} bytes queued); pausing its requests", id_,
              queued_bytes_);
          backpressure_logged_ = true;
        }
        discard_timer_.expires_after(5ms);
        boost::system::error_code ec;
        co_await discard_timer_.async_wait(asio::redirect_error(use_awaitable, ec));
      }
      if (writer_done_) break;
      const std::size_t n = co_await socket_.async_read_some(asio::buffer(buf), use_awaitable);
      decoder_.append(buf.data(), n);
    }
    // The stream is out of sync: let the writer deliver the error, discard what the client
    // still sends (so closing does not reset the connection before it reads the error),
    // and give up after a few seconds.
    closing_ = true;
    wake_.cancel();
    discard_timer_.expires_after(3s);
    discard_timer_.async_wait([self](boost::system::error_code ec) {
      if (!ec) {
        boost::system::error_code ignored;
        self->socket_.close(ignored);
      }
    });
    for (;;) (void)co_await socket_.async_read_some(asio::buffer(buf), use_awaitable);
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

void Session::finish_reader() {
  reader_done_ = true;
  closing_ = true;
  discard_timer_.cancel();
  wake_.cancel();
  if (writer_done_) finish();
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
      co_await asio::async_write(socket_, asio::buffer(f), use_awaitable);
      queued_bytes_ -= f.size();
    }
    boost::system::error_code ec;
    socket_.shutdown(Socket::shutdown_send, ec);
  } catch (const boost::system::system_error& e) {
    if (e.code() != asio::error::operation_aborted && e.code() != asio::error::bad_descriptor)
      spdlog::debug("client {}: write: {}", id_, e.code().message());
    boost::system::error_code ec;
    socket_.close(ec);
  }
  writer_done_ = true;
  outq_.clear();
  if (reader_done_) finish();
}

awaitable<void> Session::pusher(std::uint64_t gen) {
  auto self = shared_from_this();
  while (subscribed_ && gen == sub_gen_ && !writer_done_) {
    push_timer_.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
        std::chrono::duration<double>(1.0 / rate_hz_)));
    boost::system::error_code ec;
    co_await push_timer_.async_wait(asio::redirect_error(use_awaitable, ec));
    if (!subscribed_ || gen != sub_gen_ || writer_done_) break;
    v1::ServerMessage m;
    sink_.fill_status_for(*this, *m.mutable_status_update());
    send(m, true);
  }
}

void Session::finish() {
  if (finished_) return;
  finished_ = true;
  boost::system::error_code ec;
  socket_.close(ec);
  push_timer_.cancel();
  ++sub_gen_;
  if (dropped_ > 0)
    spdlog::info("client {}: {} status updates dropped (slow reader)", id_, dropped_);
  if (on_finished_) on_finished_(*this);
}

}  // namespace contourd::daemon::api
