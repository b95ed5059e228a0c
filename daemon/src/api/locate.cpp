// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
// LocatePart on the I/O thread: the reference's outline and the touch plan are made up front
// (a bad reference or option is refused before anything moves), then a coroutine asks the
// planner for a touch, has the tracker thread make it, hands the reading back, and stores the
// location record after every touch so GetLocation shows the progress. A touch that misses
// the part falls back to a full trace with search and a global registration.
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <boost/asio/co_spawn.hpp>
#include <boost/asio/detached.hpp>
#include <boost/asio/redirect_error.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/this_coro.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <chrono>
#include <cmath>
#include <numbers>
#include <optional>
#include <span>
#include <stdexcept>

#include "contourd/daemon/api/request_handler.hpp"
#include "contourd/daemon/api_convert.hpp"
#include "contourd/daemon/locate_options.hpp"
#include "contourd/fit/locate_plan.hpp"
#include "contourd/fit/register.hpp"
#include "contourd/fit/rigid_fit.hpp"
#include "wall_clock.hpp"

namespace contourd::daemon::api {

namespace asio = boost::asio;
namespace v1 = contour::v1;
using asio::awaitable;

namespace {

constexpr double kDegPerRad = 180.0 / std::numbers::pi;
constexpr std::uint32_t kMaxLocationsPage = 1000;
/// Kept clear of the part (beyond 3 sigma of its pose) by a move between touches at tracing
/// height.
constexpr double kLowMargin_m = 0.003;

LocationPose to_record(const fit::Pose2& p) { return {p.x_m, p.y_m, p.theta_rad}; }

void fill_location(const LocationRecord& l, bool with_touches, v1::Location& out) {
  out.set_id(static_cast<std::uint64_t>(l.id));
  out.set_reference_id(static_cast<std::uint64_t>(l.reference_id));
  out.set_done(l.done);
  out.set_ok(l.ok);
  out.set_message(l.message);
  out.set_x_mm(l.pose.x_m * 1e3);
  out.set_y_mm(l.pose.y_m * 1e3);
  out.set_theta_deg(l.pose.theta_rad * kDegPerRad);
  out.set_sigma_x_mm(l.sigma_x_m * 1e3);
  out.set_sigma_y_mm(l.sigma_y_m * 1e3);
  out.set_sigma_theta_deg(l.sigma_theta_rad * kDegPerRad);
  out.set_residual_rms_mm(l.residual_rms_m * 1e3);
  out.set_x_determined(l.x_determined);
  out.set_y_determined(l.y_determined);
  out.set_theta_determined(l.theta_determined);
  out.set_duration_s(l.duration_s);
  out.set_created_unix_ms(l.created_unix_ms);
  out.set_calibration(l.calibration);
  out.set_method(l.method);
  out.set_trace_id(static_cast<std::uint64_t>(l.trace_id));
  for (const auto& a : l.alternatives) {
    auto* p = out.add_alternatives();
    p->set_x_mm(a.x_m * 1e3);
    p->set_y_mm(a.y_m * 1e3);
    p->set_theta_deg(a.theta_rad * kDegPerRad);
  }
  if (!with_touches) return;
  for (const auto& t : l.touches) {
    auto* o = out.add_touches();
    o->set_x_mm(t.x_m * 1e3);
    o->set_y_mm(t.y_m * 1e3);
    o->set_fx_n(t.fx_n);
    o->set_fy_n(t.fy_n);
    o->set_residual_mm(t.residual_m * 1e3);
    for (std::size_t j = 0; j < t.q_rad.n; ++j) o->add_q_rad(t.q_rad.v[j]);
    o->set_found(t.found);
  }
}

std::string pose_text(const fit::Pose2& p) {
  return fmt::format("({:.3f}, {:.3f}) mm, {:.3f} deg", p.x_m * 1e3, p.y_m * 1e3,
                     p.theta_rad * kDegPerRad);
}

}  // namespace

struct RequestHandler::LocateJob {
  LocationRecord record;
  std::string reference_name;
  fit::Outline outline;
  LocateSetup setup;
  fit::LocatePlanner planner;
  tracker::Mode mode = tracker::Mode::kContinuous;
  tracker::Direction direction = tracker::Direction::kCw;
  double tracing_height_m = 0.0, safe_height_m = 0.0;  ///< the reference trace's
  std::vector<int> contact_of_touch;  ///< index into planner.contacts(), -1 for a miss
  double t0_s = 0.0;                  ///< tracker time at the start

