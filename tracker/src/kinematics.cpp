// Kinematics of a serial chain of revolute joints: FK, geometric Jacobian, IK, compliance.
//
// Written with Eigen directly rather than Orocos KDL: the tracker calls FK, the Jacobian and IK
// on every 1 ms tick, and fixed-size (or fixed-maximum-size) Eigen matrices keep all of that on
// the stack: no allocation in the real-time path, a few microseconds per IK, and no extra
// dependency (KDL's JntArray and Jacobian are heap-allocated dynamic-size types, and its
// position IK solvers are generic iterative solvers we would wrap anyway to get the "probe
// vertical" task). urdfdom (urdf.cpp) still does the parsing.
//
// Conventions. Frame of joint i = parent link frame * origin_i (URDF <origin>), then a rotation
// q_i + zero_offset_i about axis_i expressed in that frame (q is what the encoders read: every
// public function takes and returns encoder angles, and the limits are on encoder angles, so
// derivatives by q equal those by the link angle); the result is the child link's frame. The first
// origin is preceded by the base pose in the table frame (translation base_xyz_m, rotation
// base_yaw_rad about z). The tool point (probe tip centre) is tool_offset_m in the last link's
// frame; the probe axis points from the tip centre up the probe.

#include "contourd/tracker/kinematics.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "contourd/arm_model/rigid_body.hpp"

namespace contourd::tracker {
namespace {

using Mat3 = Eigen::Matrix3d;
using V3 = Eigen::Vector3d;

using rigid_body::axis_rotation;
using rigid_body::to_eigen;
using rigid_body::to_vec3;

/// Frame storage: row-major R (9) then t (3).
void store(std::array<double, 12>& f, const Mat3& r, const V3& t) {
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) f[static_cast<std::size_t>(3 * i + j)] = r(i, j);
    f[static_cast<std::size_t>(9 + i)] = t(i);
  }
}

void load(const std::array<double, 12>& f, Mat3& r, V3& t) noexcept {
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) r(i, j) = f[static_cast<std::size_t>(3 * i + j)];
    t(i) = f[static_cast<std::size_t>(9 + i)];
  }
}

/// Everything the chain walk yields, in the table frame.
struct ChainState {
  std::array<V3, kMaxJoints> axis;    // joint axes (unit)
  std::array<V3, kMaxJoints> origin;  // points on the joint axes
  V3 tip = V3::Zero();
  V3 probe_axis = V3::UnitZ();
};

}  // namespace

Kinematics::Kinematics(ArmSpec spec) : spec_(std::move(spec)) {
  const std::size_t n = spec_.joints.size();
  if (n == 0) throw std::invalid_argument("Kinematics: arm '" + spec_.name + "' has no joints");
  if (n > kMaxJoints) {
    throw std::invalid_argument("Kinematics: arm '" + spec_.name + "' has " + std::to_string(n) +
                                " joints; at most " + std::to_string(kMaxJoints) +
                                " are supported");
  }
  if (!(spec_.probe_stiffness_n_per_m > 0.0)) {
    throw std::invalid_argument("Kinematics: arm '" + spec_.name +
                                "': probe_stiffness_n_per_m must be > 0");
  }
  for (std::size_t i = 0; i < n; ++i) {
    JointSpec& j = spec_.joints[i];
    const V3 axis = to_eigen(j.axis);
    if (!(axis.norm() > 1e-9) || !axis.allFinite()) {
      throw std::invalid_argument("Kinematics: joint '" + j.name +
                                  "' has a zero or non-finite axis");
    }
    if (!(j.stiffness_nm_per_rad > 0.0)) {
      throw std::invalid_argument("Kinematics: joint '" + j.name +
                                  "': stiffness_nm_per_rad must be > 0");
    }
    if (!std::isfinite(j.zero_offset_rad)) {
      throw std::invalid_argument("Kinematics: joint '" + j.name +
                                  "': zero_offset_rad must be finite");
    }
    if (!(std::isfinite(j.dead_band_rad) && j.dead_band_rad >= 0.0)) {
      throw std::invalid_argument("Kinematics: joint '" + j.name +
                                  "': dead_band_rad must be finite and >= 0 (0: none), got " +
                                  std::to_string(j.dead_band_rad));
    }
    if (!(j.lower_rad <= j.upper_rad)) {
      throw std::invalid_argument("Kinematics: joint '" + j.name +
                                  "': lower limit above upper limit");
    }
    const V3 unit = axis.normalized();
    j.axis = to_vec3(unit);
    axes_[i] = j.axis;
    compliance_rad_per_nm_[i] = 1.0 / j.stiffness_nm_per_rad;
    half_dead_band_rad_[i] = 0.5 * j.dead_band_rad;
    has_dead_band_ = has_dead_band_ || j.dead_band_rad > 0.0;
    rigid_body::Frame origin = rigid_body::joint_origin(j);
    if (i == 0) origin = rigid_body::base_frame(spec_) * origin;
    store(origin_frames_[i], origin.linear(), origin.translation());
  }
  const V3 offset = to_eigen(spec_.tool_offset_m);
  probe_axis_link_ = offset.norm() > 1e-9 ? to_vec3(-offset.normalized()) : Vec3{0.0, 0.0, 1.0};
}

