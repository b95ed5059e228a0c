// Kinematic calibration: Levenberg-Marquardt over the parameters the touches determine.
//
// Parameters, in order of preference: each joint's zero offset, the tip radius, the tool offset
// (x, y, z in the last link's frame), each joint's origin error (x, y, z in its parent's
// frame). The residual of a reading is the signed distance of the tip centre at rest,
// FK(q) + C(q) F, from its solid's outline, minus the tip radius; the Jacobian is numeric (the
// arm rebuilt with each parameter nudged).
//
// Identifiability. Planar touches with a vertical probe cannot tell many of these apart (a
// shoulder zero offset, a wrist zero offset and a radial tool offset all shift the tip
// radially by a constant), and some do not act at all (a vertical base offset). A fit free in
// all of them lets a poorly determined combination take large cancelling values that match the
// touched features and extrapolate badly between them. So the fit is a maximum a posteriori
// one: each parameter has a prior centred on nominal with the typical deviation of a cell
// (kPrior*), and the cost is the touches' residuals over their noise plus the parameters over
// their priors. What the data determine moves freely; what they do not stays within its prior
// of nominal. A parameter whose posterior standard error is not well below its prior's
// (above kIdentified of it) is named unidentifiable: the data say little about it beyond the
// prior.
//
// A parameter with no lever on the touches at all (a vertical origin error of a joint whose
// parent frame stays level, the tool offset along the vertical probe: they move the tip along
// z only) is not fitted: the planar data cannot determine it, and free under its prior it would
// act only through the compliance's levers (C(q) F with the tip moved along the probe), taking
// up whatever the compliance model leaves unexplained (a dead band, friction) with large values.
// It is named unidentifiable and stays nominal. The test is the geometry alone: the column of
// the Jacobian with the forces taken out, over a change of its prior's size, against the
// touches' noise (kNoLever).
//
// Dead band. A joint with backlash rests, once loaded, against the stop on the side its torque
// turns it to: half its dead band beyond the spring's deflection, whatever the load. That is an
// offset of the tip along J_k sign(J_k^T F), constant in the force's size (the compliance fit
// does not see it) but not in its direction: radial touches see the pitch joints', tangential
// ones the base's. No other parameter acts like it, so without it the fit makes one up from the
// others (a shoulder zero offset of degrees). Each joint's half dead band is a parameter here,
// under its prior, and the calibrated arm carries the fitted bands: the traces compensate them
// as the fit models them (Kinematics::deflection_xy, the same smoothed side).

#include "contourd/calib/kinematic_fit.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <exception>
#include <limits>
#include <numbers>
#include <optional>
#include <string>
#include <vector>

#include "contourd/fit/outline.hpp"
#include "contourd/tracker/kinematics.hpp"
#include "number_text.hpp"