  LocateJob(fit::Outline o, const LocateSetup& s)
      : outline(std::move(o)), setup(s), planner(outline, s.options) {}
};

bool RequestHandler::refuse_while_locating(v1::Response& r, const char* what) {
  if (!locating_.active) return false;
  set_error(r, v1::Error::BUSY, "",
            fmt::format("{}: location {} is being found (touching the part); Abort first", what,
                        locating_.location_id));
  return true;
}

void RequestHandler::touch_event(const std::string& text) {
  spdlog::info("{}", text);
  v1::ServerMessage m;
  auto& e = *m.mutable_event();
  e.set_tracker_time_s(p_.tracker.status().t_s);
  e.set_phase(v1::PHASE_TOUCH);
  e.set_message(text);
  p_.sessions.push_event(m);
}

awaitable<void> RequestHandler::locate_part(const v1::LocatePart& m, v1::Response& r) {
  LocateSetup setup;
  if (auto err =
          to_locate_setup(m, p_.models.active().spec().tip_radius_m, setup, p_.config.safety)) {
    set_error(r, std::move(*err));
    co_return;
  }
  const auto ref_id = static_cast<std::int64_t>(m.reference_id());
  std::optional<ContourMeta> meta;
  co_await in_store([&] { meta = p_.store.get(ref_id); });
  if (!meta) {
    set_error(r, v1::Error::NOT_FOUND, "locate_part.reference_id",
              fmt::format("no contour {} to locate against (contourctl list shows the stored ones)",
                          m.reference_id()));
    co_return;
  }
  std::string why;
  if (meta->in_progress)
    why = "is still being recorded";
  else if (!meta->closed)
    why = "is open (the trace did not close)";
  else if (!meta->complete || meta->fault != 0)
    why = fmt::format("ended in a fault ({}{}{})", fault_name(meta->fault),
                      meta->fault_message.empty() ? "" : ": ", meta->fault_message);
  if (!why.empty()) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "locate_part.reference_id",
              fmt::format("contour {} '{}' {}: a reference must be a closed, complete trace; "
                          "trace the part again until it closes",
                          ref_id, meta->name, why));
    co_return;
  }
  std::vector<tracker::ContourPoint> stored;
  co_await in_store([&] { stored = p_.store.points(ref_id, 0, meta->point_count + 1); });
  std::shared_ptr<LocateJob> job;
  try {
    std::vector<fit::Vec2> pts;
    for (const auto& p : stored) pts.push_back(p.p_m);
    job = std::make_shared<LocateJob>(fit::Outline(std::move(pts)), setup);
  } catch (const std::invalid_argument& e) {
    set_error(
        r, v1::Error::INVALID_ARGUMENT, "locate_part",
        fmt::format("contour {} '{}' cannot be located against: {}", ref_id, meta->name, e.what()));
    co_return;
  }
  if (p_.stopping()) {
    set_error(r, v1::Error::UNAVAILABLE, "", "contourd is stopping");
    co_return;
  }
  if (refuse_while_locating(r, "LocatePart")) co_return;
  if (const auto st = p_.tracker.status(); st.activity != Activity::kIdle) {
    set_error(r, v1::Error::BUSY, "",
              fmt::format("the tracker is busy ({}); Abort or ResetFault first",
                          tracker::to_string(st.phase)));
    co_return;
  }
  job->reference_name = meta->name;
  job->mode = meta->params.mode;
  job->direction = meta->params.direction;
  job->tracing_height_m = meta->params.tracing_height_m;
  job->safe_height_m = meta->params.safe_height_m;
  job->record.reference_id = ref_id;
  job->record.created_unix_ms = now_unix_ms();
  job->record.calibration = p_.models.active_name();
  job->record.message = "touching";
  job->record.pose = to_record(setup.options.near);
  // Held before the record is written: nothing may start while the store works.
  locating_ = {true, false, 0, fmt::format("locating against contour {}", ref_id)};
  try {
    co_await in_store([&] { job->record.id = p_.store.add_location(job->record); });
  } catch (...) {
    locating_ = {};
    throw;
  }
  job->t0_s = p_.tracker.status().t_s;
  locating_.location_id = job->record.id;
  r.mutable_locate_started()->set_location_id(static_cast<std::uint64_t>(job->record.id));
  touch_event(fmt::format("location {}: locating a part like contour {} '{}' (at most {} touches)",
                          job->record.id, ref_id, meta->name, setup.options.touches_max));
  asio::co_spawn(co_await asio::this_coro::executor, run_locate(job), asio::detached);
}

