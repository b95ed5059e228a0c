#include "approach.hpp"

#include <algorithm>
#include <cmath>

namespace contourd::tracker {

int search_line_count(const TraceRequest& request) noexcept {
  if (!request.search) return 1;
  return 1 + 2 * static_cast<int>(
                     std::floor(request.search_half_width_m / request.search_spacing_m + 1e-9));
}

SearchLine search_line(const TraceRequest& request, int i) noexcept {
  if (!request.search) return {request.start_m, request.start_m};
  const Vec2 heading{std::cos(request.heading_rad), std::sin(request.heading_rad)};
  const int k = (i + 1) / 2;
  const double off_m = (i % 2 == 1 ? 1.0 : -1.0) * k * request.search_spacing_m;
  const Vec2 from_m = heading.perp_ccw() * off_m - heading * request.search_half_width_m;
  // The approach of a search line ends after 2 half widths (approach_limit_m()).
  return {from_m, from_m + heading * (2.0 * request.search_half_width_m)};
}

std::vector<SearchLine> search_raster(const TraceRequest& request) {
  std::vector<SearchLine> lines;
  if (!request.search) return lines;
  const int n = search_line_count(request);
  lines.reserve(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) lines.push_back(search_line(request, i));
  return lines;
}

}  // namespace contourd::tracker

namespace contourd::tracker::detail {
void ApproachProcedure::begin(const TraceRequest& request) noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  c.reset_for_trace();
  state_.reset();
  state_.request = request;
  state_.heading = Vec2{std::cos(request.heading_rad), std::sin(request.heading_rad)};
  state_.line_count = search_line_count(request);
  state_.line_start_m = search_line_start(0);
  c.hold_measured();
  c.enter(Phase::kInitialise, Stage::kInitRise);
  c.begin_cart_move(Vec3{c.sp.p_m.x, c.sp.p_m.y, p.safe_height_m}, p.transit_speed_m_s,
                    p.transit_accel_m_s2, 0.0, 0);
  if (request.search) {
    c.emit(TransitionCode::kInitialiseSearch, {request.heading_rad}, {u32(state_.line_count)});
  } else {
    c.emit(TransitionCode::kInitialise, {state_.line_start_m.x, state_.line_start_m.y});
  }
}

Vec2 ApproachProcedure::search_line_start(int i) const noexcept {
  return search_line(state_.request, i).from_m;
}

double ApproachProcedure::approach_limit_m() const noexcept {
  return state_.request.search ? 2.0 * state_.request.search_half_width_m
                               : core_.p.approach_max_distance_m;
}

void ApproachProcedure::begin_approach() noexcept {
  const bool stepwise = core_.p.mode == Mode::kStepwise;
  core_.enter(Phase::kApproach, stepwise ? Stage::kApproachStep : Stage::kApproachRun);
  state_.distance_m = 0.0;
  state_.speed_m_s = 0.0;
  if (stepwise) next_approach_step();
}

void ApproachProcedure::next_approach_step() noexcept {
  const TrackerParams& p = core_.p;
  const Vec2 d = state_.heading * p.approach_step_m;
  core_.begin_cart_move(Vec3{core_.sp.p_m.x + d.x, core_.sp.p_m.y + d.y, p.tracing_height_m},
                        p.step_speed_m_s, p.step_accel_m_s2, p.settle_time_s, p.force_read_samples);
}

void ApproachProcedure::contact_made(Vec2 f_n) noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  if (state_.request.search) {
    c.emit(TransitionCode::kContactSearch, {f_n.norm(), state_.distance_m},
           {u32(state_.line_index + 1), u32(state_.line_count)});
  } else {
    c.emit(TransitionCode::kContact, {f_n.norm(), state_.distance_m});
  }
  state_.u_last = f_n.normalized();
  c.contact.n_last = state_.u_last;
  c.enter(Phase::kAcquire, Stage::kAcquire);
  state_.acquire_moves = 0;
  // Stand still, settle and read before the first correction.
  c.begin_cart_move(c.sp.p_m, p.step_speed_m_s, p.step_accel_m_s2, p.settle_time_s,
                    p.force_read_samples);
}

void ApproachProcedure::approach_missed() noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  if (state_.request.search && state_.line_index + 1 < state_.line_count) {
    ++state_.line_index;
    state_.line_start_m = search_line_start(state_.line_index);
    c.enter(Phase::kApproach, Stage::kSearchRise);
    c.begin_cart_move(Vec3{c.sp.p_m.x, c.sp.p_m.y, p.safe_height_m}, p.transit_speed_m_s,
                      p.transit_accel_m_s2, 0.0, 0);
    return;
  }
  if (state_.request.search) {
    c.emit(TransitionCode::kApproachFailedSearch, {p.f_contact_min_n}, {u32(state_.line_count)});
  } else {
    c.emit(TransitionCode::kApproachFailed,
           {approach_limit_m(), c.force.corrected_n().norm(), p.f_contact_min_n});
  }
  c.begin_retreat(FaultCode::kApproachFailed, {}, false);
}

