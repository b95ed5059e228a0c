// The CiA 402 side of an emulated drive: device control (cia402::device_transition), the
// profile-position handshake and trapezoid, the set-points held outside Operation enabled, and
// the following-error watch.
#include <algorithm>
#include <cmath>

#include "emulate_canopen_node.hpp"

namespace contourd::sim::detail {

// ---- the drive ---------------------------------------------------------------------------------

void hold_here(CanopenServer::Node& n) noexcept {
  n.hold_rad = n.present_rad;
  n.demand_counts = n.actual;
  n.following_error = false;
  n.following_ms = 0.0;
}

void begin_enabled(CanopenServer::Node& n) noexcept {
  n.state = State::kOperationEnabled;
  n.pp_pos = n.pp_goal = n.actual;
  n.pp_vel = 0.0;
  n.pp_has_next = false;
  n.pp_ack = false;
  n.demand_counts = n.actual;
  n.following_error = false;
  n.following_ms = 0.0;
}

void enter_fault(CanopenServer& s, CanopenServer::Node& n, std::uint16_t code,
                 std::vector<Frame>& out) {
  if (n.state != State::kFault) hold_here(n);
  n.state = State::kFault;
  n.error_code = code;
  n.error_register = co::emcy_error_register(code);
  emcy(s, n, code, out);
}

double clamp_target(CanopenServer::Node& n, double target) noexcept {
  const double lo = static_cast<double>(n.i64(ds::kSoftwarePositionLimit, 1));
  const double hi = static_cast<double>(n.i64(ds::kSoftwarePositionLimit, 2));
  if (lo <= hi && (target < lo || target > hi)) {
    n.limit = true;
    return std::clamp(target, lo, hi);
  }
  n.limit = false;
  return target;
}

void apply_controlword(CanopenServer& s, CanopenServer::Node& n, std::uint16_t cw,
                       std::vector<Frame>& out) {
  const std::uint16_t prev = n.cw;
  n.cw = cw;
  n.set(ds::kControlword, 0, cw);
  const State before = n.state;
  const State after = ds::device_transition(before, cw, prev, !n.master_lost);
  if (before == State::kFault) {
    if (after != State::kFault) {
      n.error_code = 0;
      n.error_register = 0;
      n.state = after;
      emcy(s, n, 0x0000, out);
    }
    return;
  }
  if (before == State::kOperationEnabled && after != State::kOperationEnabled) hold_here(n);
  if (after == State::kOperationEnabled && before != State::kOperationEnabled)
    begin_enabled(n);
  else
    n.state = after;
  // Profile position: the new set-point handshake (bit 4), change immediately (bit 5),
  // relative (bit 6).
  if (n.state == State::kOperationEnabled &&
      static_cast<ds::Mode>(n.mode()) == ds::Mode::kProfilePosition) {
    if ((cw & ds::kCwNewSetPoint) && !(prev & ds::kCwNewSetPoint)) {
      double t = static_cast<double>(n.i64(ds::kTargetPosition));
      if (cw & ds::kCwRelative) t += n.pp_has_next ? n.pp_next : n.pp_goal;
      t = clamp_target(n, t);
      const bool idle = n.pp_pos == n.pp_goal && n.pp_vel == 0.0;
      if ((cw & ds::kCwChangeImmediately) || idle) {
        n.pp_goal = t;
        n.pp_has_next = false;
        n.pp_ack = true;
      } else if (!n.pp_has_next) {
        n.pp_next = t;
        n.pp_has_next = true;
        n.pp_ack = true;
      }
    }
  }
  if (!(cw & ds::kCwNewSetPoint)) n.pp_ack = false;
}

namespace {

/// One step of a trapezoidal profile toward `goal` (counts, counts/s, counts/s^2).
void profile_step(double& pos, double& vel, double goal, double vmax, double acc, double dec,
                  double dt) noexcept {
  const double e = goal - pos;
  if (std::abs(e) < 0.5 && std::abs(vel) <= dec * dt) {
    pos = goal;
    vel = 0.0;
    return;
  }
  const double dir = e > 0 ? 1.0 : -1.0;
  const double v_des = dir * std::min(vmax, std::sqrt(2.0 * dec * std::abs(e)));
  const double dv = v_des - vel;
  const bool speeding_up = std::abs(v_des) > std::abs(vel) && v_des * vel >= 0.0;
  const double limit = (speeding_up ? acc : dec) * dt;
  vel += std::clamp(dv, -limit, limit);
  pos += vel * dt;
  if ((goal - pos) * dir < 0.0) {
    pos = goal;
    vel = 0.0;
  }
}

}  // namespace

void CanopenServer::step(double dt_s, std::vector<Frame>& out) {
  for (auto& n : nodes_) {
    if (n.state != State::kOperationEnabled) continue;
    const auto m = static_cast<ds::Mode>(n.mode());
    if (m == ds::Mode::kCyclicSyncPosition) {
      n.demand_counts = clamp_target(n, static_cast<double>(n.i64(ds::kTargetPosition)));
    } else if (m == ds::Mode::kProfilePosition) {
      const double vmax = static_cast<double>(n.u32(ds::kProfileVelocity));
      const double acc = std::max(1.0, static_cast<double>(n.u32(ds::kProfileAcceleration)));
      const double dec = std::max(1.0, static_cast<double>(n.u32(ds::kProfileDeceleration)));
      if (n.cw & ds::kCwHalt) {
        const double dv = std::min(std::abs(n.pp_vel), dec * dt_s);
        n.pp_vel -= n.pp_vel > 0 ? dv : -dv;
        n.pp_pos += n.pp_vel * dt_s;
        n.pp_goal = n.pp_vel == 0.0 ? n.pp_pos : n.pp_goal;
      } else {
        profile_step(n.pp_pos, n.pp_vel, n.pp_goal, vmax, acc, dec, dt_s);
        if (n.pp_pos == n.pp_goal && n.pp_vel == 0.0 && n.pp_has_next) {
          n.pp_goal = n.pp_next;
          n.pp_has_next = false;
        }
      }
      n.demand_counts = n.pp_pos;
    } else {
      n.demand_counts = n.counts(n.hold_rad);
    }
    const std::uint32_t window = n.u32(ds::kFollowingErrorWindow);
    if (window < 0x7FFFFFFF && std::abs(n.demand_counts - n.actual) > static_cast<double>(window)) {
      n.following_error = true;
      n.following_ms += dt_s * 1e3;
      if (n.following_ms > static_cast<double>(n.u32(0x6066)))
        enter_fault(*this, n, kEmcyFollowing, out);
    } else {
      n.following_error = false;
      n.following_ms = 0.0;
    }
  }
}

void CanopenServer::goals(drivers::JointCommand& cmd) const noexcept {
  cmd.count = nodes_.size();
  for (std::size_t i = 0; i < nodes_.size(); ++i) {
    const Node& n = nodes_[i];
    const double r = n.state == State::kOperationEnabled ? n.rad(n.demand_counts) : n.hold_rad;
    cmd.position_rad[i] = std::clamp(r, n.lower_rad, n.upper_rad);
  }
}

}  // namespace contourd::sim::detail
