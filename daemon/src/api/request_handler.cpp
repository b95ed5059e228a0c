// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
#include "contourd/daemon/api/request_handler.hpp"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <boost/asio/redirect_error.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/this_coro.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <chrono>
#include <cmath>
#include <ctime>
#include <exception>
#include <functional>
#include <memory>
#include <numbers>
#include <optional>
#include <stdexcept>

#include "contourd/daemon/api/compare.hpp"
#include "contourd/daemon/api/location_pose.hpp"
#include "contourd/daemon/api_convert.hpp"
#include "contourd/daemon/calibrate_options.hpp"
#include "contourd/daemon/locate_options.hpp"
#include "contourd/daemon/params_map.hpp"
#include "contourd/fit/outline.hpp"
#include "contourd/tracker/replay.hpp"
#include "contourd/tracker/wording.hpp"
#include "wall_clock.hpp"

#ifndef CONTOURD_VERSION
#define CONTOURD_VERSION "0.0.0"
#endif

namespace contourd::daemon::api {

namespace asio = boost::asio;
namespace v1 = contour::v1;
using asio::awaitable;

namespace {

constexpr std::uint32_t kMaxPointsPage = 5000;  // keeps a page well under 1 MiB
constexpr std::uint32_t kMaxContoursPage = 1000;

std::string now_name() {
  const auto t = std::chrono::system_clock::to_time_t(std::chrono::system_clock::now());
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "trace-%Y%m%d-%H%M%S", &tm);
  return buf;
}

/// Runs `f` on the store worker (or inline without one); the caller resumes on the I/O thread.
awaitable<void> on_store(StoreWorker* worker, std::function<void()> f) {
  if (worker == nullptr)
    f();
  else
    co_await worker->run(std::move(f));
}

}  // namespace

awaitable<void> RequestHandler::in_store(std::function<void()> f) {
  co_await on_store(p_.store_worker, std::move(f));
}

awaitable<void> RequestHandler::in_fit(std::function<void()> f) {
  co_await on_store(p_.fit_worker, std::move(f));
}

RequestHandler::RequestHandler(Parts parts)
    : p_(std::move(parts)), needs_reset_(std::move(p_.needs_reset)) {
  if (p_.auth == nullptr) {
    own_auth_ = std::make_unique<Authenticator>(p_.config.auth, p_.config.api.listen);
    p_.auth = own_auth_.get();
  }
}

awaitable<void> RequestHandler::handle(Session& s, const v1::Request& req) {
  v1::ServerMessage msg;
  ConnectionAuth& who = s.auth();
  if (who.unix_socket && !who.resolved) {
    const Role role = p_.auth->role_of(who);
    spdlog::info("client {} ({}): role {}", s.id(), s.peer(),
                 role == Role::kNone ? "none (EStop only)" : role_name(role));
  }
  // The one place a request is held against the connection's role.
  const google::protobuf::FieldDescriptor* field =
      v1::Request::descriptor()->FindFieldByNumber(req.body_case());
  const std::string what = field != nullptr ? field->message_type()->name() : "the request";
  if (auto refused = p_.auth->refusal(who, req.body_case(), what)) {
    // The first refusal of a connection is worth a warning; a client repeating it is not.
    if (who.refusals++ == 0)
      spdlog::warn("client {} ({}): {} refused: {}", s.id(), s.peer(), what, refused->message());
    auto& r = *msg.mutable_response();
    r.set_request_id(req.request_id());
    *r.mutable_error() = std::move(*refused);
  } else {
    co_await respond(&s, s.id(), req, *msg.mutable_response());
  }
  s.send(msg);
}

bool RequestHandler::fill_status_for(const Session& s, v1::Status& out) {
  fill_status(s.id(), out);
  out.set_role(role_name(s.auth().role));
  // The tracker queues a cycle's events before it publishes that cycle's status: taking them in
  // after reading the status pushes every event that happened before it first.
  p_.link.drain();
  return !p_.sessions.holding();
}

awaitable<PointsCursor> RequestHandler::next_points(PointsCursor from, std::uint32_t max_points,
                                                    v1::PointsUpdate& out) {
  const std::int64_t id = p_.tracker.status().contour_id;
  if (id == 0) co_return from;
  const PointsCursor at = from.contour_id == id ? from : PointsCursor{id, 0};
  // The writer's count is of the contour it writes (0 for any other): a contour that another
  // has followed since has nothing more to send.
  const std::uint64_t committed = p_.writer.committed(id);
  if (committed <= at.offset) co_return at;
  const auto n =
      static_cast<std::uint32_t>(std::min<std::uint64_t>(committed - at.offset, max_points));
  std::vector<tracker::ContourPoint> pts;
  try {
    co_await in_store([&] { pts = p_.store.points(id, at.offset, n); });
  } catch (const std::exception& e) {
    // Tried again with the next push; the status reports a store that cannot be read.
    spdlog::debug("store: points of contour {} from {}: {}", id, at.offset, e.what());
    co_return at;
  }
  // Committed and not there: the contour was deleted meanwhile; nothing of it is left to send.
  if (pts.empty()) co_return PointsCursor{id, static_cast<std::uint32_t>(committed)};
  out.set_contour_id(static_cast<std::uint64_t>(id));
  out.set_offset(at.offset);
  for (const auto& p : pts) fill_point(p, *out.add_points());
  co_return PointsCursor{id, at.offset + static_cast<std::uint32_t>(pts.size())};
}