namespace {

/// Walks the chain for encoder angles q (each joint turns by q_i plus its zero offset). Free
/// function so the private frame arrays stay Eigen-free in the header.
void walk(const std::array<std::array<double, 12>, kMaxJoints>& frames,
          const std::array<Vec3, kMaxJoints>& axes, const std::vector<JointSpec>& joints,
          std::size_t n, const JointVector& q, const Vec3& tool_offset, const Vec3& probe_axis_link,
          ChainState& out) noexcept {
  Mat3 r = Mat3::Identity();
  V3 t = V3::Zero();
  for (std::size_t i = 0; i < n; ++i) {
    Mat3 ro;
    V3 to;
    load(frames[i], ro, to);
    t = t + r * to;
    r = r * ro;
    const V3 a_local = to_eigen(axes[i]);
    out.axis[i] = r * a_local;
    out.origin[i] = t;
    r = r * axis_rotation(a_local, q[i] + joints[i].zero_offset_rad);
  }
  out.tip = t + r * to_eigen(tool_offset);
  out.probe_axis = r * to_eigen(probe_axis_link);
}

}  // namespace

Vec3 Kinematics::tip_position(const JointVector& q) const noexcept {
  ChainState s;
  walk(origin_frames_, axes_, spec_.joints, joint_count(), q, spec_.tool_offset_m, probe_axis_link_,
       s);
  return to_vec3(s.tip);
}

Vec3 Kinematics::tool_axis(const JointVector& q) const noexcept {
  ChainState s;
  walk(origin_frames_, axes_, spec_.joints, joint_count(), q, spec_.tool_offset_m, probe_axis_link_,
       s);
  return to_vec3(s.probe_axis);
}

void Kinematics::position_jacobian(const JointVector& q,
                                   double (&out)[3][kMaxJoints]) const noexcept {
  ChainState s;
  const std::size_t n = joint_count();
  walk(origin_frames_, axes_, spec_.joints, n, q, spec_.tool_offset_m, probe_axis_link_, s);
  for (std::size_t c = 0; c < kMaxJoints; ++c) {
    V3 col = V3::Zero();
    if (c < n) col = s.axis[c].cross(s.tip - s.origin[c]);
    for (int r = 0; r < 3; ++r) out[r][c] = col(r);
  }
}

bool Kinematics::inverse(const Vec3& p_tip_m, const JointVector& seed,
                         JointVector& out) const noexcept {
  // Damped least squares (Levenberg-Marquardt style) Gauss-Newton on a 5-row task:
  //   r = [ tip(q) - p_target ;  L * a_x(q) ;  L * a_y(q) ]
  // with a the probe axis (unit, up the probe): a_x = a_y = 0 and a_z > 0 is "probe vertical,
  // pointing down". L weights the axis error like a tip displacement of an L-long lever, so
  // both parts of the task are in metres. Rows of J are exact derivatives: d tip/dq_i =
  // w_i x (tip - o_i), d a/dq_i = w_i x a. The step dq = -J^T (J J^T + lambda^2 I)^-1 r is a
  // fixed 5x5 Cholesky solve; lambda^2 shrinks with the residual so the last steps are plain
  // Gauss-Newton (quadratic convergence), and it keeps the step finite where J loses rank
  // (for the default arm J always has rank 4: the wrist roll column is zero, so the roll keeps
  // the seed's value, and the out-of-plane tilt is zero by construction). Steps are capped and
  // q is clamped to the joint limits after each step, so the search never leaves them; a target
  // that needs a joint outside its limits does not converge and is reported as false.
  constexpr int kMaxIterations = 40;
  constexpr double kAxisWeight_m = 0.1;
  constexpr double kTolerance_m = 1e-7;
  constexpr double kAxisTolerance = 1e-7;
  constexpr double kMaxStep_rad = 0.35;
  using TaskJacobian = Eigen::Matrix<double, 5, Eigen::Dynamic, 0, 5, kMaxJoints>;
  using JointStep = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxJoints, 1>;

  const std::size_t n = joint_count();
  if (seed.n != n) return false;
  if (!std::isfinite(p_tip_m.x) || !std::isfinite(p_tip_m.y) || !std::isfinite(p_tip_m.z)) {
    return false;
  }
  const V3 target = to_eigen(p_tip_m);
  out = seed;
  for (std::size_t i = 0; i < n; ++i) {
    if (!std::isfinite(out[i])) return false;
    out[i] = std::clamp(out[i], spec_.joints[i].lower_rad, spec_.joints[i].upper_rad);
  }
  ChainState s;
  TaskJacobian jac(5, static_cast<Eigen::Index>(n));
  Eigen::Matrix<double, 5, 1> res;
  for (int iter = 0; iter <= kMaxIterations; ++iter) {
    walk(origin_frames_, axes_, spec_.joints, n, out, spec_.tool_offset_m, probe_axis_link_, s);
    const V3 dp = s.tip - target;
    const V3& a = s.probe_axis;
    if (dp.norm() < kTolerance_m && std::hypot(a.x(), a.y()) < kAxisTolerance && a.z() > 0.0) {
      return within_limits(out);
    }
    if (iter == kMaxIterations) break;
    res << dp, kAxisWeight_m * a.x(), kAxisWeight_m * a.y();
    for (std::size_t c = 0; c < n; ++c) {
      const V3 dpos = s.axis[c].cross(s.tip - s.origin[c]);
      const V3 dax = s.axis[c].cross(a);
      const auto ci = static_cast<Eigen::Index>(c);
      jac(0, ci) = dpos.x();
      jac(1, ci) = dpos.y();
      jac(2, ci) = dpos.z();
      jac(3, ci) = kAxisWeight_m * dax.x();
      jac(4, ci) = kAxisWeight_m * dax.y();
    }
    const double lambda2_m2 = std::clamp(0.05 * res.squaredNorm(), 1e-12, 1e-2);
    Eigen::Matrix<double, 5, 5> a_mat = jac * jac.transpose();
    a_mat.diagonal().array() += lambda2_m2;
    const Eigen::Matrix<double, 5, 1> y = a_mat.llt().solve(res);
    JointStep dq = -(jac.transpose() * y);
    const double biggest = dq.cwiseAbs().maxCoeff();
    if (!std::isfinite(biggest)) return false;
    if (biggest > kMaxStep_rad) dq *= kMaxStep_rad / biggest;
    for (std::size_t i = 0; i < n; ++i) {
      out[i] = std::clamp(out[i] + dq(static_cast<Eigen::Index>(i)), spec_.joints[i].lower_rad,
                          spec_.joints[i].upper_rad);
    }
  }
  return false;
}

