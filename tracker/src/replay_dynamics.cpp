// The arm's inertia and link modes from its spec, the input shapers and the elastic deflection
// feed-forward of a replay (replay_dynamics.hpp). The links are rigid bodies on torsional springs
// to their motors; a position servo holds each motor where it is told. Accelerating the links
// takes a torque M(q) qdd that only the springs carry, so they bend by K^-1 M qdd: the tip lags
// its command on a speed-up and swings past it when the acceleration stops, ringing at the
// modes of M and K. Feed-forward puts the motors ahead by the bend (the links then follow the
// planned path); the shaper gives the acceleration changes that are left as steps in time that
// cancel each mode's ringing.

#include "replay_dynamics.hpp"

#include <Eigen/Dense>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <numbers>

#include "contourd/arm_model/rigid_body.hpp"
#include "replay_path.hpp"

namespace contourd::tracker::replay_detail {
namespace {

using Eigen::MatrixXd;
using Eigen::Vector3d;

MatrixXd mass_matrix_eigen(const ArmSpec& arm, const JointVector& q_rad) {
  const std::size_t n = arm.joints.size();
  MatrixXd m = MatrixXd::Zero(static_cast<Eigen::Index>(n), static_cast<Eigen::Index>(n));
  std::vector<Vector3d> axis(n), origin(n);
  rigid_body::Frame f = rigid_body::base_frame(arm);
  std::vector<rigid_body::Frame> link(n);
  for (std::size_t i = 0; i < n; ++i) {
    const JointSpec& j = arm.joints[i];
    f = f * rigid_body::joint_origin(j);
    const Vector3d a = rigid_body::to_eigen(j.axis).normalized();
    axis[i] = f.linear() * a;
    origin[i] = f.translation();
    f = f * rigid_body::joint_motion(a, q_rad[i] + j.zero_offset_rad);
    link[i] = f;
  }
  for (std::size_t l = 0; l < n; ++l) {
    const JointSpec& j = arm.joints[l];
    const Vector3d com = link[l] * rigid_body::to_eigen(j.child_com_m);
    const Eigen::Matrix3d r = link[l].linear();
    const Eigen::Matrix3d inertia =
        r * rigid_body::to_eigen(j.child_inertia_kgm2).asDiagonal() * r.transpose();
    Eigen::Matrix<double, 3, Eigen::Dynamic> jv(3, n), jw(3, n);
    jv.setZero();
    jw.setZero();
    for (std::size_t i = 0; i <= l; ++i) {
      jw.col(static_cast<Eigen::Index>(i)) = axis[i];
      jv.col(static_cast<Eigen::Index>(i)) = axis[i].cross(com - origin[i]);
    }
    m += j.child_mass_kg * jv.transpose() * jv + jw.transpose() * inertia * jw;
  }
  return m;
}

}  // namespace

std::vector<double> mass_matrix(const ArmSpec& arm, const JointVector& q_rad) {
  const MatrixXd m = mass_matrix_eigen(arm, q_rad);
  std::vector<double> out(static_cast<std::size_t>(m.size()));
  for (Eigen::Index r = 0; r < m.rows(); ++r)
    for (Eigen::Index c = 0; c < m.cols(); ++c)
      out[static_cast<std::size_t>(r * m.cols() + c)] = m(r, c);
  return out;
}

std::vector<LinkMode> link_modes(const ArmSpec& arm, const JointVector& q_rad) {
  const std::size_t n = arm.joints.size();
  const MatrixXd m = mass_matrix_eigen(arm, q_rad);
  MatrixXd k = MatrixXd::Zero(m.rows(), m.cols()), c = k;
  for (std::size_t i = 0; i < n; ++i) {
    const auto ii = static_cast<Eigen::Index>(i);
    k(ii, ii) = arm.joints[i].stiffness_nm_per_rad;
    c(ii, ii) = arm.joints[i].damping_nms_per_rad;
  }
  // K phi = w^2 M phi; the modes are M-orthonormal, so phi^T C phi = 2 zeta w.
  const Eigen::GeneralizedSelfAdjointEigenSolver<MatrixXd> es(k, m);
  std::vector<LinkMode> modes;
  for (Eigen::Index i = 0; i < es.eigenvalues().size(); ++i) {
    const double w2 = es.eigenvalues()(i);
    if (!(w2 > 0.0)) continue;
    const double w = std::sqrt(w2);
    const Eigen::VectorXd phi = es.eigenvectors().col(i);
    const double zeta = phi.dot(c * phi) / (2.0 * w);
    modes.push_back({w / (2.0 * std::numbers::pi), std::clamp(zeta, 0.0, 0.9)});
  }
  std::sort(modes.begin(), modes.end(),
            [](const LinkMode& a, const LinkMode& b) { return a.frequency_hz < b.frequency_hz; });
  return modes;
}

Shaper make_shaper(ShaperKind kind, const LinkMode& mode) {
  Shaper s;
  s.t_s[0] = 0.0;
  s.amplitude[0] = 1.0;
  if (kind == ShaperKind::kNone || !(mode.frequency_hz > 0.0)) return s;
  const double z = std::clamp(mode.damping_ratio, 0.0, 0.9);
  const double wd = 2.0 * std::numbers::pi * mode.frequency_hz * std::sqrt(1.0 - z * z);
  const double half_period_s = std::numbers::pi / wd;
  // K = exp(-zeta pi / sqrt(1 - zeta^2)): how much the mode decays in half a damped period.
  const double kk = std::exp(-z * std::numbers::pi / std::sqrt(1.0 - z * z));
  if (kind == ShaperKind::kZv) {
    const double d = 1.0 + kk;
    s.count = 2;
    s.t_s = {0.0, half_period_s};
    s.amplitude = {1.0 / d, kk / d};
  } else {
    const double d = 1.0 + 2.0 * kk + kk * kk;
    s.count = 3;
    s.t_s = {0.0, half_period_s, 2.0 * half_period_s};
    s.amplitude = {1.0 / d, 2.0 * kk / d, kk * kk / d};
  }
  return s;
}

Shaper convolve(const Shaper& a, const Shaper& b) {
  if (a.count * b.count > Shaper::kMaxImpulses)
    fail("the input shaper would need " + std::to_string(a.count * b.count) +
         " impulses (at most " + std::to_string(Shaper::kMaxImpulses) +
         "): shape fewer modes or use ZV");
  std::array<std::pair<double, double>, Shaper::kMaxImpulses> imp{};
  std::size_t n = 0;
  for (std::size_t i = 0; i < a.count; ++i)
    for (std::size_t j = 0; j < b.count; ++j)
      imp[n++] = {a.t_s[i] + b.t_s[j], a.amplitude[i] * b.amplitude[j]};
  std::sort(imp.begin(), imp.begin() + static_cast<std::ptrdiff_t>(n));
  Shaper s;
  s.count = n;
  for (std::size_t i = 0; i < n; ++i) {
    s.t_s[i] = imp[i].first;
    s.amplitude[i] = imp[i].second;
  }
  return s;
}

double residual_vibration(const Shaper& s, const LinkMode& mode) {
  const double w = 2.0 * std::numbers::pi * mode.frequency_hz;
  const double z = mode.damping_ratio;
  const double wd = w * std::sqrt(std::max(0.0, 1.0 - z * z));
  const double t_end = s.duration_s();
  double sc = 0.0, ss = 0.0;
  for (std::size_t i = 0; i < s.count; ++i) {
    const double e = s.amplitude[i] * std::exp(-z * w * (t_end - s.t_s[i]));
    sc += e * std::cos(wd * s.t_s[i]);
    ss += e * std::sin(wd * s.t_s[i]);
  }
  return std::hypot(sc, ss);  // the unshaped impulse, 1 at t_end, leaves 1 (same decay ref.)
}

JointVector elastic_deflection(const ArmSpec& arm, const JointVector& q_rad,
                               const JointVector& qdd_rad_s2) {
  const std::size_t n = arm.joints.size();
  const MatrixXd m = mass_matrix_eigen(arm, q_rad);
  JointVector out = q_rad;
  for (std::size_t i = 0; i < n; ++i) {
    double tau_nm = 0.0;
    for (std::size_t j = 0; j < n; ++j)
      tau_nm += m(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(j)) * qdd_rad_s2[j];
    out[i] = tau_nm / arm.joints[i].stiffness_nm_per_rad;
  }
  return out;
}

}  // namespace contourd::tracker::replay_detail