awaitable<RequestHandler::TouchAttempt> RequestHandler::touch(const tracker::TouchRequest& req) {
  const TouchOutcome o = co_await p_.link.touch(req);
  TouchAttempt a;
  using K = TouchOutcome::Kind;
  switch (o.kind) {
    case K::kDone:
      a.ran = true;
      a.result = o.result;
      break;
    case K::kRefused:
      a.error = fmt::format("the tracker did not start it: {}", o.message);
      break;
    case K::kFault:
      a.error = fmt::format("fault {}: {}; the arm backed off (ResetFault, then locate again)",
                            tracker::to_string(o.fault), o.message);
      break;
    case K::kAborted:
      a.error = fmt::format("aborted{}{}", o.message.empty() ? "" : ": ", o.message);
      break;
    case K::kNoReply:
      a.error = fmt::format("the tracker thread did not end it in time{}{}",
                            o.message.empty() ? "" : ": ", o.message);
      break;
  }
  co_return a;
}

awaitable<void> RequestHandler::end_locate(LocateJob& job, bool ok, std::string message) {
  auto& rec = job.record;
  rec.done = true;
  rec.ok = ok;
  rec.message = std::move(message);
  rec.duration_s = p_.tracker.status().t_s - job.t0_s;
  try {
    co_await in_store([&] { p_.store.update_location(rec); });
  } catch (const std::exception& e) {
    spdlog::error("store: location {}: {}", rec.id, e.what());
  }
  locating_ = {};
  touch_event(fmt::format("location {}: {}", rec.id, rec.message));
}