namespace contourd::calib {
namespace {

using Eigen::MatrixXd;
using Eigen::VectorXd;

/// Prior standard deviations: the typical deviations of a cell from its description.
constexpr double kPriorZero_rad = 0.1 * std::numbers::pi / 180.0;
constexpr double kPriorOrigin_m = 3e-4;
constexpr double kPriorTool_m = 1e-4;
constexpr double kPriorTip_m = 2e-5;
/// Of half a joint's dead band: a worn joint's (the band 0.05 degree wide).
constexpr double kPriorDeadBand_rad = 0.025 * std::numbers::pi / 180.0;
/// Posterior sigma above this fraction of the prior's: not determined by the data.
constexpr double kIdentified = 0.5;
/// Below this fraction of its own size a parameter's effect independent of the others': a
/// warning (its error is inflated by more than 1/kWarn by its likeness to the others).
constexpr double kWarn = 0.1;
/// Numeric-derivative steps (rad for offsets, m for lengths).
constexpr double kStep = 1e-6;
/// Plausibility: beyond these the fit has explained a mismatch, not an arm.
constexpr double kMaxZeroOffset_rad = 0.035;  // 2 degrees
constexpr double kMaxLengthError_m = 0.005;
constexpr double kMaxTipRadiusFraction = 0.5;
/// A parameter whose prior-sized change moves the unloaded touches by less than this fraction
/// of their noise (RMS) has no lever in the plane: not fitted, nominal.
constexpr double kNoLever = 0.02;

struct Layout {
  std::size_t n = 0;
  [[nodiscard]] std::size_t count() const { return 5 * n + 4; }
  [[nodiscard]] std::size_t dead(std::size_t j) const { return 4 * n + 4 + j; }
  [[nodiscard]] std::size_t zero(std::size_t j) const { return j; }
  [[nodiscard]] std::size_t tip() const { return n; }
  [[nodiscard]] std::size_t tool(std::size_t c) const { return n + 1 + c; }
  [[nodiscard]] std::size_t origin(std::size_t j, std::size_t c) const { return n + 4 + 3 * j + c; }
  [[nodiscard]] double prior(std::size_t k) const {
    if (k < n) return kPriorZero_rad;
    if (k == n) return kPriorTip_m;
    if (k < n + 4) return kPriorTool_m;
    if (k >= 4 * n + 4) return kPriorDeadBand_rad;
    return kPriorOrigin_m;
  }
  [[nodiscard]] std::string name(std::size_t k) const {
    static constexpr const char* kAxis[] = {".x", ".y", ".z"};
    if (k < n) return "zero_offset_j" + std::to_string(k + 1);
    if (k == n) return "tip_radius";
    if (k < n + 4) return std::string("tool_offset") + kAxis[k - n - 1];
    if (k >= 4 * n + 4) return "dead_band_j" + std::to_string(k - 4 * n - 4 + 1);
    const std::size_t j = (k - n - 4) / 3, c = (k - n - 4) % 3;
    return "origin_error_j" + std::to_string(j + 1) + kAxis[c];
  }
};

struct Params {
  std::vector<double> zero_rad, dead_rad;
  std::vector<Vec3> origin_m;
  Vec3 tool_m;
  double tip_m = 0.0;
};

Params unpack(const Layout& l, const VectorXd& theta) {
  Params p;
  p.zero_rad.resize(l.n);
  p.origin_m.resize(l.n);
  p.dead_rad.resize(l.n);
  for (std::size_t j = 0; j < l.n; ++j) {
    p.zero_rad[j] = theta(static_cast<Eigen::Index>(l.zero(j)));
    p.dead_rad[j] = theta(static_cast<Eigen::Index>(l.dead(j)));
    p.origin_m[j] = {theta(static_cast<Eigen::Index>(l.origin(j, 0))),
                     theta(static_cast<Eigen::Index>(l.origin(j, 1))),
                     theta(static_cast<Eigen::Index>(l.origin(j, 2)))};
  }
  p.tool_m = {theta(static_cast<Eigen::Index>(l.tool(0))),
              theta(static_cast<Eigen::Index>(l.tool(1))),
              theta(static_cast<Eigen::Index>(l.tool(2)))};
  p.tip_m = theta(static_cast<Eigen::Index>(l.tip()));
  return p;
}

std::optional<ArmSpec> arm_with(const ArmSpec& arm, const Layout& l, const VectorXd& theta) {
  const Params p = unpack(l, theta);
  try {
    return apply_parameters(arm, {}, 0.0, p.zero_rad, p.origin_m, p.tool_m, p.tip_m);
  } catch (const std::exception&) {
    return std::nullopt;
  }
}

struct Problem {
  const ArmSpec& arm;
  Layout layout;
  std::vector<fit::Outline> outlines;
  std::span<const ContactGroup> groups;
  std::size_t readings = 0;
  /// Residuals of the unloaded arm (forces and offsets taken out): the geometry alone.
  bool geometric = false;

  /// Residuals at theta (false if the parameters make no arm).
  bool residuals(const VectorXd& theta, VectorXd& out) const {
    const std::optional<ArmSpec> a = arm_with(arm, layout, theta);
    if (!a) return false;
    const tracker::Kinematics kin(*a);
    out.resize(static_cast<Eigen::Index>(readings));
    Eigen::Index i = 0;
    for (const ContactGroup& g : groups) {
      const fit::Outline& o = outlines[g.solid];
      for (const Reading& rd : g.readings) {
        Vec2 tip = kin.tip_position(rd.q_rad).xy();
        if (!geometric) {
          tip += kin.compliance_xy(rd.q_rad) * rd.f_n + rd.offset_m +
                 dead_band_xy(kin, theta, rd.q_rad, rd.f_n);
        }
        out(i++) = o.closest(tip).distance_m - a->tip_radius_m;
      }
    }
    return out.allFinite();
  }

