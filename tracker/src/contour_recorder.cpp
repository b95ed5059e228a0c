#include "contour_recorder.hpp"

#include <cmath>

#include "geometry.hpp"

namespace contourd::tracker::detail {

RecordResult ContourRecorder::record(const RecordInput& in, const TrackerParams& p,
                                     double tip_radius_m) noexcept {
  RecordResult r;
  const Vec2 u = in.f_table_n.normalized();
  const Vec2 fk = in.tip_xy_m;
  const Vec2 c = fk + in.deflection_m;  // compensated tip centre
  r.c_m = c;
  r.u = u;
  // Friction tilts the force toward the way the tip slid. Normally that is forward along t (and
  // after a pure normal correction the static friction still holds the tilt of the last slide);
  // around a vertex after a bisection move the tip can slide backward: then the tilt is the
  // other way.
  // Where the normal turns fast (rolling round a vertex) the sliding direction, hence the tilt,
  // is not known: the measured direction is then the better guess (off by at most atan(mu)).
  const double turn_rad = std::fabs(angle_between_rad(u_prev_, u));
  u_prev_ = u;
  Vec2 n_in = inward_normal(u, in.mu, p);
  if (points_ > 0 && turn_rad > kVertexTurnRad) {
    // The normal swung since the previous step: the tip is rolling round a convex vertex or
    // wedged in a concave corner. Its normal there is not the surface's (the force direction
    // at a vertex depends on the unknown stick/slip state and, on a moving arm, on the link's
    // swing; in a concave corner it is the sum of two walls), so the point would land up to a
    // millimetre off the outline: step on without recording it.
    last_rec_c_m_ = c;  // the next candidate comes a step further on
    r.n_in = n_in;
    r.outcome = RecordOutcome::kSkipped;
    return r;
  }
  if (points_ > 0 && p.estimate_friction && in.mu > 0.0 &&
      (c - last_rec_c_m_).dot(tangent_from_force(u, p.direction)) < -0.3 * p.step_m) {
    n_in = u.rotated(direction_sign(p.direction) * std::atan(in.mu));
  }
  ContourPoint& pt = point_;
  pt.seq = points_;
  pt.t_s = in.t_s;
  pt.p_raw_m = fk + n_in * tip_radius_m;
  pt.p_m = c + n_in * tip_radius_m;
  pt.f_table_n = in.f_table_n;
  pt.n_in = n_in;
  pt.q_rad = *in.q_rad;
  point_recorded_ = true;
  if (points_ == 0) {
    first_point_m_ = pt.p_m;
  } else {
    path_length_m_ += (pt.p_m - last_point_m_).norm();
  }
  last_point_m_ = pt.p_m;
  last_rec_c_m_ = c;
  ++points_;
  r.n_in = n_in;

  dist_to_start_m_ = (pt.p_m - first_point_m_).norm();
  if (!armed_ && dist_to_start_m_ >= p.stop_arm_distance_m) armed_ = true;
  if (armed_ && dist_to_start_m_ < p.stop_radius_m) {
    closed_ = true;
    r.outcome = RecordOutcome::kClosed;
  } else if (static_cast<int>(points_) >= p.max_points) {
    r.outcome = RecordOutcome::kPointLimit;
  } else if (path_length_m_ >= p.max_path_length_m) {
    r.outcome = RecordOutcome::kPathLimit;
  } else {
    r.outcome = RecordOutcome::kRecorded;
  }
  return r;
}

}  // namespace contourd::tracker::detail