awaitable<void> RequestHandler::run_locate(std::shared_ptr<LocateJob> job) {
  auto& rec = job->record;
  auto& planner = job->planner;
  std::optional<std::string> failure;  // an exception's: ended after the catch
  try {
    // A touch goes to its start at the safe height, descends to the tracing height and runs
    // its line there: a start or line out of the arm's reach at either is replaced by another
    // touch, not sent (the tracker would fault on it).
    const double z_trace = job->tracing_height_m, z_safe = job->safe_height_m;
    planner.set_reachable([this, z_trace, z_safe](fit::Vec2 p) {
      const auto& kin = p_.models.active();
      tracker::JointVector q;
      return kin.inverse({p.x, p.y, z_trace}, kin.spec().home_rad, q) &&
             kin.inverse({p.x, p.y, z_safe}, kin.spec().home_rad, q);
    });
    bool first = true;
    for (;;) {
      const auto tip_now = p_.tracker.status().tip_m;
      planner.set_position({tip_now.x, tip_now.y});
      const auto planned = planner.next();
      if (!planned) break;
      const std::size_t n = rec.touches.size() + 1;
      if (locating_.abort || p_.stopping()) {
        co_await end_locate(*job, false,
                            fmt::format("{} after {} touch(es)",
                                        p_.stopping() ? "contourd stopped" : "aborted", n - 1));
        co_return;
      }
      tracker::TouchRequest req;
      req.start_m = planned->start_m;
      req.direction = planned->direction;
      req.travel_max_m = planned->travel_max_m;
      req.speed_m_s = job->setup.touch_speed_m_s;
      req.measure_bias = first;
      req.free_m = planned->free_m;
      req.slow_from_m = planned->slow_from_m;
      // Between touches at tracing height where the straight line keeps clear of the part.
      const auto tip = p_.tracker.status().tip_m;
      req.from_low =
          !first && planner.clear_between({tip.x, tip.y}, planned->start_m, kLowMargin_m);
      first = false;
      locating_.message = fmt::format("locating against contour {}: touch {}", rec.reference_id, n);
      const TouchAttempt a = co_await touch(req);
      if (!a.ran) {
        co_await end_locate(*job, false, fmt::format("touch {}: {}", n, a.error));
        co_return;
      }
      LocationTouch t;
      t.found = a.result.found;
      const auto p = a.result.found ? a.result.point.p_m
                                    : planned->start_m + planned->direction * a.result.travel_m;
      t.x_m = p.x;
      t.y_m = p.y;
      t.fx_n = a.result.point.f_table_n.x;
      t.fy_n = a.result.point.f_table_n.y;
      t.q_rad = a.result.point.q_rad;
      job->contact_of_touch.push_back(a.result.found ? static_cast<int>(planner.contacts().size())
                                                     : -1);
      rec.touches.push_back(t);
      if (a.result.found) {
        planner.add(
            true, a.result.point.p_m,
            a.result.point.p_m - a.result.point.n_in * p_.models.active().spec().tip_radius_m);
      } else {
        planner.add(false, a.result.point.p_m);
      }
      if (a.result.blocked) {
        // The part stands where the plan put a start clear of it: no pose the touches so far
        // give explains it, so the placed part is traced in full and registered (which refuses
        // a different part), as after a miss. The tracker stopped at the contact and rose.
        touch_event(
            fmt::format("location {}: touch {} met the part on the way to its start "
                        "({:.3f}, {:.3f}) mm and stopped",
                        rec.id, n, planned->start_m.x * 1e3, planned->start_m.y * 1e3));
        co_await in_store([&] { p_.store.update_location(rec); });
        co_await locate_by_trace(*job,
                                 fmt::format("touch {} met the part on the way to its start", n));
        co_return;
      }
      touch_event(a.result.found
                      ? fmt::format("location {}: touch {} found the part at ({:.3f}, {:.3f}) mm",
                                    rec.id, n, p.x * 1e3, p.y * 1e3)
                      : fmt::format("location {}: touch {} found nothing within {:.1f} mm", rec.id,
                                    n, planned->travel_max_m * 1e3));
      co_await in_store([&] { p_.store.update_location(rec); });
    }
    if (!rec.touches.empty()) {
      // The touches end at tracing height beside the part: rise clear of it before the locate
      // ends, as a trace does, so a part placed or moved next cannot meet the probe.
      tracker::TouchRequest rise;
      rise.rise_only = true;
      const TouchAttempt a = co_await touch(rise);
      if (!a.ran) {
        co_await end_locate(*job, false, fmt::format("rising after the touches: {}", a.error));
        co_return;
      }
    }
    const fit::LocateResult& res = planner.result();
    const fit::FitResult& f = res.fit;
    for (std::size_t i = 0; i < rec.touches.size(); ++i) {
      const int c = job->contact_of_touch[i];
      if (c >= 0 && static_cast<std::size_t>(c) < f.residuals_m.size())
        rec.touches[i].residual_m = f.residuals_m[static_cast<std::size_t>(c)];
    }
    rec.pose = to_record(f.pose);
    rec.sigma_x_m = f.sigma_x_m;
    rec.sigma_y_m = f.sigma_y_m;
    rec.sigma_theta_rad = f.sigma_theta_rad;
    rec.x_determined = f.determined[0];
    rec.y_determined = f.determined[1];
    rec.theta_determined = f.determined[2];
    rec.residual_rms_m = f.rms_m;
    rec.alternatives.clear();
    for (const auto& alt : res.alternatives) rec.alternatives.push_back(to_record(alt));
    using V = fit::LocateResult::Verdict;
    switch (res.verdict) {
      case V::kLocated:
        co_await end_locate(
            *job, true,
            fmt::format("located by {} touches: {}{}", rec.touches.size(), pose_text(f.pose),
                        rec.theta_determined ? "" : " (rotation not determined)"));
        co_return;
      case V::kNotThisPart: {
        // The worst contact, numbered as the touches were made.
        std::size_t number = 0;
        for (std::size_t i = 0; i < rec.touches.size(); ++i)
          if (job->contact_of_touch[i] == static_cast<int>(res.worst_touch)) number = i + 1;
        const auto& w = rec.touches[number > 0 ? number - 1 : 0];
        co_await end_locate(
            *job, false,
            fmt::format("not part '{}': residual {:.2f} mm at touch {} ({:.2f}, {:.2f})",
                        job->reference_name, std::abs(w.residual_m) * 1e3, number, w.x_m * 1e3,
                        w.y_m * 1e3));
        co_return;
      }
      case V::kTooFewTouches:
        co_await end_locate(
            *job, false,
            fmt::format("too few touches found the part ({} of {}) to fix its pose{}",
                        planner.contacts().size(), rec.touches.size(),
                        res.unreachable > 0
                            ? fmt::format("; {} planned touches were out of the arm's "
                                          "reach (place the part nearer the middle of "
                                          "the table, or give --near)",
                                          res.unreachable)
                            : std::string()));
        co_return;
      case V::kMissed:
        co_await locate_by_trace(*job, "a touch missed the part");
        co_return;
    }
  } catch (const std::exception& e) {
    spdlog::error("location {}: {}", rec.id, e.what());
    failure = fmt::format("internal error: {}", e.what());
  }
  if (failure) co_await end_locate(*job, false, std::move(*failure));
}