void ApproachProcedure::run_initialise() noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  const MoveStatus st = c.run_move();
  if (st == MoveStatus::kFailed) return;
  const Vec2 start = state_.line_start_m;
  switch (c.stage) {
    case Stage::kInitRise:
      if (st == MoveStatus::kDone) {
        c.stage = Stage::kInitTransit;
        c.begin_cart_move(Vec3{start.x, start.y, p.safe_height_m}, p.transit_speed_m_s,
                          p.transit_accel_m_s2, 0.0, 0);
      }
      break;
    case Stage::kInitTransit:
      if (st == MoveStatus::kDone) {
        c.stage = Stage::kInitReference;
        state_.start_bias.reset();
        c.begin_cart_move(Vec3{start.x, start.y, p.safe_height_m}, p.transit_speed_m_s,
                          p.transit_accel_m_s2, p.bias_settle_s, 0);
      }
      break;
    case Stage::kInitReference:
      if (st == MoveStatus::kDone && c.add_reference_sample(state_.start_bias)) {
        c.stage = Stage::kInitDescend;
        c.begin_cart_move(Vec3{start.x, start.y, p.tracing_height_m}, p.transit_speed_m_s,
                          p.transit_accel_m_s2, p.bias_settle_s, 0);
      }
      break;
    case Stage::kInitDescend:
      if (st == MoveStatus::kDone) {
        c.stage = Stage::kInitBias;
        c.force.begin_bias();
      }
      break;
    case Stage::kInitBias:
      if (c.force.collect_bias(p.bias_samples)) {
        if (!c.accept_start_bias(state_.start_bias, start)) return;
        const double sigma_n = c.force.noise_sigma_n();
        const Vec2 bias_n = c.force.bias_n();
        c.emit(TransitionCode::kApproach, {bias_n.x, bias_n.y, sigma_n, state_.request.heading_rad},
               {u32(p.bias_samples)})
            .mode = p.mode;
        begin_approach();
      }
      break;
    default:
      break;
  }
}

void ApproachProcedure::run_approach() noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  switch (c.stage) {
    case Stage::kApproachStep: {
      c.track_free_bias();
      const MoveStatus st = c.run_move();
      if (st != MoveStatus::kDone) return;
      state_.distance_m += p.approach_step_m;
      const Vec2 f_avg = c.motion.move().f_avg_n;
      if (f_avg.norm() > p.f_contact_min_n) {  // eq. 1
        contact_made(f_avg);
      } else if (state_.distance_m + 0.5 * p.approach_step_m >= approach_limit_m()) {
        approach_missed();
      } else {
        next_approach_step();
      }
      return;
    }
    case Stage::kApproachRun: {
      const Vec2 f = c.force.corrected_n();
      if (c.force.fresh() && f.norm() > p.f_contact_min_n) {  // eq. 1
        contact_made(f);
        return;
      }
      c.track_free_bias();
      if (state_.distance_m >= approach_limit_m()) {
        approach_missed();
        return;
      }
      const double dt_s = c.clock.dt_s;
      state_.speed_m_s =
          std::min(p.approach_speed_m_s, state_.speed_m_s + p.transit_accel_m_s2 * dt_s);
      const double ds_m = std::min(state_.speed_m_s * dt_s, approach_limit_m() - state_.distance_m);
      state_.distance_m += ds_m;
      const Vec2 d = state_.heading * ds_m;
      c.command_cartesian(Vec3{c.sp.p_m.x + d.x, c.sp.p_m.y + d.y, p.tracing_height_m});
      return;
    }
    case Stage::kSearchRise:
    case Stage::kSearchTransit:
    case Stage::kSearchDescend: {
      const MoveStatus st = c.run_move();
      if (st != MoveStatus::kDone) return;
      const Vec2 start = state_.line_start_m;
      if (c.stage == Stage::kSearchRise) {
        c.stage = Stage::kSearchTransit;
        c.begin_cart_move(Vec3{start.x, start.y, p.safe_height_m}, p.transit_speed_m_s,
                          p.transit_accel_m_s2, 0.0, 0);
      } else if (c.stage == Stage::kSearchTransit) {
        c.stage = Stage::kSearchDescend;
        c.begin_cart_move(Vec3{start.x, start.y, p.tracing_height_m}, p.transit_speed_m_s,
                          p.transit_accel_m_s2, p.settle_time_s, 0);
      } else {
        begin_approach();
      }
      return;
    }
    default:
      return;
  }
}

bool ApproachProcedure::run_acquire() noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  const MoveStatus st = c.run_move();
  if (st != MoveStatus::kDone) return false;
  const Vec2 f = c.motion.move().f_avg_n;
  const double fm = f.norm();
  if (fm >= p.f_contact_min_n) {
    if (!c.watch_contact(f)) return false;
  } else {
    c.contact_gap();
  }
  if (fm > p.band_min_n() && fm < p.f_band_max_n) {  // eq. 2
    if (!c.record_point(f)) return false;
    const ContourPoint& pt = c.recorder.point();
    Transition& t = c.emit(TransitionCode::kTraceBegins,
                           {fm, p.band_min_n(), p.f_band_max_n, pt.p_m.x, pt.p_m.y},
                           {u32(state_.acquire_moves)});
    t.mode = p.mode;
    t.direction = p.direction;
    return true;
  }
  if (++state_.acquire_moves > p.max_acquire_moves) {
    c.emit(TransitionCode::kAcquireFailed, {fm, p.band_min_n(), p.f_band_max_n},
           {u32(p.max_acquire_moves)});
    c.fault_backoff(FaultCode::kLostContact);
    return false;
  }
  Vec2 d;
  if (fm < p.f_contact_min_n) {
    d = state_.u_last * p.approach_step_m;  // lost it again: creep toward the part
  } else {
    state_.u_last = f.normalized();
    double dn_m = (p.f_touch_n - fm) * c.compliance_along(state_.u_last);
    if (std::fabs(dn_m) < p.dx_min_m) dn_m = std::copysign(p.dx_min_m, dn_m);
    d = state_.u_last * dn_m;
  }
  c.begin_cart_move(Vec3{c.sp.p_m.x + d.x, c.sp.p_m.y + d.y, p.tracing_height_m}, p.step_speed_m_s,
                    p.step_accel_m_s2, p.settle_time_s, p.force_read_samples);
  return false;
}

}  // namespace contourd::tracker::detail