awaitable<void> RequestHandler::authenticate(Session* s, const v1::Authenticate& m,
                                             v1::Response& r) {
  if (s == nullptr) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "", "Authenticate needs a connection");
    co_return;
  }
  ConnectionAuth& who = s->auth();
  if (who.failures >= kMaxFailures) {
    set_error(r, v1::Error::UNAUTHENTICATED, "authenticate.token",
              fmt::format("{} wrong tokens on this connection: it takes no more; reconnect",
                          who.failures));
    co_return;
  }
  const auto now = GuessBudget::Clock::now();
  if (!guesses_.try_take(now)) {
    // Spent by all connections together: the token is not looked at, and this connection's
    // count and delay grow as for a wrong one.
    ++who.failures;
    const double wait_s = guesses_.wait_s(now);
    std::uint64_t skipped = 0;
    if (budget_log_.allow(skipped, now))
      spdlog::warn(
          "client {} ({}): Authenticate refused unread: the daemon-wide budget of wrong "
          "tokens is spent ({} in a row, {:g} a minute back; auth.token_failure_burst, "
          "auth.token_failures_per_minute); {} more refused since the last such line",
          s->id(), s->peer(), guesses_.burst(), guesses_.per_minute(), skipped);
    asio::steady_timer wait(co_await asio::this_coro::executor);
    wait.expires_after(failure_penalty(who.failures).delay);
    boost::system::error_code ec;
    co_await wait.async_wait(asio::redirect_error(asio::use_awaitable, ec));
    set_error(r, v1::Error::UNAUTHENTICATED, "authenticate.token",
              fmt::format("too many wrong tokens on all connections together: no token is "
                          "compared for {:.0f} s (failure {} of {} on this connection); try "
                          "again later, or use the Unix socket",
                          std::ceil(wait_s), who.failures, kMaxFailures));
    co_return;
  }
  const Role granted = p_.auth->check_token(m.token());
  if (granted != Role::kNone) {
    guesses_.give_back();
    who.role = std::max(p_.auth->role_of(who), granted);
    spdlog::info("client {} ({}): authenticated as {}", s->id(), s->peer(), role_name(who.role));
    r.mutable_authenticated()->set_role(role_name(who.role));
    co_return;
  }
  ++who.failures;
  const FailurePenalty penalty = failure_penalty(who.failures);
  spdlog::warn("client {} ({}): wrong token ({} bytes), failure {} of {} on this connection",
               s->id(), s->peer(), m.token().size(), who.failures, kMaxFailures);
  // The answer waits: a guesser gets a few tries a second at most.
  asio::steady_timer wait(co_await asio::this_coro::executor);
  wait.expires_after(penalty.delay);
  boost::system::error_code ec;
  co_await wait.async_wait(asio::redirect_error(asio::use_awaitable, ec));
  set_error(r, v1::Error::UNAUTHENTICATED, "authenticate.token",
            fmt::format("wrong token (failure {} of {} on this connection{}); the token is the "
                        "content of the daemon's auth.operator_token_file or viewer_token_file",
                        who.failures, kMaxFailures,
                        penalty.locked ? ": no more are taken, reconnect" : ""));
}

void RequestHandler::fill_status(std::uint64_t session, v1::Status& out) {
  const StatusSnapshot snap = p_.tracker.status();
  daemon::fill_status(snap, p_.config.loop.period_s, p_.tracker.options().sim_speed, out);
  out.set_backend(p_.backend.name);
  out.set_uptime_s(
      std::chrono::duration<double>(std::chrono::steady_clock::now() - started_).count());
  out.set_connected_clients(static_cast<std::uint32_t>(p_.sessions.size()));
  out.set_lease_held(p_.lease.held());
  out.set_you_hold_control(p_.lease.held_by(session));
  if (p_.lease.held()) {
    out.set_lease_holder(p_.lease.orphaned()
                             ? p_.lease.holder_name() + ", connection lost: its lease waits for it"
                             : p_.lease.holder_name());
    out.set_lease_holder_session_id(p_.lease.holder());
  }
  for (const tracker::SearchLine& l : search_lines_) {
    auto* seg = out.add_search_lines();
    seg->set_x0_mm(l.from_m.x * 1e3);
    seg->set_y0_mm(l.from_m.y * 1e3);
    seg->set_x1_mm(l.to_m.x * 1e3);
    seg->set_y1_mm(l.to_m.y * 1e3);
  }
  out.set_points_stored(p_.writer.committed(snap.contour_id));
  if (std::string err = p_.writer.last_error(); !err.empty()) {
    // While records wait for the disk the store is at fault, whatever the tracker is doing.
    if (p_.writer.held() > 0 && out.fault() == v1::FAULT_NONE) {
      out.set_fault(v1::FAULT_STORE);
      out.set_fault_message(err);
    }
    out.set_store_error(std::move(err));
  }
  out.set_calibration_id(static_cast<std::uint64_t>(p_.models.active_id()));
  out.set_needs_reset(!needs_reset_.empty());
  if (!lease_lost_.empty() && out.fault() == v1::FAULT_NONE) {
    out.set_fault(v1::FAULT_LEASE_LOST);
    out.set_fault_message(lease_lost_);
  }
  if (!needs_reset_.empty() && out.activity() == v1::ACTIVITY_IDLE) out.set_message(needs_reset_);
  // Between touches the tracker is idle, and the fallback trace is a trace: the locate is
  // what it is doing.
  if (locating_.active && out.activity() != v1::ACTIVITY_FAULT) {
    out.set_activity(v1::ACTIVITY_LOCATING);
    out.set_message(locating_.message);
  }
  if (calibrating_.active && out.activity() != v1::ACTIVITY_FAULT) {
    out.set_activity(v1::ACTIVITY_CALIBRATING);
    out.set_message(calibrating_.message);
  }
  // A device fault reaches the status with what the driver says (the tracker thread only
  // knows that the arm or the sensor is not ok). While idle the tracker has no fault of its
  // own: the device's shows until it recovers or ResetFault resets it.
  if (const std::string dev = p_.health.describe(); !dev.empty()) {
    if (out.fault() == v1::FAULT_NONE) {
      out.set_fault(to_proto(p_.health.fault()));
      out.set_fault_message(dev);
    } else {
      const std::string& tracker_text = out.fault_message();
      out.set_fault_message(tracker_text.empty() ? dev : tracker_text + " [" + dev + "]");
    }
  }
}