namespace {

/// C(q) = J K_q^-1 J^T + I / K_probe in x-y, from the Jacobian.
Mat2 compliance_of(const double (&jac)[3][kMaxJoints], std::size_t n,
                   const std::array<double, kMaxJoints>& k_inv, double c_probe) noexcept {
  Mat2 c{c_probe, 0.0, 0.0, c_probe};
  for (std::size_t i = 0; i < n; ++i) {
    c.xx += jac[0][i] * jac[0][i] * k_inv[i];
    c.xy += jac[0][i] * jac[1][i] * k_inv[i];
    c.yy += jac[1][i] * jac[1][i] * k_inv[i];
  }
  c.yx = c.xy;
  return c;
}

/// Each joint's half band along its planar lever, on the side of its load torque.
Vec2 dead_band_of(const double (&jac)[3][kMaxJoints], std::size_t n,
                  const std::array<double, kMaxJoints>& half_rad, Vec2 f_probe_n) noexcept {
  Vec2 out;
  for (std::size_t i = 0; i < n; ++i) {
    if (half_rad[i] == 0.0) continue;
    // The planar lever: the table measures no vertical force.
    const Vec2 lever{jac[0][i], jac[1][i]};
    out += lever * (half_rad[i] * dead_band_side(lever.dot(f_probe_n), lever.norm()));
  }
  return out;
}

}  // namespace

double dead_band_side(double torque_nm, double lever_m) noexcept {
  const double soft_nm = kDeadBandSideForce_n * lever_m;
  if (!(soft_nm > 0.0)) return 0.0;
  return torque_nm / std::sqrt(torque_nm * torque_nm + soft_nm * soft_nm);
}

Mat2 Kinematics::compliance_xy(const JointVector& q) const noexcept {
  double jac[3][kMaxJoints];
  position_jacobian(q, jac);
  return compliance_of(jac, joint_count(), compliance_rad_per_nm_,
                       1.0 / spec_.probe_stiffness_n_per_m);
}

Vec2 Kinematics::dead_band_xy(const JointVector& q, Vec2 f_probe_n) const noexcept {
  if (!has_dead_band_) return {};
  double jac[3][kMaxJoints];
  position_jacobian(q, jac);
  return dead_band_of(jac, joint_count(), half_dead_band_rad_, f_probe_n);
}

Vec2 Kinematics::deflection_xy(const JointVector& q, Vec2 f_probe_n) const noexcept {
  double jac[3][kMaxJoints];
  position_jacobian(q, jac);
  const Mat2 c = compliance_of(jac, joint_count(), compliance_rad_per_nm_,
                               1.0 / spec_.probe_stiffness_n_per_m);
  Vec2 out = c * f_probe_n;
  if (has_dead_band_) out += dead_band_of(jac, joint_count(), half_dead_band_rad_, f_probe_n);
  return out;
}

bool Kinematics::within_limits(const JointVector& q) const noexcept {
  if (q.n != joint_count()) return false;
  for (std::size_t i = 0; i < joint_count(); ++i) {
    const JointSpec& j = spec_.joints[i];
    if (!(q[i] >= j.lower_rad && q[i] <= j.upper_rad)) return false;
  }
  return true;
}

}  // namespace contourd::tracker
