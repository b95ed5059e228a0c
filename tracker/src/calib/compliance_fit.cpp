// Compliance identification: linear least squares in the compliances (1/k of each joint and of
// the probe) from loaded touches.
//
// Model. The encoders read the motor side; the link turns further by K^-1 J^T F and the probe
// bends by F / k_probe, so at a contact the tip centre sits at FK(q) + C(q) F with
// C(q) = sum_k c_k J_k J_k^T + c_p I (x-y rows of the Jacobian). Within one group (one contact
// point, several loads) that point does not move, so FK(q_i) + C(q_i) F_i = P_g for every
// reading i. Removing the group mean eliminates the unknown P_g and leaves equations linear in
// the compliances c; the kinematic errors cancel to first order in these differences.
//
// Identifiability. The unknowns are scaled by their nominal values (so each is ~1) and the
// design's columns normalised before the SVD. A parameter whose standard error exceeds
// rel_sigma_max of its value is not determined: if it belongs to the nearest-to-null direction
// together with others whose columns are (almost) parallel to it, only their sum acts on the
// data, and they are fitted as one lumped parameter (the sum is reported); otherwise it keeps
// its nominal value. A joint whose column is zero (no lever in the plane) is dropped at once.

#include "contourd/calib/compliance_fit.hpp"

#include <Eigen/Core>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <string>
#include <vector>

#include "contourd/tracker/kinematics.hpp"