void RequestHandler::publish_event(const TrackerEvent& e, Sessions& sessions) {
  const char* phase = tracker::to_string(e.phase);
  std::string text = tracker::word_transition(e.event);
  if (e.fault != tracker::FaultCode::kNone)
    spdlog::warn("tracker: {} (fault {}): {}", phase, tracker::to_string(e.fault), text);
  else
    spdlog::info("tracker: {}{}{}", phase, text.empty() ? "" : ": ", text);
  p_.notifier.status(
      fmt::format("{}{}", phase, e.contour_id ? fmt::format(", contour {}", e.contour_id) : ""));
  if (e.fault == tracker::FaultCode::kArm || e.fault == tracker::FaultCode::kSensorStale ||
      e.fault == tracker::FaultCode::kSensorRange) {
    if (const std::string dev = p_.health.describe(); !dev.empty()) {
      text += " [" + dev + "]";
      spdlog::warn("tracker fault caused by: {}", dev);
    }
  }
  v1::ServerMessage m;
  fill_event(e, text, *m.mutable_event());
  sessions.push_event(m, e.store_ends);
}

bool RequestHandler::need_lease(std::uint64_t session, v1::Response& r, const char* what) {
  std::string why = p_.lease.refusal(session, what);
  if (why.empty()) return true;
  set_error(r, v1::Error::NOT_LEASE_HOLDER, "", std::move(why));
  return false;
}

awaitable<void> RequestHandler::simple_command(CommandBody body, v1::Response& r,
                                               const char* what) {
  const auto reply = co_await p_.link.call(std::move(body));
  if (!reply) {
    set_error(r, v1::Error::UNAVAILABLE, "",
              fmt::format("{}: the tracker thread did not answer", what));
  } else if (!reply->ok) {
    set_error(r, v1::Error::BUSY, "", fmt::format("{}: {}", what, reply->message));
  } else {
    r.mutable_ack()->set_message(reply->message);
  }
}

bool RequestHandler::refuse_needs_reset(v1::Response& r, const char* what) {
  if (needs_reset_.empty()) return false;
  set_error(r, v1::Error::NEEDS_RESET, "", fmt::format("{} refused: {}", what, needs_reset_));
  return true;
}

bool RequestHandler::motion_running() const {
  const Activity a = p_.tracker.status().activity;
  return (a != Activity::kIdle && a != Activity::kFault) || locating_.active || calibrating_.active;
}

awaitable<void> RequestHandler::watch_orphaned_lease(std::uint64_t generation) {
  // Polled: the grace runs on the tracker's clock (sim time in lock-step), which no timer
  // follows.
  asio::steady_timer timer(co_await asio::this_coro::executor);
  const std::uint64_t holder = p_.lease.holder();
  const double t0_s = p_.tracker.status().t_s;
  const double grace_s = p_.config.lease.grace_s;
  spdlog::warn(
      "client {} lost its connection during its motion: the motion goes on for {} s for it to "
      "come back with its session token, then it is aborted",
      holder, grace_s);
  for (;;) {
    if (p_.stopping() || p_.lease.generation() != generation) co_return;
    if (!motion_running()) {
      p_.lease.drop_orphan();
      spdlog::info("the motion of client {} ended while it was away: lease released", holder);
      co_return;
    }
    const double t_s = p_.tracker.status().t_s;
    if (t_s - t0_s >= grace_s) break;
    timer.expires_after(std::chrono::milliseconds(10));
    boost::system::error_code ec;
    co_await timer.async_wait(asio::redirect_error(asio::use_awaitable, ec));
  }
  p_.lease.drop_orphan();
  lease_lost_ = fmt::format(
      "lease lost: client {} held the control lease and its connection was lost during the "
      "motion; it did not come back within {} s ([lease] grace_s): the motion was aborted",
      holder, grace_s);
  needs_reset_ = lease_lost_ + "; check the cell, then send ResetFault (contourctl reset)";
  if (locating_.active) locating_.abort = true;
  if (calibrating_.active) calibrating_.abort = true;
  const auto reply = co_await p_.link.call(command::LeaseLost{});
  spdlog::error("{}{}", lease_lost_,
                reply ? fmt::format(" ({})", reply->message)
                      : std::string(" (the tracker thread did not answer)"));
  v1::ServerMessage m;
  auto* e = m.mutable_event();
  const StatusSnapshot snap = p_.tracker.status();
  e->set_tracker_time_s(snap.t_s);
  e->set_phase(to_proto(snap.phase));
  e->set_fault(v1::FAULT_LEASE_LOST);
  e->set_message(lease_lost_);
  p_.sessions.push_event(m);
}

awaitable<void> RequestHandler::reset_fault(std::uint64_t session, v1::Response& r) {
  // The devices first, then the tracker's own fault.
  const DeviceResetReport devices = co_await p_.health.reset_faulted();
  const auto reply = co_await p_.link.call(command::ResetFault{});
  std::string acknowledged;
  if (!needs_reset_.empty() && reply && !devices.failed) {
    spdlog::warn("client {} acknowledged with ResetFault: {}", session, needs_reset_);
    acknowledged = "acknowledged: motion allowed again";
    needs_reset_.clear();
    lease_lost_.clear();
  }
  if (!reply) {
    set_error(r, v1::Error::UNAVAILABLE, "", "ResetFault: the tracker thread did not answer");
  } else if (!reply->ok && !acknowledged.empty() && devices.text.empty()) {
    r.mutable_ack()->set_message(acknowledged);
  } else if (!reply->ok && devices.text.empty()) {
    set_error(r, v1::Error::BUSY, "", fmt::format("ResetFault: {}", reply->message));
  } else if (devices.failed) {
    set_error(r, v1::Error::UNAVAILABLE, "", fmt::format("ResetFault: {}", devices.text));
  } else {
    r.mutable_ack()->set_message(devices.text.empty()
                                     ? std::string(reply->message)
                                     : devices.text + "; tracker: " + reply->message);
  }
}

