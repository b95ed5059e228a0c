// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
#include "contourd/daemon/tracker_link.hpp"

#include <unistd.h>

#include <algorithm>
#include <boost/asio/buffer.hpp>
#include <boost/asio/redirect_error.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <cerrno>
#include <cmath>
#include <system_error>

#include "contourd/tracker/wording.hpp"

namespace contourd::daemon {

namespace asio = boost::asio;

namespace {

int dup_or_throw(int fd) {
  const int copy = ::dup(fd);
  if (copy < 0)
    throw std::system_error(errno, std::generic_category(), "tracker link: dup eventfd");
  return copy;
}

}  // namespace

TrackerLink::TrackerLink(asio::io_context& io, TrackerChannel& channel, EventHandler on_event)
    : io_(io),
      channel_(channel),
      on_event_(std::move(on_event)),
      wake_(io, dup_or_throw(channel.wake_fd())) {}

TrackerLink::~TrackerLink() = default;

void TrackerLink::start() {
  stopped_ = false;
  wait_for_wake();
  drain();  // anything queued before we listened
}

void TrackerLink::stop() {
  stopped_ = true;
  boost::system::error_code ec;
  wake_.cancel(ec);
  for (auto& [id, p] : pending_) p->timer.cancel();
  for (auto& [id, t] : touches_) t->timer.cancel();
}

void TrackerLink::wait_for_wake() {
  wake_.async_read_some(asio::buffer(&wake_count_, sizeof wake_count_),
                        [this](boost::system::error_code ec, std::size_t) {
                          if (ec == asio::error::operation_aborted || stopped_) return;
                          drain();
                          wait_for_wake();
                        });
}

void TrackerLink::drain() {
  CommandReply r;
  while (channel_.poll_reply(r)) {
    if (outstanding_ > 0) --outstanding_;
    auto it = pending_.find(r.id);
    if (it == pending_.end()) {
      r.disposal = {};  // timed out: nobody waits for it; destroy what it hands back here
      continue;
    }
    it->second->reply = std::move(r);
    it->second->timer.cancel();
  }
  TrackerEvent e;
  while (channel_.poll_event(e))
    if (on_event_) on_event_(e);
  TouchEnd t;
  while (channel_.poll_touch_end(t)) {
    auto it = touches_.find(t.id);
    if (it == touches_.end()) continue;  // its caller gave up on it
    it->second->end = t;
    it->second->timer.cancel();
  }
}

asio::awaitable<std::optional<CommandReply>> TrackerLink::call(
    CommandBody body, std::chrono::steady_clock::duration timeout) {
  return call_as(next_id_++, std::move(body), timeout);
}

asio::awaitable<std::optional<CommandReply>> TrackerLink::call_as(
    std::uint64_t id, CommandBody body, std::chrono::steady_clock::duration timeout) {
  if (stopped_ || outstanding_ >= TrackerChannel::kSlots) co_return std::nullopt;
  TrackerCommand c;
  c.id = id;
  c.body = std::move(body);
  if (!channel_.send(std::move(c))) co_return std::nullopt;
  ++outstanding_;
  auto p = std::make_shared<Pending>(io_);
  pending_[id] = p;
  p->timer.expires_after(timeout);
  boost::system::error_code ec;
  co_await p->timer.async_wait(asio::redirect_error(asio::use_awaitable, ec));
  if (!p->reply) drain();  // a reply may be queued but its wake not handled yet
  pending_.erase(id);
  co_return std::move(p->reply);
}

bool TrackerLink::post(CommandBody body) {
  if (stopped_ || outstanding_ >= TrackerChannel::kSlots) return false;
  TrackerCommand c;
  c.id = next_id_++;
  c.body = std::move(body);
  if (!channel_.send(std::move(c))) return false;
  ++outstanding_;
  return true;
}

std::chrono::steady_clock::duration touch_timeout(const tracker::TouchRequest& r) {
  const double run_s = r.speed_m_s > 0.0 && std::isfinite(r.travel_max_m / r.speed_m_s)
                           ? 2.0 * r.travel_max_m / r.speed_m_s
                           : 0.0;
  // Each loaded level takes a few moves, each a settle and a force average; the rebias its
  // window.
  const double load_s =
      10.0 * static_cast<double>(std::min(r.read_force_count, tracker::kMaxReadForces)) +
      (std::isfinite(r.rebias_s) ? 2.0 * r.rebias_s : 0.0);
  return std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(60.0 + 2.0 * run_s + load_s));
}

asio::awaitable<TouchOutcome> TrackerLink::touch(tracker::TouchRequest request,
                                                 std::chrono::steady_clock::duration timeout) {
  TouchOutcome out;
  // Waiting before the reply, so that an end queued with it is not missed.
  auto t = std::make_shared<PendingTouch>(io_);
  const std::uint64_t id = next_id_++;
  touches_[id] = t;
  t->timer.expires_after(timeout);
  const std::optional<CommandReply> reply = co_await call_as(id, command::Touch{request});
  if (!reply || !reply->ok) {
    touches_.erase(id);
    out.kind = reply ? TouchOutcome::Kind::kRefused : TouchOutcome::Kind::kNoReply;
    out.message = reply ? reply->message : "the tracker thread did not answer the touch";
    co_return out;
  }
  if (!t->end && !stopped_) {
    boost::system::error_code ec;
    co_await t->timer.async_wait(asio::redirect_error(asio::use_awaitable, ec));
    if (!t->end) drain();  // an end may be queued but its wake not handled yet
  }
  touches_.erase(id);
  if (!t->end) {
    out.kind = TouchOutcome::Kind::kNoReply;
    out.message = stopped_ ? "the touch was cut short: the daemon is stopping"
                           : "no end of the touch within its timeout: aborting it";
    if (!stopped_) (void)co_await call(command::Abort{});
    co_return out;
  }
  const TouchEnd& end = *t->end;
  out.result = end.result;
  out.fault = end.fault;
  out.message = tracker::word_transition(end.event);
  if (end.completed) {
    out.kind = TouchOutcome::Kind::kDone;
  } else if (end.fault != tracker::FaultCode::kNone) {
    out.kind = TouchOutcome::Kind::kFault;
  } else {
    out.kind = TouchOutcome::Kind::kAborted;
    if (out.message.empty()) out.message = "the touch was aborted";
  }
  co_return out;
}

}  // namespace contourd::daemon
