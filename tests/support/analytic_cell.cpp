#include "analytic_cell.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "contourd/part/part.hpp"

#ifndef CONTOURD_PARTS_DIR
#error "CONTOURD_PARTS_DIR must point at the sample parts (sim/parts/)"
#endif

namespace contourd::test {

using tracker::Mat2;

AnalyticCell::AnalyticCell(const tracker::Kinematics& arm, std::vector<Vec2> outline_ccw_m,
                           double height_m, AnalyticCellOptions options)
    : arm_(arm),
      outline_(std::move(outline_ccw_m)),
      height_m_(height_m),
      opt_(options),
      r_tip_(arm.spec().tip_radius_m),
      rng_(options.seed) {
  if (outline_.size() < 3) throw std::invalid_argument("AnalyticCell: outline needs 3 vertices");
  q_motor_.n = arm.joint_count();
  qd_motor_.n = arm.joint_count();
}

void AnalyticCell::reset(const JointVector& q) {
  q_motor_ = q;
  qd_motor_ = JointVector{};
  qd_motor_.n = q.n;
  t_s_ = 0.0;
  anchored_ = false;
  tip_ = arm_.tip_position(q_motor_);
  solve_tip(tip_.xy(), arm_.compliance_xy(q_motor_));
  next_sample_t_ = 0.0;
  sample_ = {};
  sample_.valid = true;
  step(0.0, q, false);
}

void AnalyticCell::shift_part(Vec2 d_m) {
  for (Vec2& v : outline_) v += d_m;
  part_shift_m_ += d_m;
  anchor_ += d_m;  // the stick anchor is a point of the part
}

double AnalyticCell::signed_distance_m(Vec2 p) const { return sim::signed_distance(outline_, p); }

int AnalyticCell::find_contacts(Vec2 p, Contact* out, int max) const {
  if (!present_ || tip_.z >= height_m_) return 0;
  const std::size_t n = outline_.size();
  int count = 0;
  // Parameter of the closest point on each edge, for the vertex rule.
  auto edge_param = [&](std::size_t i, Vec2& q) {
    const Vec2 a = outline_[i], b = outline_[(i + 1) % n];
    const Vec2 ab = b - a;
    const double s = std::clamp((p - a).dot(ab) / ab.dot(ab), 0.0, 1.0);
    q = a + ab * s;
    return s;
  };
  for (std::size_t i = 0; i < n && count < max; ++i) {
    Vec2 q;
    const double s = edge_param(i, q);
    const Vec2 a = outline_[i], b = outline_[(i + 1) % n];
    if (s > 0.0 && s < 1.0) {
      const Vec2 n_out = (b - a).perp_cw().normalized();  // CCW polygon: outward is to the right
      const double gap = (p - a).dot(n_out);
      if (gap < r_tip_ && gap > -r_tip_) out[count++] = Contact{n_out, gap, false};
    } else if (s <= 0.0) {
      // Vertex a: a contact feature only if the previous edge also ends there.
      Vec2 q_prev;
      const double s_prev = edge_param((i + n - 1) % n, q_prev);
      if (s_prev >= 1.0) {
        const Vec2 d = p - a;
        const double gap = d.norm();
        if (gap < r_tip_ && gap > 0.0) out[count++] = Contact{d * (1.0 / gap), gap, true};
      }
    }
  }
  return count;
}

AnalyticCell::Eval AnalyticCell::evaluate(Vec2 p) const {
  Eval e;
  Contact contacts[8];
  e.nc = find_contacts(p, contacts, 8);
  if (e.nc == 0) return e;
  const double kc = opt_.contact_stiffness_n_per_m, kt = opt_.tangential_stiffness_n_per_m;
  double n_sum = 0.0;
  for (int k = 0; k < e.nc; ++k) {
    const Contact& ct = contacts[k];
    const double pen = r_tip_ - ct.gap;
    const double nn = kc * pen;
    e.f_n += ct.n * nn;
    n_sum += nn;
    e.jxx -= kc * ct.n.x * ct.n.x;
    e.jxy -= kc * ct.n.x * ct.n.y;
    e.jyy -= kc * ct.n.y * ct.n.y;
    if (ct.vertex) {  // the normal turns with p
      const double g = kc * pen / ct.gap;
      e.jxx += g * (1.0 - ct.n.x * ct.n.x);
      e.jxy += g * (-ct.n.x * ct.n.y);
      e.jyy += g * (1.0 - ct.n.y * ct.n.y);
    }
  }
  e.n_sum = n_sum;
  const Vec2 n_bar = e.f_n.norm() > 0.0 ? e.f_n.normalized() : contacts[0].n;
  e.t = n_bar.perp_ccw();
  // Friction: stick spring to the anchor, capped by mu * N (slip).
  const Vec2 anchor = anchored_ ? anchor_ : p;
  const double disp = (p - anchor).dot(e.t);
  double ft = -kt * disp;
  const double cap = opt_.mu * n_sum;
  e.slipping = std::fabs(ft) > cap;
  if (e.slipping) {
    ft = std::copysign(cap, ft);
  } else {
    e.jxx -= kt * e.t.x * e.t.x;
    e.jxy -= kt * e.t.x * e.t.y;
    e.jyy -= kt * e.t.y * e.t.y;
  }
  e.f = e.f_n + e.t * ft;
  return e;
}

void AnalyticCell::solve_tip(Vec2 p0, const Mat2& c_model) {
  const Mat2 c{c_model.xx * opt_.compliance_scale, c_model.xy * opt_.compliance_scale,
               c_model.yx * opt_.compliance_scale, c_model.yy * opt_.compliance_scale};
  const double kt = opt_.tangential_stiffness_n_per_m;
  Vec2 p = tip_.xy();  // warm start
  if (!std::isfinite(p.x)) p = p0;
  // A new contact set: carry the friction force over onto the new tangent.
  {
    const Eval e0 = evaluate(p);
    if (e0.nc == 0) {
      anchored_ = false;
    } else if (!anchored_) {
      anchored_ = true;
      anchor_ = p;
    } else if (e0.nc != contacts_prev_) {
      const double ft_prev =
          std::clamp(f_fric_prev_.dot(e0.t), -opt_.mu * e0.n_sum, opt_.mu * e0.n_sum);
      anchor_ = p + e0.t * (ft_prev / kt);
    }
  }
  auto residual = [&](Vec2 q, Eval& e) {
    e = evaluate(q);
    return q - p0 - c * e.f;
  };
  Eval e;
  Vec2 r = residual(p, e);
  for (int it = 0; it < 40 && r.norm() > 1e-10; ++it) {
    // Newton step on R(p) = p - p0 - C F(p); Jacobian I - C dF/dp.
    const double axx = 1.0 - (c.xx * e.jxx + c.xy * e.jxy), axy = -(c.xx * e.jxy + c.xy * e.jyy);
    const double ayx = -(c.yx * e.jxx + c.yy * e.jxy), ayy = 1.0 - (c.yx * e.jxy + c.yy * e.jyy);
    const double det = axx * ayy - axy * ayx;
    Vec2 dp{(ayy * r.x - axy * r.y) / det, (-ayx * r.x + axx * r.y) / det};
    if (dp.norm() > 0.5 * r_tip_) dp = dp * (0.5 * r_tip_ / dp.norm());
    // Backtracking: accept the first step that reduces the residual.
    double alpha = 1.0;
    Eval e_try;
    Vec2 r_try;
    for (int k = 0; k < 30; ++k, alpha *= 0.5) {
      r_try = residual(p - dp * alpha, e_try);
      if (r_try.norm() < r.norm()) break;
    }
    p = p - dp * alpha;
    e = e_try;
    r = r_try;
  }
  if (e.nc > 0) {
    if (!anchored_) {
      anchored_ = true;
      anchor_ = p;
    }
    if (e.slipping) {
      // Move the anchor so the stick spring holds exactly the slip force.
      const double disp = (p - anchor_).dot(e.t);
      anchor_ = p - e.t * (std::copysign(opt_.mu * e.n_sum, disp) / kt);
    }
  } else {
    anchored_ = false;
  }
  contacts_prev_ = e.nc;
  f_fric_prev_ = e.nc > 0 ? e.f - e.f_n : Vec2{};
  in_contact_ = e.nc > 0;
  f_probe_ = in_contact_ ? e.f : Vec2{};
  tip_.x = p.x;
  tip_.y = p.y;
  if (present_ && tip_.z < height_m_ && sim::point_in_polygon(outline_, p)) collided_ = true;
}

void AnalyticCell::step(double dt_s, const JointVector& q_cmd, bool command_valid) {
  if (command_valid && arm_ok_ && opt_.servo_natural_hz > 0.0 && dt_s > 0.0) {
    const double w = 2.0 * 3.141592653589793 * opt_.servo_natural_hz;
    const int sub = 10;
    const double h = dt_s / sub;
    for (int k = 0; k < sub; ++k) {
      for (std::size_t i = 0; i < q_motor_.n; ++i) {
        if (stalled_[i]) {
          qd_motor_[i] = 0.0;
          continue;
        }
        const double v = arm_.spec().joints[i].velocity_limit_rad_s * opt_.velocity_scale;
        const double acc =
            w * w * (q_cmd[i] - q_motor_[i]) - 2.0 * opt_.servo_damping_ratio * w * qd_motor_[i];
        qd_motor_[i] = std::clamp(qd_motor_[i] + acc * h, -v, v);
        q_motor_[i] += qd_motor_[i] * h;
      }
    }
  } else if (command_valid && arm_ok_) {
    const double tau = opt_.servo_time_constant_s;
    const double alpha = dt_s > 0.0 ? 1.0 - std::exp(-dt_s / tau) : 0.0;
    for (std::size_t i = 0; i < q_motor_.n; ++i) {
      if (stalled_[i]) continue;
      const double v = arm_.spec().joints[i].velocity_limit_rad_s * opt_.velocity_scale;
      const double dq = std::clamp((q_cmd[i] - q_motor_[i]) * alpha, -v * dt_s, v * dt_s);
      q_motor_[i] += dq;
    }
  }
  t_s_ += dt_s;
  const Vec3 p0 = arm_.tip_position(q_motor_);
  tip_.z = p0.z;
  solve_tip(p0.xy(), arm_.compliance_xy(q_motor_));
  const double f_n = f_probe_.norm();
  if (f_slide_n_ > 0.0 && f_n > f_slide_n_) {
    // Quasi-static sliding: the part gives way along the force on it (-F_probe) until the
    // contact spring carries only the friction limit again.
    shift_part(f_probe_ * (-(f_n - f_slide_n_) / (f_n * opt_.contact_stiffness_n_per_m)));
    solve_tip(p0.xy(), arm_.compliance_xy(q_motor_));
  }
  // Force table: the force on the part (= -force on the probe), plus bias and noise.
  while (t_s_ + 1e-12 >= next_sample_t_) {
    if (!frozen_ && !device_fault_) {
      Vec2 f = -f_probe_ + opt_.bias_n;
      f.x += opt_.noise_sigma_n * noise_(rng_);
      f.y += opt_.noise_sigma_n * noise_(rng_);
      if (t_s_ < spike_until_) f += spike_;
      if (!repeat_) sample_.f_n = f;
      sample_.t_s = t_s_;
      ++sample_.seq;
      sample_.valid = true;
    }
    next_sample_t_ += opt_.sample_period_s;
  }
}

tracker::TrackerInput AnalyticCell::input() const {
  tracker::TrackerInput in;
  in.t_s = t_s_;
  in.q_rad = q_motor_;
  in.force = sample_;
  in.force.device_ok = !device_fault_;
  in.arm_ok = arm_ok_;
  return in;
}

RunStats run_closed_loop(tracker::Tracker& tr, AnalyticCell& cell, double t_max_s) {
  return run_closed_loop(tr, cell, t_max_s, [](const tracker::TrackerOutput&) {});
}

PartShape load_shape(const std::string& name) {
  const sim::Part part = sim::load_part(std::string(CONTOURD_PARTS_DIR) + "/" + name + ".json");
  return PartShape{part.name, part.outline_m, part.height_m};
}

PartShape shape_at(const PartShape& s, Vec2 offset_m) {
  PartShape r = s;
  for (auto& v : r.outline_m) v += offset_m;
  return r;
}

Errors errors_of(const AnalyticCell& cell, const std::vector<Vec2>& pts) {
  Errors e;
  if (pts.empty()) return e;
  double sq = 0.0, sum = 0.0;
  for (const Vec2 p : pts) {
    const double d = cell.signed_distance_m(p);
    sq += d * d;
    sum += d;
    e.max_m = std::max(e.max_m, std::fabs(d));
  }
  e.rms_m = std::sqrt(sq / pts.size());
  e.mean_signed_m = sum / pts.size();
  return e;
}

std::vector<Vec2> compensated(const std::vector<tracker::ContourPoint>& pts) {
  std::vector<Vec2> v;
  for (const auto& p : pts) v.push_back(p.p_m);
  return v;
}
std::vector<Vec2> raw(const std::vector<tracker::ContourPoint>& pts) {
  std::vector<Vec2> v;
  for (const auto& p : pts) v.push_back(p.p_raw_m);
  return v;
}

tracker::TrackerParams scenario_params(const Scenario& s) {
  tracker::TrackerParams p;
  p.mode = s.mode;
  p.direction = s.direction;
  return p;
}

ScenarioResult run_scenario(const tracker::Kinematics& arm, const tracker::TrackerParams& p,
                            const Scenario& s) {
  const PartShape shape = shape_at(load_shape(s.shape), s.part_offset_m);
  AnalyticCell cell(arm, shape.outline_m, shape.height_m, s.cell);
  cell.reset(arm.spec().home_rad);
  tracker::Tracker tr(arm, p);
  if (!tr.start(s.request)) throw std::runtime_error("run_scenario: start() refused");
  ScenarioResult r;
  r.stats = run_closed_loop(tr, cell, s.t_max_s);
  r.comp = errors_of(cell, compensated(r.stats.points));
  r.raw = errors_of(cell, raw(r.stats.points));
  r.band_share = r.stats.trace_samples > 0
                     ? static_cast<double>(r.stats.trace_samples_in_band) / r.stats.trace_samples
                     : 0.0;
  r.mean_speed_m_s =
      r.stats.tracing_time_s > 0.0 ? r.stats.path_length_m / r.stats.tracing_time_s : 0.0;
  return r;
}

const char* mode_name(tracker::Mode m) {
  return m == tracker::Mode::kStepwise ? "stepwise" : "continuous";
}
const char* direction_name(tracker::Direction d) {
  return d == tracker::Direction::kCw ? "cw" : "ccw";
}

}  // namespace contourd::test
