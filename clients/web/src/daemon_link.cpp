#include "daemon_link.hpp"

#include <exception>
#include <iostream>
#include <utility>

namespace contourd::web {

namespace v1 = contour::v1;
namespace cc = contourd::clients;
using Clock = std::chrono::steady_clock;

namespace {

// How long a motion command may leave the arm looking idle before the lease goes back: the
// status that shows the command under way can trail the reply by a tick or two.
constexpr auto kLeaseSettle = std::chrono::seconds(2);
// How long one wait for pushes lasts, so that queued jobs start soon after they arrive.
constexpr auto kPushPoll = std::chrono::milliseconds(20);

bool is_idle(v1::Activity a) {
  return a == v1::ACTIVITY_IDLE || a == v1::ACTIVITY_FAULT || a == v1::ACTIVITY_UNSPECIFIED;
}

}  // namespace

class DaemonLink::Session final : public LinkSession {
 public:
  Session(DaemonLink& link, cc::Client& client) : link_(link), client_(client) {}
  cc::Client& client() override { return client_; }

  void acquire_lease() override {
    v1::Request r;
    r.mutable_acquire_control()->set_client_name(link_.options_.client_name);
    (void)client_.call(std::move(r));
    holding_ = true;
    seen_busy_ = false;
    command_at_ = Clock::now();
  }

  void refresh_contours() override {
    v1::Request r;
    r.mutable_list_contours()->set_limit(100);
    const v1::Response resp = client_.call(std::move(r));
    if (link_.callbacks_.on_contours) link_.callbacks_.on_contours(resp.contours());
  }

  // Gives the lease back once the arm is idle after the last motion command.
  void watch_lease(const v1::Status& s) {
    if (!holding_) return;
    if (!is_idle(s.activity())) {
      seen_busy_ = true;
      return;
    }
    if (!seen_busy_ && Clock::now() - command_at_ < kLeaseSettle) return;
    holding_ = false;
    v1::Request r;
    r.mutable_release_control();
    (void)client_.call(std::move(r));
  }

 private:
  DaemonLink& link_;
  cc::Client& client_;
  bool holding_ = false;
  bool seen_busy_ = false;
  Clock::time_point command_at_{};
};

DaemonLink::DaemonLink(LinkOptions options, LinkCallbacks callbacks)
    : options_(std::move(options)), callbacks_(std::move(callbacks)) {}

DaemonLink::~DaemonLink() { stop(); }

void DaemonLink::start() {
  thread_ = std::thread([this] { run(); });
}

void DaemonLink::stop() {
  {
    const std::lock_guard lock(mutex_);
    stopping_ = true;
  }
  wake_.notify_all();
  if (thread_.joinable()) thread_.join();
}

void DaemonLink::submit(LinkJob job) {
  {
    const std::lock_guard lock(mutex_);
    // An e-stop goes before whatever waits (an export of a long contour, a list read).
    if (job.urgent)
      jobs_.push_front(std::move(job));
    else
      jobs_.push_back(std::move(job));
  }
  wake_.notify_all();
}

void DaemonLink::run() {
  std::string last_message;
  bool reported = false;
  for (;;) {
    {
      const std::lock_guard lock(mutex_);
      if (stopping_) break;
    }
    std::string message;
    try {
      cc::Client client(options_.address, options_.tls);
      if (options_.token) (void)client.authenticate(*options_.token);
      serve(client);  // returns when stopping
      break;
    } catch (const std::exception& e) {
      message = e.what();
    }
    if (connected_ || !reported || message != last_message) {
      connected_ = false;
      reported = true;
      last_message = message;
      if (callbacks_.on_connection) callbacks_.on_connection(false, message);
    }
    // While the daemon is away, jobs fail at once rather than wait for it.
    std::unique_lock lock(mutex_);
    const auto retry_at = Clock::now() + options_.retry_interval;
    while (!stopping_ && Clock::now() < retry_at) {
      while (!jobs_.empty()) {
        LinkJob job = std::move(jobs_.front());
        jobs_.pop_front();
        lock.unlock();
        if (job.fail) job.fail("the daemon is not connected: " + message);
        lock.lock();
      }
      wake_.wait_until(lock, retry_at, [&] { return stopping_ || !jobs_.empty(); });
    }
  }
  if (connected_ && callbacks_.on_connection) callbacks_.on_connection(false, "contour-web stops");
  std::unique_lock lock(mutex_);
  while (!jobs_.empty()) {
    LinkJob job = std::move(jobs_.front());
    jobs_.pop_front();
    lock.unlock();
    if (job.fail) job.fail("contour-web stops");
    lock.lock();
  }
}

void DaemonLink::serve(cc::Client& client) {
  Session session(*this, client);
  v1::Response config;
  {
    v1::Request r;
    r.mutable_get_config();
    config = client.call(std::move(r));
  }
  v1::Response status;
  {
    v1::Request r;
    r.mutable_get_status();
    status = client.call(std::move(r));
  }
  {
    v1::Request r;
    auto* sub = r.mutable_subscribe();
    sub->set_rate_hz(options_.status_rate_hz);
    sub->set_events(true);
    sub->set_points(true);
    (void)client.call(std::move(r));
  }
  connected_ = true;
  // Pages hear that the daemon is back before what it says.
  if (callbacks_.on_connection) callbacks_.on_connection(true, "connected to " + client.address());
  if (callbacks_.on_config) callbacks_.on_config(config.config());
  if (callbacks_.on_status) callbacks_.on_status(status.status());
  session.refresh_contours();

  v1::Activity activity = v1::ACTIVITY_UNSPECIFIED;
  for (;;) {
    // One job at a time off the queue, so an urgent one submitted meanwhile runs next.
    for (;;) {
      LinkJob job;
      {
        const std::lock_guard lock(mutex_);
        if (stopping_) return;
        if (jobs_.empty()) break;
        job = std::move(jobs_.front());
        jobs_.pop_front();
      }
      try {
        if (job.run) job.run(session);
      } catch (const std::exception& e) {
        // The connection broke (or a job let an error out): report it to this job; the rest
        // wait in the queue for the next connection's failure path; reconnect.
        if (job.fail) job.fail(e.what());
        throw;
      }
    }
    std::optional<v1::ServerMessage> push = client.next_push(kPushPoll);
    while (push) {
      switch (push->kind_case()) {
        case v1::ServerMessage::kStatusUpdate: {
          const v1::Status& s = push->status_update();
          if (callbacks_.on_status) callbacks_.on_status(s);
          session.watch_lease(s);
          // A trace or replay that ended (or began) changed the stored contours.
          if (s.activity() != activity) {
            activity = s.activity();
            session.refresh_contours();
          }
          break;
        }
        case v1::ServerMessage::kEvent:
          if (callbacks_.on_event) callbacks_.on_event(push->event());
          session.refresh_contours();
          break;
        case v1::ServerMessage::kPoints:
          if (callbacks_.on_points) callbacks_.on_points(push->points());
          break;
        default:
          break;
      }
      push = client.next_push(std::chrono::milliseconds(0));
    }
  }
}

}  // namespace contourd::web