awaitable<void> RequestHandler::locate_by_trace(LocateJob& job, const std::string& why) {
  auto& rec = job.record;
  touch_event(
      fmt::format("location {}: {}; tracing it in full (with search) to register it", rec.id, why));
  locating_.message =
      fmt::format("locating against contour {}: tracing the placed part", rec.reference_id);
  v1::StartTrace st;
  st.set_name(fmt::format("locate-{}", rec.id));
  st.set_search(true);
  st.set_mode(to_proto(job.mode));
  st.set_direction(to_proto(job.direction));
  v1::Response tr;
  co_await start_trace(st, tr);
  if (!tr.has_trace_started()) {
    co_await end_locate(job, false,
                        fmt::format("the fallback trace did not start: {}", tr.error().message()));
    co_return;
  }
  rec.trace_id = static_cast<std::int64_t>(tr.trace_started().contour_id());
  rec.method = "trace+registration";
  co_await in_store([&] { p_.store.update_location(rec); });
  asio::steady_timer timer(co_await asio::this_coro::executor);
  std::optional<ContourMeta> meta;
  for (;;) {
    timer.expires_after(std::chrono::milliseconds(20));
    boost::system::error_code ec;
    co_await timer.async_wait(asio::redirect_error(asio::use_awaitable, ec));
    co_await in_store([&] { meta = p_.store.get(rec.trace_id); });
    if (!meta || !meta->in_progress) break;
  }
  if (!meta || !meta->closed) {
    co_await end_locate(job, false,
                        fmt::format("the fallback trace {} did not close{}{}", rec.trace_id,
                                    meta && !meta->fault_message.empty() ? ": " : "",
                                    meta ? meta->fault_message : std::string()));
    co_return;
  }
  std::vector<tracker::ContourPoint> stored;
  co_await in_store([&] { stored = p_.store.points(rec.trace_id, 0, meta->point_count + 1); });
  std::vector<fit::Vec2> pts;
  for (const auto& p : stored) pts.push_back(p.p_m);
  const auto& o = job.setup.options;
  fit::FitOptions fo;
  fo.measurement_sigma_m = o.measurement_sigma_m;
  fit::Registration reg;
  fit::FitResult f;
  co_await in_fit([&] {
    reg = fit::register_outline(job.outline, pts, o.near);
    f = fit::fit_rigid(job.outline, pts, reg.pose, fo);
  });
  rec.pose = to_record(f.pose);
  rec.sigma_x_m = f.sigma_x_m;
  rec.sigma_y_m = f.sigma_y_m;
  rec.sigma_theta_rad = f.sigma_theta_rad;
  rec.x_determined = f.determined[0] && reg.determined[0];
  rec.y_determined = f.determined[1] && reg.determined[1];
  rec.theta_determined = f.determined[2] && reg.determined[2];
  rec.residual_rms_m = f.rms_m;
  rec.alternatives.clear();
  for (const auto& alt : reg.alternatives) rec.alternatives.push_back(to_record(alt));
  if (f.rms_m > o.residual_max_m) {
    const fit::Vec2 w = f.worst < pts.size() ? pts[f.worst] : fit::Vec2{};
    co_await end_locate(
        job, false,
        fmt::format("not part '{}': residual RMS {:.2f} mm over the full trace {}, {:.2f} mm "
                    "at ({:.2f}, {:.2f})",
                    job.reference_name, f.rms_m * 1e3, rec.trace_id,
                    f.worst < f.residuals_m.size() ? std::abs(f.residuals_m[f.worst]) * 1e3 : 0.0,
                    w.x * 1e3, w.y * 1e3));
    co_return;
  }
  co_await end_locate(
      job, true,
      fmt::format("located by a full trace ({}) and registration: {}{}", rec.trace_id,
                  pose_text(f.pose), rec.theta_determined ? "" : " (rotation not determined)"));
}

void RequestHandler::get_location(const v1::GetLocation& m, v1::Response& r) {
  const auto l = p_.store.get_location(static_cast<std::int64_t>(m.id()));
  if (!l) {
    set_error(r, v1::Error::NOT_FOUND, "get_location.id",
              fmt::format("no location {} (contourctl list shows the stored ones)", m.id()));
    return;
  }
  fill_location(*l, true, *r.mutable_location());
}

void RequestHandler::list_locations(const v1::ListLocations& m, v1::Response& r) {
  const std::uint32_t limit = m.limit() == 0 ? 100 : m.limit();
  if (limit > kMaxLocationsPage) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "list_locations.limit",
              fmt::format("limit must be at most {}, got {}", kMaxLocationsPage, m.limit()));
    return;
  }
  const auto ref = static_cast<std::int64_t>(m.reference_id());
  if (ref != 0 && !p_.store.get(ref)) {
    set_error(r, v1::Error::NOT_FOUND, "list_locations.reference_id",
              fmt::format("no contour {}", m.reference_id()));
    return;
  }
  auto* out = r.mutable_locations();
  for (const auto& l : p_.store.list_locations(ref, m.offset(), limit))
    fill_location(l, false, *out->add_locations());
  out->set_total(p_.store.count_locations(ref));
}

}  // namespace contourd::daemon::api