namespace {

// Why a new recording would be refused for the store's sake (RESOURCE_EXHAUSTED), empty if
// it would not: records of the last one still wait for the disk, or too little is free.
std::string store_refusal(Store& store, const StoreWriter& writer, const StoreConfig& config) {
  // held() also counts the batch the store thread is writing now: records wait for the disk
  // only once a write has failed.
  if (const std::string err = writer.last_error(); writer.held() > 0 && !err.empty())
    return fmt::format(
        "store {}: {} record(s) wait in memory for the disk ({}); free space on its file "
        "system, then start again",
        store.path(), writer.held(), err);
  const std::uint64_t min_bytes = static_cast<std::uint64_t>(config.min_free_mb) << 20U;
  const auto free = store.free_bytes();
  if (free && *free < min_bytes)
    return fmt::format(
        "store {}: {:.1f} MB free on its file system, less than [store] min_free_mb = {}; free "
        "space (or delete contours) and start again",
        store.path(), static_cast<double>(*free) / (1024.0 * 1024.0), config.min_free_mb);
  return {};
}

}  // namespace

awaitable<void> RequestHandler::start_trace(const v1::StartTrace& m, v1::Response& r) {
  if (auto bad = check_name(m.name(), "start_trace.name")) {
    set_error(r, std::move(*bad));
    co_return;
  }
  if (std::string why = store_refusal(p_.store, p_.writer, p_.config.store); !why.empty()) {
    set_error(r, v1::Error::RESOURCE_EXHAUSTED, "", std::move(why));
    co_return;
  }
  TraceStart start;
  if (auto err = to_trace_start(m, p_.config.trace, p_.models.active(), start, p_.config.safety)) {
    set_error(r, std::move(*err));
    co_return;
  }
  if (p_.stopping()) {
    set_error(r, v1::Error::UNAVAILABLE, "", "contourd is stopping");
    co_return;
  }
  if (const auto st = p_.tracker.status(); st.activity != Activity::kIdle) {
    set_error(r, v1::Error::BUSY, "",
              fmt::format("the tracker is busy ({}); Abort or ResetFault first",
                          tracker::to_string(st.phase)));
    co_return;
  }
  command::StartTrace c;
  try {
    c.fresh = std::make_unique<tracker::Tracker>(p_.models.active(), start.params,
                                                 p_.config.safety.tracker);
  } catch (const std::invalid_argument& e) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "start_trace.params", e.what());
    co_return;
  }
  ContourMeta meta;
  meta.name = m.name().empty() ? now_name() : m.name();
  meta.created_unix_ms = now_unix_ms();
  meta.params = start.params;
  meta.start_x_m = start.request.start_m.x;
  meta.start_y_m = start.request.start_m.y;
  meta.heading_rad = start.request.heading_rad;
  meta.backend = p_.backend.name;
  meta.calibration = p_.models.active_name();
  meta.object = p_.backend.object_name;
  meta.joint_count = static_cast<std::uint32_t>(p_.models.active().joint_count());
  std::int64_t id = 0;
  try {
    co_await on_store(p_.store_worker, [&] { id = p_.store.create_contour(meta); });
  } catch (const std::exception& e) {
    set_error(r, v1::Error::INTERNAL, "", fmt::format("store: {}", e.what()));
    co_return;
  }
  c.request = start.request;
  c.contour_id = id;
  const auto reply = co_await p_.link.call(std::move(c));
  if (!reply) {
    // The command may still be taken later: keep the contour row so its points have a home
    // (the tracker thread ends it, or the next start marks it interrupted).
    set_error(
        r, v1::Error::UNAVAILABLE, "",
        fmt::format("the tracker thread did not answer in time; contour {} may still start", id));
    co_return;
  }
  if (!reply->ok) {
    try {
      co_await on_store(p_.store_worker, [&] { p_.store.remove(id); });
    } catch (const std::exception& e) {
      // The refusal is the answer; the row stays (the next start marks it interrupted).
      spdlog::error("store: cannot remove contour {} the tracker refused: {}", id, e.what());
    }
    set_error(r, v1::Error::BUSY, "", reply->message);
    co_return;
  }
  search_lines_ = tracker::search_raster(start.request);
  const auto& p = start.params;
  spdlog::info(
      "contour {} '{}': trace started ({}, {}, start ({:.1f}, {:.1f}) mm, heading {:.1f} deg)", id,
      meta.name, to_string(p.mode), to_string(p.direction), start.start_x_mm, start.start_y_mm,
      start.request.heading_rad * 180.0 / std::numbers::pi);
  auto* ok = r.mutable_trace_started();
  ok->set_contour_id(static_cast<std::uint64_t>(id));
  ok->set_name(meta.name);
}

namespace {}  // namespace