namespace contourd::calib {
namespace {

using Eigen::MatrixXd;
using Eigen::VectorXd;

/// Forces of one group must spread by at least this for it to say anything about C.
constexpr double kMinForceSpread_n = 0.5;
/// Fewest groups with loads at several levels the fit accepts.
constexpr std::size_t kMinGroups = 3;
/// Identified compliances more than this factor off the nominal are refused as implausible.
constexpr double kMaxFactorOffNominal = 3.0;
/// A column this much smaller than the largest does not act on the data.
constexpr double kZeroColumn = 1e-9;

std::string param_name(std::size_t k, std::size_t n) {
  return k == n ? std::string("probe_stiffness") : "stiffness_j" + std::to_string(k + 1);
}

std::string fmt(double v, const char* spec = "%.3g") {
  char buf[64];
  std::snprintf(buf, sizeof buf, spec, v);
  return buf;
}

/// The scaled least-squares problem over the current units (single or lumped parameters).
struct Solve {
  VectorXd x, sigma;  // per unit: fitted scale of the nominal compliance and its error
  VectorXd singular;  // of the column-normalised design
  Eigen::MatrixXd v;  // right singular vectors (columns), same order
  double rss = 0.0;
  bool rank_deficient = false;
};

Solve solve(const MatrixXd& m, const VectorXd& b, double dof) {
  Solve s;
  const Eigen::Index u = m.cols();
  VectorXd norms = m.colwise().norm().transpose();
  MatrixXd mn = m;
  for (Eigen::Index j = 0; j < u; ++j) mn.col(j) /= norms(j);
  Eigen::JacobiSVD<MatrixXd> svd(mn, Eigen::ComputeThinU | Eigen::ComputeThinV);
  s.singular = svd.singularValues();
  s.v = svd.matrixV();
  const double tol = s.singular(0) * 1e-12;
  VectorXd inv = VectorXd::Zero(u);
  for (Eigen::Index j = 0; j < u; ++j) {
    if (s.singular(j) > tol) {
      inv(j) = 1.0 / s.singular(j);
    } else {
      s.rank_deficient = true;
    }
  }
  const VectorXd y = s.v * inv.asDiagonal() * svd.matrixU().transpose() * b;
  s.x = y.cwiseQuotient(norms);
  s.rss = (b - m * s.x).squaredNorm();
  const double s2 = dof > 0.0 ? s.rss / dof : std::numeric_limits<double>::infinity();
  const MatrixXd cov_n = s.v * inv.cwiseAbs2().asDiagonal() * s.v.transpose();
  s.sigma.resize(u);
  for (Eigen::Index j = 0; j < u; ++j) {
    s.sigma(j) = inv(u - 1) == 0.0 && std::abs(s.v(j, u - 1)) > 1e-6
                     ? std::numeric_limits<double>::infinity()
                     : std::sqrt(s2 * cov_n(j, j)) / norms(j);
  }
  return s;
}

}  // namespace

ComplianceResult fit_compliance(const ArmSpec& nominal, std::span<const ContactGroup> groups,
                                const ComplianceOptions& options) {
  ComplianceResult r;
  const std::size_t n = nominal.joints.size();
  const std::size_t p = n + 1;  // joints, then the probe
  r.stiffness_nm_per_rad.resize(n);
  r.stiffness_sigma.assign(n, 0.0);
  for (std::size_t k = 0; k < n; ++k) {
    r.stiffness_nm_per_rad[k] = nominal.joints[k].stiffness_nm_per_rad;
  }
  r.probe_stiffness_n_per_m = nominal.probe_stiffness_n_per_m;

  const tracker::Kinematics kin(nominal);
  VectorXd c_nom(static_cast<Eigen::Index>(p));
  for (std::size_t k = 0; k < n; ++k)
    c_nom(static_cast<Eigen::Index>(k)) = 1.0 / nominal.joints[k].stiffness_nm_per_rad;
  c_nom(static_cast<Eigen::Index>(n)) = 1.0 / nominal.probe_stiffness_n_per_m;

  // Rows: x and y of every reading of every usable group, minus the group's mean.
  std::vector<Eigen::Matrix<double, 2, Eigen::Dynamic>> blocks;
  std::vector<Eigen::Vector2d> rhs;
  VectorXd lever2 = VectorXd::Zero(static_cast<Eigen::Index>(p));  // mean |J_k,xy|^2
  std::size_t usable = 0, readings = 0;
  double dof = 0.0;
  for (std::size_t g = 0; g < groups.size(); ++g) {
    const auto& rd = groups[g].readings;
    if (rd.size() < 2) continue;
    double spread_n = 0.0;
    for (std::size_t i = 0; i < rd.size(); ++i) {
      for (std::size_t j = i + 1; j < rd.size(); ++j) {
        spread_n = std::max(spread_n, (rd[i].f_n - rd[j].f_n).norm());
      }
    }
    if (spread_n < kMinForceSpread_n) continue;
    for (const Reading& reading : rd) {
      if (reading.q_rad.n != n) {
        r.message = "compliance fit: group " + std::to_string(g) + " has a reading of " +
                    std::to_string(reading.q_rad.n) + " joints for an arm of " + std::to_string(n) +
                    "; every reading needs one angle per joint";
        return r;
      }
    }
    ++usable;
    const std::size_t first = blocks.size();
    Eigen::Matrix<double, 2, Eigen::Dynamic> mean_a =
        Eigen::Matrix<double, 2, Eigen::Dynamic>::Zero(2, static_cast<Eigen::Index>(p));
    Eigen::Vector2d mean_b = Eigen::Vector2d::Zero();
    for (const Reading& reading : rd) {
      double jac[3][tracker::kMaxJoints];
      kin.position_jacobian(reading.q_rad, jac);
      const tracker::Vec3 tip = kin.tip_position(reading.q_rad);
      Eigen::Matrix<double, 2, Eigen::Dynamic> a(2, static_cast<Eigen::Index>(p));
      const Eigen::Vector2d f(reading.f_n.x, reading.f_n.y);
      for (std::size_t k = 0; k < n; ++k) {
        const Eigen::Vector2d jk(jac[0][k], jac[1][k]);
        a.col(static_cast<Eigen::Index>(k)) = jk * jk.dot(f);
        lever2(static_cast<Eigen::Index>(k)) += jk.squaredNorm();
      }
      a.col(static_cast<Eigen::Index>(n)) = f;
      lever2(static_cast<Eigen::Index>(n)) += 1.0;
      const Eigen::Vector2d b(-tip.x, -tip.y);
      blocks.push_back(a);
      rhs.push_back(b);
      mean_a += a;
      mean_b += b;
      ++readings;
    }
    const double m = static_cast<double>(rd.size());
    for (std::size_t i = first; i < blocks.size(); ++i) {
      blocks[i] -= mean_a / m;
      rhs[i] -= mean_b / m;
    }
    dof += 2.0 * (m - 1.0);
  }
  r.equations = static_cast<std::size_t>(dof);
  if (usable < kMinGroups || dof < 3.0 * static_cast<double>(p)) {
    r.message = "compliance fit: " + std::to_string(usable) +
                " usable contact groups (2 or more readings whose forces differ by at least " +
                fmt(kMinForceSpread_n) + " N) giving " + std::to_string(r.equations) +
                " equations; at least " + std::to_string(kMinGroups) + " groups and " +
                std::to_string(3 * p) +
                " equations are needed: load each touch to several force levels, at several "
                "poses";
    return r;
  }
  lever2 /= static_cast<double>(readings);

  const Eigen::Index rows = static_cast<Eigen::Index>(2 * blocks.size());
  MatrixXd m_full(rows, static_cast<Eigen::Index>(p));
  VectorXd b(rows);
  for (std::size_t i = 0; i < blocks.size(); ++i) {
    m_full.middleRows(static_cast<Eigen::Index>(2 * i), 2) = blocks[i] * c_nom.asDiagonal();
    b.segment(static_cast<Eigen::Index>(2 * i), 2) = rhs[i];
  }

  // Units: each a list of parameters fitted with one common scale of their nominal compliances.
  std::vector<std::vector<std::size_t>> units;
  std::vector<std::size_t> dropped;
  const VectorXd col_norms = m_full.colwise().norm().transpose();
  const double biggest = col_norms.maxCoeff();
  for (std::size_t k = 0; k < p; ++k) {
    if (col_norms(static_cast<Eigen::Index>(k)) > kZeroColumn * biggest) {
      units.push_back({k});
    } else {
      dropped.push_back(k);
    }
  }
  Solve s;
  for (;;) {
    if (units.empty()) {
      r.message =
          "compliance fit: the readings determine no compliance at all (no joint has a "
          "lever in the table plane)";
      return r;
    }
    MatrixXd mu = MatrixXd::Zero(rows, static_cast<Eigen::Index>(units.size()));
    for (std::size_t u = 0; u < units.size(); ++u) {
      for (std::size_t k : units[u]) {
        mu.col(static_cast<Eigen::Index>(u)) += m_full.col(static_cast<Eigen::Index>(k));
      }
    }
    s = solve(mu, b, dof - static_cast<double>(units.size()));
    std::size_t worst = 0;
    double worst_rel = -1.0;
    for (std::size_t u = 0; u < units.size(); ++u) {
      const auto ui = static_cast<Eigen::Index>(u);
      const double rel = std::abs(s.x(ui)) > 0.0 ? s.sigma(ui) / std::abs(s.x(ui))
                                                 : std::numeric_limits<double>::infinity();
      if (!(rel <= worst_rel)) {
        worst_rel = rel;
        worst = u;
      }
    }
    if (worst_rel <= options.rel_sigma_max) break;
    // The direction the data determine worst: units with opposite signs in it have (nearly)
    // parallel columns, so only their sum acts; lump them if the worst one is among them.
    const auto last = static_cast<Eigen::Index>(units.size() - 1);
    const VectorXd v = s.v.col(last);
    const double vmax = v.cwiseAbs().maxCoeff();
    const auto wi = static_cast<Eigen::Index>(worst);
    std::vector<std::size_t> partners;
    if (std::abs(v(wi)) >= 0.25 * vmax) {
      for (std::size_t u = 0; u < units.size(); ++u) {
        const auto ui = static_cast<Eigen::Index>(u);
        if (u != worst && std::abs(v(ui)) >= 0.25 * vmax && v(ui) * v(wi) < 0.0) {
          partners.push_back(u);
        }
      }
    }
    if (partners.empty()) {
      for (std::size_t k : units[worst]) dropped.push_back(k);
      units.erase(units.begin() + static_cast<std::ptrdiff_t>(worst));
      continue;
    }
    std::vector<std::size_t> merged = units[worst];
    for (std::size_t u : partners) merged.insert(merged.end(), units[u].begin(), units[u].end());
    std::sort(merged.begin(), merged.end());
    std::vector<std::vector<std::size_t>> next;
    for (std::size_t u = 0; u < units.size(); ++u) {
      if (u != worst && std::find(partners.begin(), partners.end(), u) == partners.end()) {
        next.push_back(units[u]);
      }
    }
    next.push_back(merged);
    units = std::move(next);
  }

  r.condition_number = s.singular(0) / s.singular(s.singular.size() - 1);
  r.residual_rms_m = std::sqrt(s.rss / dof);

  // Plausibility before anything is reported as identified.
  for (std::size_t u = 0; u < units.size(); ++u) {
    const double x = s.x(static_cast<Eigen::Index>(u));
    std::string names;
    for (std::size_t k : units[u]) names += (names.empty() ? "" : "+") + param_name(k, p - 1);
    if (!(x > 0.0)) {
      r.message = "compliance fit: " + names + " comes out negative (compliance " + fmt(x) +
                  " x nominal): the arm would move towards the force as it grows; "
                  "check the force sensor's sign and frame and the bias";
      return r;
    }
    if (x > kMaxFactorOffNominal || x < 1.0 / kMaxFactorOffNominal) {
      r.message = "compliance fit: " + names + " comes out at " + fmt(1.0 / x) +
                  " x the nominal stiffness, more than a factor " + fmt(kMaxFactorOffNominal) +
                  " off: check the arm description, the force sensor's gain and the readings";
      return r;
    }
  }

  for (std::size_t k : dropped) r.unidentifiable.push_back(param_name(k, n));
  for (std::size_t u = 0; u < units.size(); ++u) {
    const auto ui = static_cast<Eigen::Index>(u);
    const double x = s.x(ui), sx = s.sigma(ui);
    if (units[u].size() > 1) {
      std::string names;
      double sum_nom = 0.0;
      for (std::size_t k : units[u]) {
        names += (names.empty() ? "" : "+") + param_name(k, n);
        sum_nom += c_nom(static_cast<Eigen::Index>(k)) * lever2(static_cast<Eigen::Index>(k));
        r.unidentifiable.push_back(param_name(k, n));
      }
      r.compliance_sum_names.push_back(names);
      r.compliance_sum_m_per_n.push_back(x * sum_nom);
      r.compliance_sum_sigma_m_per_n.push_back(sx * sum_nom);
      if (!options.scale_sums) continue;
      r.warnings.push_back(names +
                           ": only the sum of these compliances acts in the touched "
                           "poses; each is scaled by the sum's factor " +
                           fmt(x) + " of its nominal value");
    } else if (sx > 0.5 * options.rel_sigma_max * x) {
      r.warnings.push_back(param_name(units[u][0], n) + " is poorly determined (" +
                           fmt(100.0 * sx / x, "%.1f") + " % standard error)");
    }
    for (std::size_t k : units[u]) {
      const double k_nom = 1.0 / c_nom(static_cast<Eigen::Index>(k));
      if (k == n) {
        r.probe_stiffness_n_per_m = k_nom / x;
        r.probe_stiffness_sigma = k_nom * sx / (x * x);
      } else {
        r.stiffness_nm_per_rad[k] = k_nom / x;
        r.stiffness_sigma[k] = k_nom * sx / (x * x);
      }
    }
  }
  std::sort(r.unidentifiable.begin(), r.unidentifiable.end());
  r.ok = true;
  return r;
}

}  // namespace contourd::calib
