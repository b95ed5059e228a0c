#include "contact_replay.hpp"

#include <algorithm>
#include <cmath>
#include <vector>

namespace contourd::tracker::detail {

double contact_speed_share(double e_n, const ContactOptions& c) noexcept {
  const double x0 = std::clamp(c.full_speed_share_of_band, 0.0, 0.95);
  const double x = std::min(1.0, std::fabs(e_n) / c.band_half_width_n);
  if (x <= x0) return 1.0;
  const double y = (x - x0) / (1.0 - x0);
  return std::clamp(1.0 - y * y, c.min_speed_share, 1.0);
}

void ContactReplay::begin(const ReplayPlan* plan) noexcept {
  plan_ = plan;
  state_.reset();
  const ContactOptions& o = plan->contact;
  TrackerParams& p = state_.params;
  p = core_.p;
  p.direction = o.direction;
  p.step_m = o.point_spacing_m;
  p.f_touch_n = o.process_force_n;
  p.f_contact_min_n = o.f_contact_min_n;
  p.f_band_min_n = o.process_force_n - o.band_half_width_n;
  p.f_band_max_n = o.process_force_n + o.band_half_width_n;
  p.force_gain_m_per_s_n = o.force_gain_m_per_s_n;
  p.force_integral_gain_m_per_s2_n = o.force_integral_gain_m_per_s2_n;
  p.normal_speed_max_m_s = o.normal_speed_max_m_s;
  state_.offset_m = -o.approach_standoff_m;
  core_.recorder.reset();
  core_.friction.reset();
}

double ContactReplay::progress() const noexcept {
  if (plan_ == nullptr || plan_->duration_s <= 0.0) return 0.0;
  return std::clamp(state_.tau_max_s / plan_->duration_s, 0.0, 1.0);
}

double ContactReplay::tau_along(double tau_s, double d_m) const noexcept {
  const std::vector<Vec2>& p = plan_->p_tip_m;
  const std::size_t n = p.size();
  std::size_t i = std::min(n - 1, static_cast<std::size_t>(std::max(0.0, tau_s / plan_->period_s)));
  double left_m = std::fabs(d_m);
  if (d_m >= 0.0) {
    while (i + 1 < n && left_m > 0.0) {
      left_m -= (p[i + 1] - p[i]).norm();
      ++i;
    }
  } else {
    while (i > 0 && left_m > 0.0) {
      left_m -= (p[i] - p[i - 1]).norm();
      --i;
    }
  }
  return static_cast<double>(i) * plan_->period_s;
}

double ContactReplay::arc_between(double tau_a_s, double tau_b_s) const noexcept {
  const std::vector<Vec2>& p = plan_->p_tip_m;
  const std::size_t n = p.size();
  const auto index = [&](double tau_s) {
    return std::min(n - 1, static_cast<std::size_t>(std::max(0.0, tau_s / plan_->period_s)));
  };
  const std::size_t a = index(std::min(tau_a_s, tau_b_s)), b = index(std::max(tau_a_s, tau_b_s));
  double sum_m = 0.0;
  for (std::size_t i = a; i < b; ++i) sum_m += (p[i + 1] - p[i]).norm();
  return sum_m;
}

bool ContactReplay::walk(double e_n, double fm, bool fresh) noexcept {
  const ReplayPlan& plan = *plan_;
  const ContactOptions& o = plan.contact;
  ContactReplayState& s = state_;
  using Pass = ContactReplayState::Pass;
  const double dt_s = core_.clock.dt_s;
  const std::size_t k = std::min(plan.v_m_s.size() - 1,
                                 static_cast<std::size_t>(std::max(0.0, s.tau_s / plan.period_s)));
  const double v_plan = std::max(plan.v_m_s[k], 0.01);
  const double d_rate = o.max_accel_m_s2 / v_plan * dt_s;
  const double brake = std::max(1.0, o.brake_factor) * d_rate;
  const double again_rate = std::min(1.0, o.feature_speed_m_s / v_plan);
  const auto toward = [&](double target) {
    s.rate = target < s.rate ? std::max(target, s.rate - brake) : std::min(target, s.rate + d_rate);
  };
  const bool above = fm > state_.params.f_band_max_n;
  bool record = true;
  switch (s.pass) {
    case Pass::kPlan: {
      // Walk on at the planned speed, slower as the force error grows; crawl while lost.
      const double share = s.lost ? o.min_speed_share : contact_speed_share(e_n, o);
      const bool feature = fm > state_.params.f_band_max_n + o.feature_above_band_n;
      if (fresh && feature && !s.lost && s.rate * v_plan > o.feature_speed_m_s) {
        s.pass = Pass::kStop;
        s.tau_back_s = tau_along(s.tau_s, -o.feature_back_m);
        s.tau_clear_s = tau_along(s.tau_s, o.feature_clear_m);
        ++s.features;
        record = false;
      }
      toward(s.pass == Pass::kPlan ? share : 0.0);
      break;
    }
    case Pass::kStop:
      s.rate = std::max(0.0, s.rate - std::max(1.0, o.feature_brake_factor) * d_rate);
      if (s.rate <= 0.0) s.pass = Pass::kBack;
      record = false;
      break;
    case Pass::kBack: {
      // Back over the stretch unrecorded, faster than the pass to come (nothing is read here),
      // braking so as to stop where the pass again begins: a walk that reversed there only once
      // there would overshoot by its braking distance (some 9 mm from 0.12 m/s), and pass all of
      // that again slowly.
      // The crawl's share at least, so that it gets there (the distance is counted in whole
      // samples: zero within the last one).
      const double left_m = arc_between(s.tau_back_s, s.tau_s);
      const double stop_rate =
          std::max(o.min_speed_share, std::sqrt(2.0 * o.max_accel_m_s2 * left_m) / v_plan);
      toward(-std::min({1.0, 3.0 * again_rate, stop_rate}));
      if (s.tau_s <= s.tau_back_s) s.pass = Pass::kAgain;
      record = false;
      break;
    }
    case Pass::kAgain:
      toward(std::min(s.lost ? o.min_speed_share : contact_speed_share(e_n, o), again_rate));
      if (fresh && above)
        s.tau_clear_s = std::max(s.tau_clear_s, tau_along(s.tau_s, o.feature_clear_m));
      if (s.tau_s >= s.tau_clear_s) s.pass = Pass::kPlan;
      record = s.rate > 0.0;
      break;
  }
  s.tau_s = std::max(0.0, s.tau_s + s.rate * dt_s);
  s.tau_max_s = std::max(s.tau_max_s, s.tau_s);
  // At speed a force above the band is a transient the compensation does not hold in.
  if (above && s.rate * v_plan > o.feature_speed_m_s) record = false;
  return record;
}

void ContactReplay::at(double tau_s, Vec2& p_m, Vec2& n_in) const noexcept {
  const ReplayPlan& plan = *plan_;
  const std::size_t n = plan.p_tip_m.size();
  const double x = std::max(0.0, tau_s / plan.period_s);
  std::size_t i = static_cast<std::size_t>(x);
  if (i + 1 >= n) {
    p_m = plan.p_tip_m[n - 1];
    n_in = plan.n_in[n - 1];
    return;
  }
  const double u = x - static_cast<double>(i);
  p_m = plan.p_tip_m[i] + (plan.p_tip_m[i + 1] - plan.p_tip_m[i]) * u;
  const Vec2 nn = plan.n_in[i] * (1.0 - u) + plan.n_in[i + 1] * u;
  n_in = nn.norm() > 0.0 ? nn.normalized() : plan.n_in[i];
}

void ContactReplay::record(Vec2 f_n) noexcept {
  Core& c = core_;
  const TrackerParams& p = state_.params;
  const RecordInput in{f_n,
                       c.tip_meas_m.xy(),
                       c.arm->deflection_xy(c.q_meas_rad, -f_n),
                       &c.q_meas_rad,
                       c.t_now_s() - c.clock.t_start_s,
                       c.friction.mu()};
  const RecordResult r = c.recorder.record(in, p, c.arm->spec().tip_radius_m);
  state_.last_centre_m = r.c_m;
  state_.have_centre = true;
  c.contact.n_last = r.n_in;
  if (r.outcome == RecordOutcome::kSkipped) return;
  c.friction.add(r.c_m, r.u, p);
  if (r.outcome == RecordOutcome::kPointLimit) {
    c.emit(TransitionCode::kPointLimit, {}, {c.recorder.points()});
    c.fault_backoff(FaultCode::kLimit);
  } else if (r.outcome == RecordOutcome::kPathLimit) {
    c.emit(TransitionCode::kPathLimit, {c.recorder.path_length_m(), p.max_path_length_m});
    c.fault_backoff(FaultCode::kLimit);
  }
}

bool ContactReplay::run() noexcept {
  Core& c = core_;
  const ReplayPlan& plan = *plan_;
  const ContactOptions& o = plan.contact;
  const TrackerParams& p = state_.params;
  const double dt_s = c.clock.dt_s;
  const double t_now_s = c.t_now_s();
  const bool fresh = c.force.fresh();
  const Vec2 f = c.force.corrected_n();
  const double fm = f.norm();
  const double e_n = o.process_force_n - fm;
  const double band_min_n = p.f_band_min_n, band_max_n = p.f_band_max_n;
  ContactReplayState& s = state_;
  using Step = ContactReplayState::Step;

  if (s.step == Step::kEnd) return true;
  bool may_record = false;
  if (s.step == Step::kApproach) {
    // In along the planned normal, fast until well before the expected surface, then at the
    // approach speed, until the contact threshold holds on consecutive fresh samples.
    if (fresh) s.contact_count = fm > o.f_contact_min_n ? s.contact_count + 1 : 0;
    if (s.contact_count >= std::max(1, o.contact_samples)) {
      s.step = Step::kLoad;
      s.force_pi.reset();
      s.f_ref_n = std::min(fm, o.process_force_n);
      c.emit(TransitionCode::kContact, {fm, s.offset_m + o.approach_standoff_m});
    } else if (s.contact_count == 0) {
      // A sample above the threshold holds the set-point until the next one confirms it.
      const bool far = s.offset_m < -o.approach_slow_m;
      s.offset_m +=
          (far ? std::max(o.approach_fast_speed_m_s, o.approach_speed_m_s) : o.approach_speed_m_s) *
          dt_s;
      if (s.offset_m > o.search_m) {
        c.emit(TransitionCode::kApproachFailed,
               {o.approach_standoff_m + o.search_m, fm, o.f_contact_min_n});
        c.fault_backoff(FaultCode::kApproachFailed);
        return false;
      }
    }
  } else {
    // The force loop: the offset along the planned normal, integrated into the set-point. Its
    // reference ramps from the contact force to the process force while loading.
    if (fresh) {
      if (fm < o.f_contact_min_n) {
        if (s.t_below_s < 0.0) s.t_below_s = t_now_s;
        if (!s.lost && t_now_s - s.t_below_s >= p.lost_contact_delay_s) {
          s.lost = true;
          s.lost_offset_m = s.offset_m;
          s.force_pi.integral_n_s = 0.0;
        }
      } else {
        s.t_below_s = -1.0;
        if (s.lost) {
          s.lost = false;
          s.t_regained_s = t_now_s;
          s.force_pi.reset();
        }
      }
    }
    s.f_ref_n = std::min(o.process_force_n, s.f_ref_n + o.load_rate_n_per_s * dt_s);
    const double e_ref_n = s.f_ref_n - fm;
    const bool wall_ahead = fm > band_max_n;
    const double integral0 = s.force_pi.integral_n_s;
    double vn_m_s = s.force_pi.update(e_ref_n, e_ref_n, wall_ahead, dt_s, p);
    if (fm > band_max_n) {
      // The limiter: back off in proportion to the excess; the integral holds meanwhile (it
      // would otherwise wind down and let the contact go once the force is back).
      const double limit_m_s = -o.limit_gain_m_per_s_n * (fm - band_max_n);
      if (limit_m_s < vn_m_s) {
        vn_m_s = std::max(limit_m_s, -o.normal_speed_max_m_s);
        s.force_pi.integral_n_s = integral0;
      }
    }
    s.offset_m += vn_m_s * dt_s;
    if (s.lost && s.offset_m - s.lost_offset_m > o.search_m) {
      c.lost_contact_fault(fm);
      return false;
    }
    if (s.step == Step::kLoad) {
      // Hold the start until the reference has reached the process force and the force has
      // settled in the band.
      if (s.f_ref_n >= o.process_force_n && fm > band_min_n && fm < band_max_n) {
        if (s.t_in_band_s < 0.0) s.t_in_band_s = t_now_s;
        if (t_now_s - s.t_in_band_s >= p.settle_time_s) {
          s.step = Step::kFollow;
          s.t_regained_s = t_now_s;
        }
      } else {
        s.t_in_band_s = -1.0;
      }
    } else {
      may_record = walk(e_n, fm, fresh);
    }
  }
  Vec2 p_m, n_in;
  at(s.tau_s, p_m, n_in);
  const Vec2 target = p_m + n_in * s.offset_m;
  if (!c.command_cartesian(Vec3{target.x, target.y, plan.tracing_height_m})) return false;
  c.contact.move_dir = n_in;
  if (s.step == Step::kFollow) {
    const bool steady = t_now_s - s.t_regained_s >= p.settle_time_s && !s.lost;
    // Fresh samples only, in the record band: wider than the force band (most above), so a
    // feature that pushes the force out of the band is recorded where it stands.
    const double record_max_n = std::min(o.process_force_n + o.record_above_n, plan.f_abort_n);
    const double record_min_n = 0.5 * (o.f_contact_min_n + band_min_n);
    if (may_record && fresh && steady && fm > record_min_n && fm < record_max_n &&
        !c.recorder.closed()) {
      const Vec2 centre = c.tip_meas_m.xy() + c.arm->deflection_xy(c.q_meas_rad, -f);
      if (!s.have_centre || (centre - s.last_centre_m).norm() >= p.step_m) {
        record(f);
        if (c.phase != Phase::kReplay) return false;
      }
    }
    if (s.tau_s >= plan.duration_s) {
      s.step = Step::kEnd;
      return true;
    }
  }
  return false;
}

}  // namespace contourd::tracker::detail
