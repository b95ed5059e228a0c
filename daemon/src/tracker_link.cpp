// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
#include "contourd/daemon/tracker_link.hpp"

#include <unistd.h>

#include <boost/asio/buffer.hpp>
#include <boost/asio/redirect_error.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <cerrno>
#include <system_error>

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
}

asio::awaitable<std::optional<CommandReply>> TrackerLink::call(
    CommandBody body, std::chrono::steady_clock::duration timeout) {
  if (stopped_ || outstanding_ >= TrackerChannel::kSlots) co_return std::nullopt;
  TrackerCommand c;
  c.id = next_id_++;
  c.body = std::move(body);
  const std::uint64_t id = c.id;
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

}  // namespace contourd::daemon
