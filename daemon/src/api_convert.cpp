#include "contourd/daemon/api_convert.hpp"

#include <fmt/format.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <map>
#include <numbers>
#include <string_view>

#include "contourd/daemon/params_map.hpp"
#include "contourd/daemon/tracker_wording.hpp"
#include "contourd/tracker/wording.hpp"

namespace contourd::daemon {

namespace v1 = contour::v1;

v1::Phase to_proto(tracker::Phase p) noexcept {
  const int v = static_cast<int>(p) + 1;  // same order, shifted by UNSPECIFIED
  return v1::Phase_IsValid(v) ? static_cast<v1::Phase>(v) : v1::PHASE_UNSPECIFIED;
}

v1::Fault fault_to_proto(int fault) noexcept {
  return v1::Fault_IsValid(fault) ? static_cast<v1::Fault>(fault) : v1::FAULT_NONE;
}

v1::TraceMode to_proto(tracker::Mode m) noexcept {
  return m == tracker::Mode::kStepwise ? v1::TRACE_MODE_STEPWISE : v1::TRACE_MODE_CONTINUOUS;
}

v1::Direction to_proto(tracker::Direction d) noexcept {
  return d == tracker::Direction::kCw ? v1::DIRECTION_CW : v1::DIRECTION_CCW;
}

v1::Activity to_proto(Activity a) noexcept {
  switch (a) {
    case Activity::kIdle:
      return v1::ACTIVITY_IDLE;
    case Activity::kTracing:
      return v1::ACTIVITY_TRACING;
    case Activity::kReplaying:
      return v1::ACTIVITY_REPLAYING;
    case Activity::kHoming:
      return v1::ACTIVITY_HOMING;
    case Activity::kFault:
      return v1::ACTIVITY_FAULT;
    case Activity::kLocating:
      return v1::ACTIVITY_LOCATING;
  }
  return v1::ACTIVITY_UNSPECIFIED;
}

const char* fault_name(int fault) noexcept {
  if (fault == static_cast<int>(StoredFault::kShutdown)) return "shutdown";
  if (fault == static_cast<int>(StoredFault::kCrash)) return "crash";
  if (fault == static_cast<int>(StoredFault::kStore)) return "store";
  if (fault == static_cast<int>(StoredFault::kLeaseLost)) return "lease_lost";
  // Any code the tracker names (to_string gives "?" for none; its codes are not contiguous:
  // 13 and 14 are the store's).
  if (fault >= 0 && fault <= std::numeric_limits<std::uint8_t>::max()) {
    const char* name = tracker::to_string(static_cast<tracker::FaultCode>(fault));
    if (std::string_view(name) != "?") return name;
  }
  return "unknown";
}

void fill_status(const StatusSnapshot& s, double period_s, double sim_speed, v1::Status& out) {
  out.set_seq(s.seq);
  out.set_activity(to_proto(s.activity));
  out.set_phase(to_proto(s.phase));
  out.set_phase_name(tracker::to_string(s.phase));
  out.set_mode(to_proto(s.mode));
  out.set_force_x_n(s.f_corrected_n.x);
  out.set_force_y_n(s.f_corrected_n.y);
  out.set_tip_x_mm(s.tip_m.x * 1e3);
  out.set_tip_y_mm(s.tip_m.y * 1e3);
  out.set_tip_z_mm(s.tip_m.z * 1e3);
  out.clear_joint_q_rad();
  for (std::size_t i = 0; i < s.q_rad.n; ++i) out.add_joint_q_rad(s.q_rad.v[i]);
  out.set_contour_id(static_cast<std::uint64_t>(s.contour_id));
  out.set_point_count(s.points);
  out.set_distance_to_start_mm(s.distance_to_start_m * 1e3);
  out.set_path_length_mm(s.path_length_m * 1e3);
  out.set_trace_time_s(s.trace_time_s);
  out.set_closed(s.closed);
  out.set_replay_progress(s.replay_progress);
  out.set_fault(fault_to_proto(static_cast<int>(s.fault)));
  out.set_fault_message(word(s.fault_note));
  out.set_message(tracker::word_transition(s.event));
  auto* loop = out.mutable_loop();
  loop->set_cycles(s.cycles);
  loop->set_overruns(s.overruns);
  loop->set_period_s(period_s);
  loop->set_cycle_p50_us(s.cycle_p50_us);
  loop->set_cycle_p99_us(s.cycle_p99_us);
  loop->set_cycle_max_us(s.cycle_max_us);
  loop->set_jitter_max_us(s.jitter_max_us);
  loop->set_sim_speed(sim_speed);
  out.set_tracker_time_s(s.t_s);
  out.set_friction_mu(s.friction_mu);
}

void fill_info(const ContourMeta& m, v1::ContourInfo& out) {
  out.set_id(static_cast<std::uint64_t>(m.id));
  out.set_name(m.name);
  out.set_created_unix_ms(m.created_unix_ms);
  out.set_mode(to_proto(m.params.mode));
  out.set_direction(to_proto(m.params.direction));
  auto& params = *out.mutable_params();
  for (const auto& [k, v] : params_to_map(m.params)) params[k] = v;
  out.set_closed(m.closed);
  out.set_complete(m.complete);
  out.set_in_progress(m.in_progress);
  out.set_fault(fault_to_proto(m.fault));
  out.set_fault_message(m.fault_message);
  out.set_perimeter_mm(m.perimeter_m * 1e3);
  out.set_duration_s(m.duration_s);
  out.set_point_count(m.point_count);
  out.set_backend(m.backend);
  out.set_object(m.object);
  out.set_parent_id(static_cast<std::uint64_t>(m.parent_id));
  out.set_location_id(static_cast<std::uint64_t>(m.location_id));
  out.add_force_drift_n(m.force_drift_n.x);
  out.add_force_drift_n(m.force_drift_n.y);
  out.set_calibration(m.calibration);
  out.set_start_x_mm(m.start_x_m * 1e3);
  out.set_start_y_mm(m.start_y_m * 1e3);
  out.set_heading_deg(m.heading_rad * 180.0 / std::numbers::pi);
}

void fill_point(const tracker::ContourPoint& p, v1::ContourPoint& out) {
  out.set_seq(p.seq);
  out.set_t_s(p.t_s);
  out.set_x_mm(p.p_m.x * 1e3);
  out.set_y_mm(p.p_m.y * 1e3);
  out.set_raw_x_mm(p.p_raw_m.x * 1e3);
  out.set_raw_y_mm(p.p_raw_m.y * 1e3);
  out.set_fx_n(p.f_table_n.x);
  out.set_fy_n(p.f_table_n.y);
  out.set_normal_x(p.n_in.x);
  out.set_normal_y(p.n_in.y);
  for (std::size_t i = 0; i < p.q_rad.n; ++i) out.add_q_rad(p.q_rad.v[i]);
}

void fill_event(const TrackerEvent& e, const std::string& message, v1::Event& out) {
  out.set_tracker_time_s(e.t_s);
  out.set_phase(to_proto(e.phase));
  out.set_fault(fault_to_proto(static_cast<int>(e.fault)));
  out.set_message(message);
  out.set_contour_id(static_cast<std::uint64_t>(e.contour_id));
}

v1::Fault to_proto(DeviceFault f) noexcept {
  switch (f) {
    case DeviceFault::kNone:
      return v1::FAULT_NONE;
    case DeviceFault::kArm:
      return v1::FAULT_ARM;
    case DeviceFault::kForceRange:
      return v1::FAULT_SENSOR_RANGE;
    case DeviceFault::kForceStale:
      return v1::FAULT_SENSOR_STALE;
  }
  return v1::FAULT_NONE;
}

void set_error(v1::Response& r, v1::Error::Code code, std::string field, std::string message) {
  auto* e = r.mutable_error();
  e->set_code(code);
  e->set_field(std::move(field));
  e->set_message(std::move(message));
}

void set_error(v1::Response& r, RequestError e) {
  set_error(r, e.code, std::move(e.field), std::move(e.message));
}

namespace {

RequestError invalid(std::string field, std::string message) {
  return RequestError{v1::Error::INVALID_ARGUMENT, std::move(field), std::move(message)};
}

}  // namespace

std::optional<RequestError> to_trace_start(const v1::StartTrace& m, const TraceDefaults& defaults,
                                           const tracker::Kinematics& kin, TraceStart& out,
                                           const SafetyConfig& safety) {
  tracker::TrackerParams p = defaults.params;
  if (m.mode() == v1::TRACE_MODE_STEPWISE)
    p.mode = tracker::Mode::kStepwise;
  else if (m.mode() == v1::TRACE_MODE_CONTINUOUS)
    p.mode = tracker::Mode::kContinuous;
  else if (m.mode() != v1::TRACE_MODE_UNSPECIFIED)
    return invalid("start_trace.mode", fmt::format("unknown mode {}", static_cast<int>(m.mode())));
  if (m.direction() == v1::DIRECTION_CW)
    p.direction = tracker::Direction::kCw;
  else if (m.direction() == v1::DIRECTION_CCW)
    p.direction = tracker::Direction::kCcw;
  else if (m.direction() != v1::DIRECTION_UNSPECIFIED)
    return invalid("start_trace.direction",
                   fmt::format("unknown direction {}", static_cast<int>(m.direction())));
  // Overrides, in name order so the first bad one reported is deterministic.
  const std::map<std::string, double> overrides(m.params().begin(), m.params().end());
  for (const auto& [name, value] : overrides) {
    const std::string err = set_param(p, name, value);
    if (!err.empty()) return invalid("start_trace.params." + name, err);
  }
  if (auto issue = check_envelope(p, safety))
    return invalid("start_trace.params." + issue->parameter, std::move(issue->message));
  if (const auto issues = tracker::validate(p, kin); !issues.empty()) {
    std::string msg;
    for (const auto& i : issues) msg += (msg.empty() ? "" : "; ") + i.parameter + ": " + i.message;
    return invalid("start_trace.params." + issues.front().parameter, msg);
  }
  if (m.has_start_x_mm() != m.has_start_y_mm())
    return invalid(m.has_start_x_mm() ? "start_trace.start_y_mm" : "start_trace.start_x_mm",
                   "give both start_x_mm and start_y_mm, or neither");
  tracker::TraceRequest req;
  const double x_mm = m.has_start_x_mm() ? m.start_x_mm() : defaults.start_x_mm;
  const double y_mm = m.has_start_y_mm() ? m.start_y_mm() : defaults.start_y_mm;
  if (!std::isfinite(x_mm) || !std::isfinite(y_mm))
    return invalid(std::isfinite(x_mm) ? "start_trace.start_y_mm" : "start_trace.start_x_mm",
                   "start point must be finite");
  req.start_m = {x_mm * 1e-3, y_mm * 1e-3};
  if (std::string msg = outside_box("start point", req.start_m.x, req.start_m.y, safety);
      !msg.empty())
    return invalid("start_trace.start_x_mm", std::move(msg));
  tracker::JointVector q;
  if (!kin.inverse({req.start_m.x, req.start_m.y, p.tracing_height_m}, kin.spec().home_rad, q))
    return invalid(
        "start_trace.start_x_mm",
        fmt::format(
            "start point ({:.1f}, {:.1f}) mm is not reachable at the tracing height {:.1f} mm",
            x_mm, y_mm, p.tracing_height_m * 1e3));
  if (m.has_heading_deg()) {
    if (!std::isfinite(m.heading_deg()))
      return invalid("start_trace.heading_deg", "heading must be finite");
    req.heading_rad = m.heading_deg() * std::numbers::pi / 180.0;
  } else if (defaults.heading_deg) {
    req.heading_rad = *defaults.heading_deg * std::numbers::pi / 180.0;
  } else {
    // + 0.0: no "-0 deg"
    req.heading_rad =
        (req.start_m.norm() > 1e-9) ? std::atan2(-req.start_m.y, -req.start_m.x) + 0.0 : 0.0;
  }
  // No start point given: the part may lie anywhere on the table, so search the reachable area
  // (unless the configuration says to use the default start point as one approach line).
  // The raster is TraceRequest's default (the reachable area, lines 15 mm apart).
  req.search = m.search() || (!m.has_start_x_mm() && defaults.search_without_start);
  out.params = p;
  out.request = req;
  out.start_x_mm = x_mm;
  out.start_y_mm = y_mm;
  return std::nullopt;
}

std::optional<RequestError> to_replay_start(const v1::StartReplay& m, ReplayStart& out,
                                            const SafetyConfig& safety) {
  const double scale = m.speed_scale() == 0.0 ? 1.0 : m.speed_scale();
  if (!(scale > 0.0 && scale <= 1.0))
    return invalid("start_replay.speed_scale",
                   fmt::format("speed_scale must be in (0, 1], got {}", m.speed_scale()));
  if (!std::isfinite(m.normal_offset_mm()) || m.normal_offset_mm() < 0.0 ||
      m.normal_offset_mm() > 50.0)
    return invalid("start_replay.normal_offset_mm",
                   fmt::format("normal_offset_mm must be in 0..50, got {}", m.normal_offset_mm()));
  out.speed_scale = scale;
  out.normal_offset_m = m.normal_offset_mm() * 1e-3;
  switch (m.mode()) {
    case v1::REPLAY_MODE_UNSPECIFIED:
    case v1::REPLAY_MODE_PATH:
      out.mode = tracker::ReplayMode::kPath;
      break;
    case v1::REPLAY_MODE_JOINTS:
      out.mode = tracker::ReplayMode::kJoints;
      break;
    case v1::REPLAY_MODE_CONTACT:
      out.mode = tracker::ReplayMode::kContact;
      break;
    default:
      return invalid("start_replay.mode",
                     fmt::format("unknown replay mode {}: use joints, path or contact",
                                 static_cast<int>(m.mode())));
  }
  out.location_id = static_cast<std::int64_t>(m.location_id());
  if (out.mode == tracker::ReplayMode::kJoints && out.location_id != 0)
    return invalid("start_replay.mode",
                   fmt::format("joints mode replays the stored joints where they were recorded; "
                               "it cannot follow location {}: use --mode path or contact",
                               out.location_id));
  const double f_n = m.process_force_n();
  if (f_n != 0.0 && out.mode != tracker::ReplayMode::kContact)
    return invalid("start_replay.process_force_n",
                   "process_force_n applies to contact mode only: add --mode contact or leave "
                   "the force out");
  if (!std::isfinite(f_n) || f_n < 0.0 || f_n > 50.0)
    return invalid(
        "start_replay.process_force_n",
        fmt::format("process_force_n must be in 0..50 N (0: the tracing force), got {}", f_n));
  if (std::string msg =
          beyond_limit("process_force_n", f_n, "N", "f_contact_max_n", safety.f_contact_max_n);
      !msg.empty())
    return invalid("start_replay.process_force_n", std::move(msg));
  out.process_force_n = f_n;
  return std::nullopt;
}

std::optional<RequestError> to_sim_move(const v1::SimMovePart& m, SimMove& out) {
  // Past these the part is off any table the arm reaches; ODE would still take it, but such a
  // move is a typo (metres for millimetres, radians for degrees the other way round).
  constexpr double kMaxShiftMm = 1000.0, kMaxTurnDeg = 360.0;
  const struct {
    const char* field;
    double value, limit;
  } checks[] = {{"sim_move_part.dx_mm", m.dx_mm(), kMaxShiftMm},
                {"sim_move_part.dy_mm", m.dy_mm(), kMaxShiftMm},
                {"sim_move_part.dtheta_deg", m.dtheta_deg(), kMaxTurnDeg}};
  for (const auto& c : checks) {
    if (!std::isfinite(c.value))
      return invalid(c.field, fmt::format("{} must be a finite number, got {}", c.field, c.value));
    if (std::abs(c.value) > c.limit)
      return invalid(c.field,
                     fmt::format("{} must be within +-{}, got {}", c.field, c.limit, c.value));
  }
  out.dx_m = m.dx_mm() * 1e-3;
  out.dy_m = m.dy_mm() * 1e-3;
  out.dtheta_rad = m.dtheta_deg() * std::numbers::pi / 180.0;
  return std::nullopt;
}

std::optional<RequestError> check_name(std::string_view text, std::string_view field,
                                       std::size_t max_bytes) {
  if (const int at = control_character_position(text); at >= 0)
    return RequestError{v1::Error::INVALID_ARGUMENT, std::string(field),
                        fmt::format("{} has a control character at position {} (counting "
                                    "characters from 0); names are printable text: remove it",
                                    field, at)};
  if (text.size() > max_bytes)
    return RequestError{v1::Error::INVALID_ARGUMENT, std::string(field),
                        fmt::format("{} is {} bytes long, at most {} are taken; shorten it", field,
                                    text.size(), max_bytes)};
  return std::nullopt;
}

std::optional<RequestError> check_subscribe(const v1::Subscribe& m, double max_rate_hz) {
  const double rate = m.rate_hz();
  if (!(rate >= 0.1 && rate <= max_rate_hz))
    return invalid("subscribe.rate_hz",
                   fmt::format("rate_hz must be in 0.1..{}, got {}", max_rate_hz, rate));
  return std::nullopt;
}

}  // namespace contourd::daemon