awaitable<void> RequestHandler::start_replay(const v1::StartReplay& m, v1::Response& r) {
  ReplayStart start;
  if (auto err = to_replay_start(m, start, p_.config.safety)) {
    set_error(r, std::move(*err));
    co_return;
  }
  std::optional<ContourMeta> meta;
  co_await on_store(p_.store_worker,
                    [&] { meta = p_.store.get(static_cast<std::int64_t>(m.contour_id())); });
  if (!meta) {
    set_error(r, v1::Error::NOT_FOUND, "start_replay.contour_id",
              fmt::format("no contour {}", m.contour_id()));
    co_return;
  }
  if (meta->in_progress || !meta->closed) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "start_replay.contour_id",
              fmt::format("contour {} is {}: only closed contours can be replayed", m.contour_id(),
                          meta->in_progress ? "still being recorded" : "not closed"));
    co_return;
  }
  // Joints and paths of the simulator's arm are not the real one's (and the reverse).
  if (meta->backend != p_.backend.name) {
    if (!m.allow_other_backend()) {
      set_error(r, v1::Error::INVALID_ARGUMENT, "start_replay.allow_other_backend",
                fmt::format("contour {} was traced on the {} backend and this daemon runs the {} "
                            "backend: it is not replayed here unless start_replay."
                            "allow_other_backend is set (contourctl replay --allow-other-backend)",
                            m.contour_id(), meta->backend.empty() ? "?" : meta->backend,
                            p_.backend.name));
      co_return;
    }
    spdlog::warn("replay of contour {} traced on the {} backend on the {} backend: overridden",
                 m.contour_id(), meta->backend, p_.backend.name);
  }
  fit::Pose2 pose;  // identity: the part where it was traced
  if (start.location_id != 0) {
    if (auto err = location_pose(p_.store, meta->id, start.location_id, "start_replay.location_id",
                                 pose)) {
      set_error(r, std::move(*err));
      co_return;
    }
  }
  const bool stopping = p_.stopping();
  if (const auto st = p_.tracker.status(); st.activity != Activity::kIdle || stopping) {
    set_error(r, stopping ? v1::Error::UNAVAILABLE : v1::Error::BUSY, "",
              fmt::format("the tracker is busy ({})", tracker::to_string(st.phase)));
    co_return;
  }
  const tracker::TrackerParams& tp = meta->params;
  // The reference trace's height and force band (contact: about the process force).
  tracker::ReplayOptions o =
      tracker::replay_options_for(tp, p_.models.active().spec().tip_radius_m, start.mode);
  o.speed_scale = start.speed_scale;
  o.normal_offset_m = start.normal_offset_m;
  // A contour stored under a wider envelope replays inside today's.
  o.f_abort_n = std::min(o.f_abort_n, p_.config.safety.f_jam_max_n);
  o.max_speed_m_s = std::min(o.max_speed_m_s, p_.config.safety.speed_max_m_s);
  o.max_accel_m_s2 = std::min(o.max_accel_m_s2, p_.config.safety.accel_max_m_s2);
  o.max_normal_accel_m_s2 = std::min(o.max_normal_accel_m_s2, p_.config.safety.accel_max_m_s2);
  o.max_tangential_accel_m_s2 =
      std::min(o.max_tangential_accel_m_s2, p_.config.safety.accel_max_m_s2);
  o.free_speed_m_s = std::min(o.free_speed_m_s, p_.config.safety.speed_max_m_s);
  o.free_accel_m_s2 = std::min(o.free_accel_m_s2, p_.config.safety.accel_max_m_s2);
  o.contact.max_speed_m_s = std::min(o.contact.max_speed_m_s, p_.config.safety.speed_max_m_s);
  o.contact.max_accel_m_s2 = std::min(o.contact.max_accel_m_s2, p_.config.safety.accel_max_m_s2);
  o.contact.max_tangential_accel_m_s2 =
      std::min(o.contact.max_tangential_accel_m_s2, p_.config.safety.accel_max_m_s2);
  if (start.process_force_n > 0.0) o.contact.process_force_n = start.process_force_n;
  command::StartReplay c;
  try {
    std::vector<tracker::ContourPoint> points;
    co_await on_store(p_.store_worker,
                      [&] { points = p_.store.points(meta->id, 0, meta->point_count + 1); });
    // The path moved onto the located part: positions by the pose, directions by its rotation.
    for (tracker::ContourPoint& pt : points) {
      pt.p_m = pose.apply(pt.p_m);
      pt.p_raw_m = pose.apply(pt.p_raw_m);
      pt.n_in = pose.rotate(pt.n_in);
      pt.f_table_n = pose.rotate(pt.f_table_n);
    }
    c.plan = std::make_unique<const tracker::ReplayPlan>(
        tracker::plan_replay(points, p_.models.active(), o, p_.config.loop.period_s));
  } catch (const std::invalid_argument& e) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "start_replay",
              start.location_id == 0
                  ? std::string(e.what())
                  : fmt::format("at location {} (x {:.2f} mm, y {:.2f} mm, theta {:.3f} deg): {}",
                                start.location_id, pose.x_m * 1e3, pose.y_m * 1e3,
                                pose.theta_rad * 180.0 / std::numbers::pi, e.what()));
    co_return;
  } catch (const std::exception& e) {
    set_error(r, v1::Error::INTERNAL, "", e.what());
    co_return;
  }
  const double duration_s = c.plan->duration_s;
  const double path_length_m = c.plan->path_length_m;
  std::int64_t recording_id = 0;
  if (start.mode == tracker::ReplayMode::kContact) {
    if (std::string why = store_refusal(p_.store, p_.writer, p_.config.store); !why.empty()) {
      set_error(r, v1::Error::RESOURCE_EXHAUSTED, "", std::move(why));
      co_return;
    }
    // What the contact replay measures is a contour of the placed part, its parent the reference.
    ContourMeta rec;
    rec.name = fmt::format("{}-contact-{}", meta->name, now_name().substr(6));
    rec.created_unix_ms = now_unix_ms();
    rec.params = tp;
    rec.params.mode = tracker::Mode::kContinuous;
    rec.params.direction = c.plan->contact.direction;
    rec.params.f_touch_n = o.contact.process_force_n;
    rec.start_x_m = c.plan->descend_m.x;
    rec.start_y_m = c.plan->descend_m.y;
    const tracker::Vec2 n0 = c.plan->n_in.front();
    rec.heading_rad = std::atan2(n0.y, n0.x);
    rec.backend = p_.backend.name;
    rec.calibration = p_.models.active_name();
    rec.object = p_.backend.object_name;
    rec.joint_count = static_cast<std::uint32_t>(p_.models.active().joint_count());
    rec.parent_id = meta->id;
    rec.location_id = start.location_id;
    try {
      co_await on_store(p_.store_worker, [&] { recording_id = p_.store.create_contour(rec); });
    } catch (const std::exception& e) {
      set_error(r, v1::Error::INTERNAL, "", fmt::format("store: {}", e.what()));
      co_return;
    }
    c.contour_id = recording_id;
  }
  // The tracker thread owns the plan from here (a late reply hands it back for destruction).
  const auto reply = co_await p_.link.call(std::move(c));
  if (!reply) {
    set_error(r, v1::Error::UNAVAILABLE, "", "the tracker thread did not answer");
    co_return;
  }
  if (!reply->ok) {
    if (recording_id != 0) {
      try {
        co_await on_store(p_.store_worker, [&] { p_.store.remove(recording_id); });
      } catch (const std::exception& e) {
        spdlog::error("store: cannot remove contour {} the tracker refused: {}", recording_id,
                      e.what());
      }
    }
    set_error(r, v1::Error::BUSY, "", reply->message);
    co_return;
  }
  spdlog::info("replay of contour {} started ({}{}): {:.1f} mm in {:.2f} s{}", meta->id,
               start.mode == tracker::ReplayMode::kJoints ? "joints"
               : start.mode == tracker::ReplayMode::kPath ? "path"
                                                          : "contact",
               start.location_id != 0 ? fmt::format(", location {}", start.location_id) : "",
               path_length_m * 1e3, duration_s,
               recording_id != 0 ? fmt::format(", recording contour {}", recording_id) : "");
  auto* ok = r.mutable_replay_started();
  ok->set_contour_id(static_cast<std::uint64_t>(meta->id));
  ok->set_duration_s(duration_s);
  ok->set_path_length_mm(path_length_m * 1e3);
  ok->set_recording_id(static_cast<std::uint64_t>(recording_id));
}

