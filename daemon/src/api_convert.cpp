#include "contourd/daemon/api_convert.hpp"

#include <cmath>
#include <numbers>

#include "contourd/daemon/framing.hpp"
#include "contourd/daemon/params_map.hpp"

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
    case Activity::kIdle: return v1::ACTIVITY_IDLE;
    case Activity::kTracing: return v1::ACTIVITY_TRACING;
    case Activity::kReplaying: return v1::ACTIVITY_REPLAYING;
    case Activity::kHoming: return v1::ACTIVITY_HOMING;
    case Activity::kFault: return v1::ACTIVITY_FAULT;
  }
  return v1::ACTIVITY_UNSPECIFIED;
}

const char* fault_name(int fault) noexcept {
  if (fault == static_cast<int>(StoredFault::kShutdown)) return "shutdown";
  if (fault == static_cast<int>(StoredFault::kCrash)) return "crash";
  if (fault >= 0 && fault <= static_cast<int>(tracker::FaultCode::kReplayForce))
    return tracker::to_string(static_cast<tracker::FaultCode>(fault));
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
  out.set_fault_message(s.fault_message);
  out.set_message(s.message);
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

std::string encode_frame(const google::protobuf::MessageLite& m) {
  std::string out;
  const auto size = m.ByteSizeLong();
  out.reserve(size + 5);
  append_varint32(out, static_cast<std::uint32_t>(size));
  const std::size_t head = out.size();
  out.resize(head + size);
  m.SerializeWithCachedSizesToArray(reinterpret_cast<std::uint8_t*>(out.data() + head));
  return out;
}

}  // namespace contourd::daemon