  /// Where the joints' dead bands put the loaded tip: each joint's half band (theta) along its
  /// lever, on the side its torque from the force on the probe turns it to.
  [[nodiscard]] Vec2 dead_band_xy(const tracker::Kinematics& kin, const VectorXd& theta,
                                  const JointVector& q, Vec2 f_n) const {
    double jac[3][tracker::kMaxJoints];
    kin.position_jacobian(q, jac);
    Vec2 out;
    for (std::size_t k = 0; k < layout.n; ++k) {
      const double half = theta(static_cast<Eigen::Index>(layout.dead(k)));
      if (half == 0.0) continue;
      const Vec2 lever{jac[0][k], jac[1][k]};
      out += lever * (half * tracker::dead_band_side(lever.dot(f_n), lever.norm()));
    }
    return out;
  }

  bool jacobian(const VectorXd& theta, const std::vector<std::size_t>& cols, MatrixXd& jac) const {
    jac.resize(static_cast<Eigen::Index>(readings), static_cast<Eigen::Index>(cols.size()));
    VectorXd plus, minus;
    for (std::size_t c = 0; c < cols.size(); ++c) {
      VectorXd t = theta;
      t(static_cast<Eigen::Index>(cols[c])) += kStep;
      if (!residuals(t, plus)) return false;
      t(static_cast<Eigen::Index>(cols[c])) -= 2.0 * kStep;
      if (!residuals(t, minus)) return false;
      jac.col(static_cast<Eigen::Index>(c)) = (plus - minus) / (2.0 * kStep);
    }
    return true;
  }
};

double rms(const VectorXd& r) {
  return r.size() > 0 ? std::sqrt(r.squaredNorm() / static_cast<double>(r.size())) : 0.0;
}

}  // namespace

KinematicResult fit_kinematics(const ArmSpec& arm_in, std::span<const std::vector<Vec2>> solids_m,
                               std::span<const ContactGroup> groups,
                               const KinematicOptions& options) {
  // The bands are fitted from none: the arm's own (an earlier calibration's) are not a start.
  ArmSpec arm = arm_in;
  for (tracker::JointSpec& j : arm.joints) j.dead_band_rad = 0.0;
  KinematicResult r;
  r.calibrated = arm;
  const std::size_t n = arm.joints.size();
  r.zero_offset_rad.assign(n, 0.0);
  r.zero_offset_sigma_rad.assign(n, 0.0);
  r.origin_error_m.assign(n, Vec3{});

  Problem pb{arm, Layout{n}, {}, groups, 0};
  for (std::size_t s = 0; s < solids_m.size(); ++s) {
    try {
      pb.outlines.emplace_back(solids_m[s]);
    } catch (const std::exception& e) {
      r.message = "kinematic fit: solid " + std::to_string(s) + " is not an outline: " + e.what();
      return r;
    }
  }
  std::vector<std::size_t> per_solid(solids_m.size(), 0);
  for (std::size_t g = 0; g < groups.size(); ++g) {
    if (groups[g].solid >= solids_m.size()) {
      r.message = "kinematic fit: group " + std::to_string(g) + " touches solid " +
                  std::to_string(groups[g].solid) + " but the artefact has " +
                  std::to_string(solids_m.size()) + " solids";
      return r;
    }
    for (const Reading& rd : groups[g].readings) {
      if (rd.q_rad.n != n) {
        r.message = "kinematic fit: group " + std::to_string(g) + " has a reading of " +
                    std::to_string(rd.q_rad.n) + " joints for an arm of " + std::to_string(n);
        return r;
      }
    }
    pb.readings += groups[g].readings.size();
    per_solid[groups[g].solid] += groups[g].readings.size();
  }
  const std::size_t touched = static_cast<std::size_t>(
      std::count_if(per_solid.begin(), per_solid.end(), [](std::size_t c) { return c > 0; }));
  if (touched < 2) {
    r.message = "kinematic fit: readings on " + std::to_string(touched) +
                " solid(s); touch at least 2 solids of the artefact, spread over the table, so "
                "the fit sees the arm's geometry and not one spot of it";
    return r;
  }

  const Layout& l = pb.layout;
  const std::size_t np = l.count();
  VectorXd theta = VectorXd::Zero(static_cast<Eigen::Index>(np));
  VectorXd res;
  if (!pb.residuals(theta, res)) {
    r.message =
        "kinematic fit: the residuals of the nominal arm are not finite (readings with "
        "non-finite joints or forces?)";
    return r;
  }
  r.residual_before_m = rms(res);

  if (pb.readings < 3 * n) {
    r.message = "kinematic fit: " + std::to_string(pb.readings) + " readings for an arm of " +
                std::to_string(n) + " joints; at least 3 per joint are needed: touch more points";
    return r;
  }
  // Every parameter with a lever in the plane is fitted under its prior (see the file
  // comment); those without stay nominal. Scaled by the prior, a parameter's unknown is
  // theta_k / prior_k, with a unit prior term; the touches' residuals are divided by their
  // noise.
  std::vector<std::size_t> all(np), chosen, no_lever;
  for (std::size_t k = 0; k < np; ++k) all[k] = k;
  {
    // The dead band acts only under load: judged on the loaded readings.
    MatrixXd geo, loaded;
    pb.geometric = true;
    bool ok = pb.jacobian(theta, all, geo);
    pb.geometric = false;
    VectorXd ones = theta;
    for (std::size_t j = 0; j < n; ++j) ones(static_cast<Eigen::Index>(l.dead(j))) = 0.0;
    ok = ok && pb.jacobian(ones, all, loaded);
    for (std::size_t j = 0; j < n; ++j)
      geo.col(static_cast<Eigen::Index>(l.dead(j))) =
          loaded.col(static_cast<Eigen::Index>(l.dead(j)));
    if (!ok) {
      r.message = "kinematic fit: the nominal arm cannot be nudged about its parameters";
      return r;
    }
    const double per_reading = 1.0 / std::sqrt(static_cast<double>(pb.readings));
    for (std::size_t k = 0; k < np; ++k) {
      const double moved_m =
          geo.col(static_cast<Eigen::Index>(k)).norm() * per_reading * l.prior(k);
      (moved_m < kNoLever * options.touch_sigma_m ? no_lever : chosen).push_back(k);
    }
  }
  std::size_t ns = 0;
  VectorXd prior;
  // theta over the fitted parameters, and back (the others stay at 0: nominal).
  const auto sub = [&](const VectorXd& full) {
    VectorXd v(static_cast<Eigen::Index>(ns));
    for (std::size_t c = 0; c < ns; ++c)
      v(static_cast<Eigen::Index>(c)) = full(static_cast<Eigen::Index>(chosen[c]));
    return v;
  };
  // The touches' noise: the option at first; then, as long as the residuals say it is larger
  // (what the model leaves unexplained counts as noise too), fitted again with that, so an
  // unmodelled error does not drive poorly determined parameters beyond their priors.
  double noise = options.touch_sigma_m;
  const VectorXd theta0 = theta, res0 = res;
  MatrixXd jac;
  // A dead band is no less than none: one that comes out negative (standing in for something
  // else that varies with the pose) is held at zero and the fit made again without it.
  for (std::size_t round = 0; round <= n; ++round) {
    ns = chosen.size();
    prior.resize(static_cast<Eigen::Index>(ns));
    for (std::size_t c = 0; c < ns; ++c) prior(static_cast<Eigen::Index>(c)) = l.prior(chosen[c]);
    noise = options.touch_sigma_m;
    for (int pass = 0; pass < 3; ++pass) {
      theta = theta0;
      res = res0;
      auto total_cost = [&](const VectorXd& rr, const VectorXd& th) {
        return rr.squaredNorm() / (noise * noise) + sub(th).cwiseQuotient(prior).squaredNorm();
      };
      double cost = total_cost(res, theta), lambda = 1e-3;
      bool fresh = false;
      for (int it = 0; it < options.max_iterations; ++it) {
        if (!fresh) {
          if (!pb.jacobian(theta, chosen, jac)) break;
          jac = jac * prior.asDiagonal() / noise;
          fresh = true;
        }
        const VectorXd u = sub(theta).cwiseQuotient(prior);
        MatrixXd a = jac.transpose() * jac;
        a.diagonal().array() += 1.0;
        const VectorXd g = jac.transpose() * (res / noise) + u;
        MatrixXd damped = a;
        damped.diagonal() += lambda * a.diagonal();
        const VectorXd step = damped.ldlt().solve(-g);
        VectorXd trial = theta;
        for (std::size_t c = 0; c < ns; ++c) {
          const auto ci = static_cast<Eigen::Index>(c);
          trial(static_cast<Eigen::Index>(chosen[c])) += step(ci) * prior(ci);
        }
        VectorXd trial_res;
        if (pb.residuals(trial, trial_res) && total_cost(trial_res, trial) < cost) {
          const double c2 = total_cost(trial_res, trial);
          const double gain = cost - c2;
          theta = trial;
          res = trial_res;
          cost = c2;
          lambda = std::max(lambda / 10.0, 1e-12);
          fresh = false;
          if (gain < 1e-12 * cost + 1e-30) break;
        } else {
          lambda *= 10.0;
          if (lambda > 1e8) break;
        }
      }
      const double seen = rms(res);
      if (!options.widen_noise || !(seen > 1.2 * noise)) break;
      noise = seen;
    }
    const std::size_t before = chosen.size();
    std::erase_if(chosen, [&](std::size_t k) {
      return k >= l.dead(0) && theta(static_cast<Eigen::Index>(k)) < 0.0;
    });
    if (chosen.size() == before) break;
    for (std::size_t j = 0; j < n; ++j) theta(static_cast<Eigen::Index>(l.dead(j))) = 0.0;
  }
  r.residual_after_m = rms(res);

  // Posterior errors at the solution. The touches' noise is the larger of the option and what
  // the residuals show, so an unmodelled error widens the errors rather than hiding.
  if (!pb.jacobian(theta, chosen, jac)) {
    r.message = "kinematic fit: the arm cannot be nudged about the fitted parameters";
    return r;
  }
  const double s2 = std::max(noise * noise, res.squaredNorm() / static_cast<double>(pb.readings));
  MatrixXd ju = jac * prior.asDiagonal();  // per unit of prior
  MatrixXd info = ju.transpose() * ju / s2;
  info.diagonal().array() += 1.0;
  const MatrixXd cov_u = info.ldlt().solve(
      MatrixXd::Identity(static_cast<Eigen::Index>(ns), static_cast<Eigen::Index>(ns)));
  std::vector<std::size_t> identified;
  for (const std::size_t k : no_lever) r.unidentifiable.push_back(l.name(k));
  for (std::size_t c = 0; c < ns; ++c) {
    const auto ki = static_cast<Eigen::Index>(c);
    const std::size_t k = chosen[c];
    if (std::sqrt(cov_u(ki, ki)) > kIdentified) {
      r.unidentifiable.push_back(l.name(k));
      continue;
    }
    identified.push_back(c);
    const double alone = std::sqrt(1.0 / info(ki, ki));
    if (alone < kWarn * std::sqrt(cov_u(ki, ki))) {
      r.warnings.push_back(l.name(k) + " is poorly determined: only " +
                           fmt(100.0 * alone / std::sqrt(cov_u(ki, ki)), "%.0f") +
                           " % of its effect differs from the other parameters'");
    }
  }
  // The condition number of the data's Jacobian of the identified parameters, each scaled by
  // its prior: how far the touches alone are from determining them.
  if (!identified.empty()) {
    MatrixXd jn(ju.rows(), static_cast<Eigen::Index>(identified.size()));
    for (std::size_t c = 0; c < identified.size(); ++c) {
      jn.col(static_cast<Eigen::Index>(c)) = ju.col(static_cast<Eigen::Index>(identified[c]));
    }
    Eigen::JacobiSVD<MatrixXd> svd(jn);
    const VectorXd sv = svd.singularValues();
    r.condition_number = sv(sv.size() - 1) > 0.0 ? sv(0) / sv(sv.size() - 1)
                                                 : std::numeric_limits<double>::infinity();
  }

  const Params p = unpack(l, theta);
  r.zero_offset_rad = p.zero_rad;
  r.origin_error_m = p.origin_m;
  r.tool_offset_error_m = p.tool_m;
  r.dead_band_rad.assign(n, 0.0);
  r.dead_band_sigma_rad.assign(n, 0.0);
  for (std::size_t c = 0; c < ns; ++c) {
    if (chosen[c] < l.dead(0)) continue;
    const std::size_t j = chosen[c] - l.dead(0);
    const auto ci = static_cast<Eigen::Index>(c);
    r.dead_band_rad[j] = 2.0 * std::max(0.0, p.dead_rad[j]);
    r.dead_band_sigma_rad[j] = 2.0 * std::sqrt(cov_u(ci, ci)) * l.prior(chosen[c]);
  }
  for (std::size_t c = 0; c < ns; ++c) {
    if (chosen[c] >= n) continue;  // zero offsets come first
    const auto ci = static_cast<Eigen::Index>(c);
    r.zero_offset_sigma_rad[chosen[c]] = std::sqrt(cov_u(ci, ci)) * l.prior(chosen[c]);
  }
  // Collapse the component names of a fully unidentifiable vector into the vector's name.
  auto collapse = [&](const std::string& stem) {
    auto& u = r.unidentifiable;
    const std::string x = stem + ".x", y = stem + ".y", z = stem + ".z";
    if (std::count(u.begin(), u.end(), x) && std::count(u.begin(), u.end(), y) &&
        std::count(u.begin(), u.end(), z)) {
      u.erase(std::remove_if(u.begin(), u.end(),
                             [&](const std::string& s) { return s == x || s == y || s == z; }),
              u.end());
      u.push_back(stem);
    }
  };
  collapse("tool_offset");
  for (std::size_t j = 0; j < n; ++j) collapse("origin_error_j" + std::to_string(j + 1));

  // Refusals: conditioning, then what the residual says about the artefact, then plausibility.
  if (!(r.condition_number <= options.condition_max)) {
    r.message = "kinematic fit: condition number " + fmt(r.condition_number) + " is above " +
                fmt(options.condition_max) +
                ": the touches do not determine the parameters; touch more points, at poses "
                "spread over the table";
    return r;
  }
  if (!(r.residual_after_m <= options.residual_max_m)) {
    std::size_t worst = 0;
    double worst_rms = -1.0;
    std::vector<double> ss(solids_m.size(), 0.0);
    Eigen::Index i = 0;
    for (const ContactGroup& g : groups) {
      for (std::size_t k = 0; k < g.readings.size(); ++k, ++i) ss[g.solid] += res(i) * res(i);
    }
    for (std::size_t s = 0; s < ss.size(); ++s) {
      if (per_solid[s] == 0) continue;
      const double v = std::sqrt(ss[s] / static_cast<double>(per_solid[s]));
      if (v > worst_rms) {
        worst_rms = v;
        worst = s;
      }
    }
    r.message = "kinematic fit: residual " + fmt(r.residual_after_m * 1e3) +
                " mm RMS after the fit, above " + fmt(options.residual_max_m * 1e3) +
                " mm (worst: solid " + std::to_string(worst) + ", " + fmt(worst_rms * 1e3) +
                " mm RMS): the touched artefact does not match the one described; check the "
                "artefact file and the plate's placement";
    return r;
  }
  auto implausible = [&](const std::string& name, double value, double limit, const char* unit,
                         double unit_scale) {
    r.message = "kinematic fit: " + name + " comes out at " + fmt(value * unit_scale) + " " + unit +
                ", beyond the plausible " + fmt(limit * unit_scale) + " " + unit +
                ": the fit has absorbed a mismatch between the touched artefact and its "
                "description (check the artefact file, the tip radius, the plate's placement)";
  };
  for (std::size_t j = 0; j < n; ++j) {
    if (std::abs(p.zero_rad[j]) > kMaxZeroOffset_rad) {
      implausible(l.name(l.zero(j)), p.zero_rad[j], kMaxZeroOffset_rad, "deg",
                  180.0 / std::numbers::pi);
      return r;
    }
  }
  for (std::size_t k = n + 1; k < l.dead(0); ++k) {
    const double v = theta(static_cast<Eigen::Index>(k));
    if (std::abs(v) > kMaxLengthError_m) {
      implausible(l.name(k), v, kMaxLengthError_m, "mm", 1e3);
      return r;
    }
  }
  if (std::abs(p.tip_m) > kMaxTipRadiusFraction * arm.tip_radius_m) {
    implausible("tip_radius", p.tip_m, kMaxTipRadiusFraction * arm.tip_radius_m, "mm", 1e3);
    return r;
  }

  r.tip_radius_error_m = p.tip_m;
  std::optional<ArmSpec> cal = arm_with(arm, l, theta);
  if (!cal) {
    r.message = "kinematic fit: the fitted parameters make no valid arm";
    return r;
  }
  // The bands as the residuals modelled them (a negative one was held at zero).
  for (std::size_t j = 0; j < n; ++j) cal->joints[j].dead_band_rad = r.dead_band_rad[j];
  r.calibrated = *cal;
  r.ok = true;
  return r;
}

}  // namespace contourd::calib