void RequestHandler::list_contours(const v1::ListContours& m, v1::Response& r) {
  const std::uint32_t limit = m.limit() == 0 ? 100 : m.limit();
  if (limit > kMaxContoursPage) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "list_contours.limit",
              fmt::format("limit must be at most {}, got {}", kMaxContoursPage, m.limit()));
    return;
  }
  auto* out = r.mutable_contours();
  for (const auto& c : p_.store.list(m.offset(), limit)) fill_info(c, *out->add_contours());
  out->set_total(p_.store.count());
}

void RequestHandler::get_contour(const v1::GetContour& m, v1::Response& r) {
  const std::uint32_t limit = m.limit() == 0 ? 1000 : m.limit();
  if (limit > kMaxPointsPage) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "get_contour.limit",
              fmt::format("limit must be at most {}, got {}", kMaxPointsPage, m.limit()));
    return;
  }
  const auto meta = p_.store.get(static_cast<std::int64_t>(m.id()));
  if (!meta) {
    set_error(r, v1::Error::NOT_FOUND, "get_contour.id", fmt::format("no contour {}", m.id()));
    return;
  }
  auto* out = r.mutable_contour();
  fill_info(*meta, *out->mutable_info());
  const auto pts = p_.store.points(meta->id, m.offset(), limit + 1);
  const std::size_t n = std::min<std::size_t>(pts.size(), limit);
  for (std::size_t i = 0; i < n; ++i) fill_point(pts[i], *out->add_points());
  out->set_offset(m.offset());
  out->set_more(pts.size() > limit);
}

void RequestHandler::delete_contour(std::uint64_t session, const v1::DeleteContour& m,
                                    v1::Response& r) {
  const auto id = static_cast<std::int64_t>(m.id());
  const auto meta = p_.store.get(id);
  if (!meta) {
    set_error(r, v1::Error::NOT_FOUND, "delete_contour.id", fmt::format("no contour {}", id));
    return;
  }
  if (meta->in_progress) {
    set_error(r, v1::Error::BUSY, "delete_contour.id",
              fmt::format("contour {} is being recorded", id));
    return;
  }
  p_.store.remove(id);
  spdlog::info("client {} deleted contour {}", session, id);
  r.mutable_ack()->set_message(fmt::format("contour {} deleted", id));
}

void RequestHandler::fill_control(std::uint64_t session, v1::Response& r) {
  auto* c = r.mutable_control();
  c->set_holder(p_.lease.held_by(session));
  c->set_session_id(session);
  if (c->holder()) c->set_session_token(p_.lease.token());
}

std::string RequestHandler::holder_label(std::uint64_t session, const Session* s,
                                         const std::string& client_name) {
  std::string name = client_name;
  if (name.empty()) name = s != nullptr ? s->peer() : fmt::format("client {}", session);
  const char* role = s != nullptr ? role_name(s->auth().role) : "";
  return *role != '\0' ? fmt::format("{} ({})", name, role) : name;
}

void RequestHandler::acquire(std::uint64_t session, const Session* s, const v1::AcquireControl& m,
                             v1::Response& r) {
  if (auto bad = check_name(m.client_name(), "acquire_control.client_name", kMaxClientNameBytes)) {
    set_error(r, std::move(*bad));
    return;
  }
  const std::string peer = s != nullptr ? s->peer() : std::string();
  if (!m.session_token().empty() && p_.lease.orphaned()) {
    const std::uint64_t was = p_.lease.holder();
    if (p_.lease.resume(session, m.session_token())) {
      spdlog::info("client {} ({}) came back as client {} with its session token: lease resumed",
                   session, peer, was);
      p_.lease.set_holder_name(holder_label(session, s, m.client_name()));
      fill_control(session, r);
      return;
    }
  }
  bool newly = false;
  if (!p_.lease.acquire(session, newly)) {
    set_error(r, v1::Error::LEASE_HELD, "",
              p_.lease.orphaned()
                  ? fmt::format("client {} holds the control lease: its connection was lost "
                                "during its motion and the lease waits for its session token{}",
                                p_.lease.holder(),
                                m.session_token().empty() ? "" : " (this one does not match)")
                  : fmt::format("client {} holds the control lease (TakeControl, contourctl "
                                "--take-control, takes it over)",
                                p_.lease.holder()));
    return;
  }
  if (newly) spdlog::info("client {} ({}) acquired the control lease", session, peer);
  // A holder asking again keeps its name unless it gives a new one.
  if (newly || !m.client_name().empty())
    p_.lease.set_holder_name(holder_label(session, s, m.client_name()));
  fill_control(session, r);
}

void RequestHandler::take_control(std::uint64_t session, const Session* s, const v1::TakeControl& m,
                                  v1::Response& r) {
  const std::string peer = s != nullptr ? s->peer() : std::string();
  // The reason goes to the log as it is.
  if (auto bad = check_name(m.reason(), "take_control.reason")) {
    set_error(r, std::move(*bad));
    return;
  }
  const bool orphaned = p_.lease.orphaned();
  const std::uint64_t previous = p_.lease.take(session);
  p_.lease.set_holder_name(holder_label(session, s, ""));
  if (previous == session && !orphaned) {
    fill_control(session, r);
    return;
  }
  spdlog::warn(
      "client {} ({}) took over the control lease from {}{}: {}", session, peer,
      previous == Lease::kNobody ? std::string("nobody") : fmt::format("client {}", previous),
      orphaned ? " (whose connection was lost)" : "",
      m.reason().empty() ? std::string("no reason given") : m.reason());
  fill_control(session, r);
}

void RequestHandler::fill_config(v1::Config& out) {
  const Config& c = p_.config;
  out.set_version(CONTOURD_VERSION);
  out.set_toml(c.to_toml());
  for (const auto& a : c.api.listen) out.add_listen(a.to_string());
  out.set_backend(p_.backend.name);
  out.set_object(p_.backend.object_path);
  out.set_period_s(c.loop.period_s);
  out.set_db_path(c.store.db_path);
  out.set_max_frame_bytes(c.api.max_frame_bytes);
  out.set_max_subscribe_rate_hz(c.api.max_subscribe_rate_hz);
  auto& dp = *out.mutable_default_params();
  for (const auto& [k, v] : params_to_map(c.trace.params)) dp[k] = v;
  out.set_default_mode(to_proto(c.trace.params.mode));
  out.set_default_direction(to_proto(c.trace.params.direction));
  out.set_joint_count(static_cast<std::uint32_t>(p_.models.active().joint_count()));
  auto& lp = *out.mutable_locate_params();
  for (const auto& [k, v] : locate_defaults(p_.models.active().spec().tip_radius_m)) lp[k] = v;
  auto& cp = *out.mutable_calibrate_params();
  for (const auto& [k, v] : calibrate_defaults()) cp[k] = v;
  auto& sl = *out.mutable_safety_limits();
  for (const auto& [k, v] : safety_to_map(c.safety)) sl[k] = v;
}

void RequestHandler::sim_request(std::uint64_t session, const v1::Request& req, v1::Response& r) {
  using B = v1::Request::BodyCase;
  const char* what = req.body_case() == B::kSimPlacePart  ? "SimPlacePart"
                     : req.body_case() == B::kSimMovePart ? "SimMovePart"
                                                          : "SimRemovePart";
  if (p_.sim_part == nullptr) {
    set_error(r, v1::Error::SIM_ONLY, "",
              fmt::format("{}: sim requests need contourd --sim (this daemon runs the {} backend)",
                          what, p_.backend.name));
    return;
  }
  if (req.body_case() == B::kSimPlacePart) {
    const v1::SimPlacePart& m = req.sim_place_part();
    if (m.part_json().empty()) {
      set_error(r, v1::Error::INVALID_ARGUMENT, "sim_place_part.part_json",
                "part_json is empty: send the part file's text (contourctl sim place PART.json)");
      return;
    }
    if (auto bad = check_name(m.source(), "sim_place_part.source")) {
      set_error(r, std::move(*bad));
      return;
    }
    const std::string source = m.source().empty() ? std::string("part") : m.source();
    SimPart::Placed placed;
    try {
      placed = p_.sim_part->place(m.part_json(), source);
    } catch (const std::invalid_argument& e) {
      set_error(r, v1::Error::INVALID_ARGUMENT, "sim_place_part.part_json", e.what());
      return;
    }
    spdlog::info(
        "client {}: sim: part '{}' ({} vertices, {:.1f} mm high) from {} placed on the "
        "table",
        session, placed.name, placed.vertex_count, placed.height_m * 1e3, source);
    for (const auto& w : placed.warnings) spdlog::warn("sim: part '{}': {}", placed.name, w);
    p_.backend.object_name = placed.name;
    p_.backend.object_path = source;
    auto* out = r.mutable_sim_part_placed();
    out->set_name(placed.name);
    out->set_vertex_count(static_cast<std::uint32_t>(placed.vertex_count));
    out->set_height_mm(placed.height_m * 1e3);
    for (const auto& w : placed.warnings) out->add_warnings(w);
    return;
  }
  if (req.body_case() == B::kSimMovePart) {
    SimMove mv;
    if (auto err = to_sim_move(req.sim_move_part(), mv)) {
      set_error(r, std::move(*err));
      return;
    }
    p_.sim_part->move(mv.dx_m, mv.dy_m, mv.dtheta_rad);
    const auto& m = req.sim_move_part();
    std::string text =
        fmt::format("part turned {:g} deg about its origin, then shifted by ({:g}, {:g}) mm",
                    m.dtheta_deg(), m.dx_mm(), m.dy_mm());
    spdlog::info("client {}: sim: {}", session, text);
    r.mutable_ack()->set_message(std::move(text));
    return;
  }
  p_.sim_part->remove();
  spdlog::info("client {}: sim: part '{}' taken off the table", session, p_.backend.object_name);
  p_.backend.object_name.clear();
  p_.backend.object_path.clear();
  r.mutable_ack()->set_message("part taken off the table");
}

awaitable<void> RequestHandler::respond(Session* s, std::uint64_t session, const v1::Request& req,
                                        v1::Response& r) {
  r.set_request_id(req.request_id());
  using B = v1::Request::BodyCase;
  try {
    switch (req.body_case()) {
      case B::kGetStatus:
        fill_status(session, *r.mutable_status());
        if (s != nullptr) r.mutable_status()->set_role(role_name(s->auth().role));
        break;
      case B::kAuthenticate:
        co_await authenticate(s, req.authenticate(), r);
        break;
      case B::kSubscribe: {
        if (auto err = check_subscribe(req.subscribe(), p_.config.api.max_subscribe_rate_hz)) {
          set_error(r, std::move(*err));
          break;
        }
        if (s != nullptr)
          s->subscribe(req.subscribe().rate_hz(), req.subscribe().events(),
                       req.subscribe().points());
        r.mutable_subscribed()->set_rate_hz(req.subscribe().rate_hz());
        break;
      }
      case B::kUnsubscribe:
        if (s != nullptr) s->unsubscribe();
        r.mutable_ack()->set_message("unsubscribed");
        break;
      case B::kStartTrace:
        if (need_lease(session, r, "StartTrace") && !refuse_needs_reset(r, "StartTrace") &&
            !refuse_while_locating(r, "StartTrace") && !refuse_while_calibrating(r, "StartTrace"))
          co_await start_trace(req.start_trace(), r);
        break;
      case B::kAbort:
        if (!need_lease(session, r, "Abort")) break;
        if (locating_.active) locating_.abort = true;
        if (calibrating_.active) calibrating_.abort = true;
        co_await simple_command(command::Abort{}, r, "Abort");
        break;
      case B::kEstop:  // logged by the session, at a rate limit per client
        co_await simple_command(command::EStop{}, r, "EStop");
        break;
      case B::kResetFault:
        if (need_lease(session, r, "ResetFault")) co_await reset_fault(session, r);
        break;
      case B::kHome:
        if (!need_lease(session, r, "Home") || refuse_needs_reset(r, "Home") ||
            refuse_while_locating(r, "Home") || refuse_while_calibrating(r, "Home"))
          break;
        if (p_.stopping()) {
          set_error(r, v1::Error::UNAVAILABLE, "", "contourd is stopping");
          break;
        }
        co_await simple_command(command::Home{}, r, "Home");
        break;
      case B::kAcquireControl:
        acquire(session, s, req.acquire_control(), r);
        break;
      case B::kTakeControl:
        take_control(session, s, req.take_control(), r);
        break;
      case B::kReleaseControl:
        if (p_.lease.release(session))
          spdlog::info("client {} released the control lease", session);
        r.mutable_control()->set_holder(false);
        r.mutable_control()->set_session_id(session);
        break;
      case B::kListContours:
        co_await on_store(p_.store_worker, [&] { list_contours(req.list_contours(), r); });
        break;
      case B::kGetContour:
        co_await on_store(p_.store_worker, [&] { get_contour(req.get_contour(), r); });
        break;
      case B::kDeleteContour:
        co_await on_store(p_.store_worker,
                          [&] { delete_contour(session, req.delete_contour(), r); });
        break;
      case B::kStartReplay:
        if (need_lease(session, r, "StartReplay") && !refuse_needs_reset(r, "StartReplay") &&
            !refuse_while_locating(r, "StartReplay") && !refuse_while_calibrating(r, "StartReplay"))
          co_await start_replay(req.start_replay(), r);
        break;
      case B::kLocatePart:
        if (need_lease(session, r, "LocatePart") && !refuse_needs_reset(r, "LocatePart") &&
            !refuse_while_calibrating(r, "LocatePart"))
          co_await locate_part(req.locate_part(), r);
        break;
      case B::kCalibrate:
        if (need_lease(session, r, "Calibrate") && !refuse_needs_reset(r, "Calibrate"))
          co_await calibrate(req.calibrate(), r);
        break;
      case B::kGetLocation:
        co_await on_store(p_.store_worker, [&] { get_location(req.get_location(), r); });
        break;
      case B::kListLocations:
        co_await on_store(p_.store_worker, [&] { list_locations(req.list_locations(), r); });
        break;
      case B::kCompareContours:
        co_await on_store(p_.store_worker,
                          [&] { compare_contours(p_.store, req.compare_contours(), r); });
        break;
      case B::kGetCalibration: {
        const std::int64_t active = p_.models.active_id();
        co_await in_store([&] { get_calibration(req.get_calibration(), active, r); });
        break;
      }
      case B::kListCalibrations: {
        const std::int64_t active = p_.models.active_id();
        co_await in_store([&] { list_calibrations(req.list_calibrations(), active, r); });
        break;
      }
      case B::kUseCalibration:
        if (need_lease(session, r, "UseCalibration") &&
            !refuse_while_calibrating(r, "UseCalibration"))
          co_await use_calibration(session, req.use_calibration(), r);
        break;
      case B::kClearCalibration:
        if (need_lease(session, r, "ClearCalibration") &&
            !refuse_while_calibrating(r, "ClearCalibration"))
          co_await clear_calibration(session, r);
        break;
      case B::kGetConfig:
        fill_config(*r.mutable_config());
        break;
      case B::kSimPlacePart:
      case B::kSimMovePart:
      case B::kSimRemovePart:
        sim_request(session, req, r);  // no lease: see api.proto
        break;
      case B::BODY_NOT_SET:
      default:
        spdlog::warn("client {}: request {} has no body this server knows", session,
                     req.request_id());
        set_error(r, v1::Error::UNKNOWN_REQUEST, "body",
                  "the request has no body, or a request type this server does not know "
                  "(contour.v1.Request fields 10..38)");
        break;
    }
  } catch (const std::exception& e) {
    // A request that failed on the way (the store, say) is answered, not the session ended.
    spdlog::error("client {}: request {}: {}", session, req.request_id(), e.what());
    r.clear_body();
    set_error(r, v1::Error::INTERNAL, "", e.what());
  }
}

}  // namespace contourd::daemon::api
