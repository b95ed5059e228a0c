// Compliance identification: linear least squares in the compliances (1/k of each joint and of
// the probe) from loaded touches.
//
// Model. The encoders read the motor side; the link turns further by K^-1 J^T F and the probe
// bends by F / k_probe, so at a contact the tip centre sits at FK(q) + C(q) F with
// C(q) = sum_k c_k J_k J_k^T + c_p I (x-y rows of the Jacobian). Within one group (one contact,
// several loads) the wall holds that point along its normal n (along the wall the tip may slip
// once friction gives way), so n . (FK(q_i) + C(q_i) F_i) = n . P_g for every reading i.
// Removing the group mean eliminates the unknown P_g and leaves equations linear in the
// compliances c; the kinematic errors cancel to first order in these differences.
//
// Identifiability. The unknowns are the compliances as multiples of their nominal values, each
// with a prior about 1 of options.prior_rel (a cell's typical stiffness deviation), and the fit
// is the maximum a posteriori one: the data move what they determine, and a combination they
// do not determine (joints whose levers are nearly parallel in every touched pose) stays near
// nominal instead of taking large cancelling values. The touches' noise is estimated from the
// residuals of the unregularised fit. A compliance whose posterior standard error exceeds
// rel_sigma_max of its value is not determined by the data and is named unidentifiable; those of
// them whose posteriors are strongly anti-correlated only act as a sum, which is reported (with
// its error) as the Cartesian compliance they add at the readings' mean lever. A joint whose
// column is zero (no lever in the plane) is dropped at once and keeps its nominal value.

#include "contourd/calib/compliance_fit.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <string>
#include <vector>

#include "contourd/fit/outline.hpp"
#include "contourd/tracker/kinematics.hpp"
#include "number_text.hpp"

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
/// Posterior correlation below this between two undetermined compliances: they act as a sum.
constexpr double kSumCorrelation = -0.5;
/// A column this much smaller than the largest does not act on the data.
constexpr double kZeroColumn = 1e-9;
/// Rounds of compliances and stick-slip split of the wall's force in z.
constexpr int kFrictionRounds = 3;
/// The friction coefficient is this quantile of the readings' tangential-to-normal force ratio.
constexpr double kTiltQuantile = 0.9;

/// The group's wall normal (given, else its mean force's direction); zero if it has none.
Eigen::Vector2d group_normal(const ContactGroup& g) {
  Eigen::Vector2d normal(g.normal.x, g.normal.y);
  if (!(normal.norm() > 0.5)) {
    normal.setZero();
    for (const Reading& reading : g.readings)
      normal += Eigen::Vector2d(reading.f_n.x, reading.f_n.y);
  }
  if (normal.norm() > 0.0) normal.normalize();
  return normal;
}

/// The vertical force the wall's friction puts on the tip at a loaded reading. Loading the
/// tip against the wall bends the pitch joints, which would move it up or down the wall; the
/// wall holds it there (stuck: the force that keeps it at its height) up to mu times the normal
/// force, past which it slides (that force, against the motion). c_now: compliances.
double z_friction_n(const double (&jac)[3][tracker::kMaxJoints], std::size_t n,
                    const VectorXd& c_now, const Eigen::Vector2d& f, const Eigen::Vector2d& normal,
                    double mu) {
  double czf = 0.0, czz = 0.0;
  for (std::size_t k = 0; k < n; ++k) {
    const double c = c_now(static_cast<Eigen::Index>(k));
    czf += c * jac[2][k] * (jac[0][k] * f.x() + jac[1][k] * f.y());
    czz += c * jac[2][k] * jac[2][k];
  }
  if (!(czz > 0.0) || !(mu > 0.0)) return 0.0;
  const double limit = mu * std::max(normal.dot(f), 0.0);
  return std::clamp(-czf / czz, -limit, limit);
}

std::string param_name(std::size_t k, std::size_t n) {
  return k == n ? std::string("probe_stiffness") : "stiffness_j" + std::to_string(k + 1);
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

void set_contact_normals(const ArmSpec& arm, std::span<const std::vector<Vec2>> solids_m,
                         std::span<ContactGroup> groups) {
  const tracker::Kinematics kin(arm);
  std::vector<fit::Outline> outlines;
  outlines.reserve(solids_m.size());
  for (const auto& s : solids_m) outlines.emplace_back(s);
  for (ContactGroup& g : groups) {
    if (g.readings.empty() || g.solid >= outlines.size()) continue;
    Vec2 mean;
    for (const Reading& r : g.readings)
      mean += (kin.tip_position(r.q_rad).xy() + kin.deflection_xy(r.q_rad, r.f_n)) *
              (1.0 / static_cast<double>(g.readings.size()));
    g.normal = outlines[g.solid].closest(mean).normal_out;
  }
}

void set_z_friction_offsets(const ArmSpec& arm, double mu, std::span<ContactGroup> groups) {
  const tracker::Kinematics kin(arm);
  const std::size_t n = arm.joints.size();
  VectorXd c(static_cast<Eigen::Index>(n));
  for (std::size_t k = 0; k < n; ++k)
    c(static_cast<Eigen::Index>(k)) = 1.0 / arm.joints[k].stiffness_nm_per_rad;
  for (ContactGroup& g : groups) {
    const Eigen::Vector2d normal = group_normal(g);
    for (Reading& r : g.readings) {
      r.offset_m = {};
      if (r.q_rad.n != n || !(normal.norm() > 0.0)) continue;
      double jac[3][tracker::kMaxJoints];
      kin.position_jacobian(r.q_rad, jac);
      const double fz = z_friction_n(jac, n, c, Eigen::Vector2d(r.f_n.x, r.f_n.y), normal, mu);
      for (std::size_t k = 0; k < n; ++k) {
        const double t = c(static_cast<Eigen::Index>(k)) * jac[2][k] * fz;
        r.offset_m += Vec2{jac[0][k] * t, jac[1][k] * t};
      }
    }
  }
}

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

  // Validate and pick the usable groups first (the rows are built per friction coefficient).
  std::vector<std::size_t> use;
  std::size_t readings = 0;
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
    if (!(group_normal(groups[g]).norm() > 0.0)) continue;
    use.push_back(g);
    readings += rd.size();
    dof += static_cast<double>(rd.size()) - 1.0;
  }
  const std::size_t usable = use.size();
  VectorXd lever2 = VectorXd::Zero(static_cast<Eigen::Index>(p));  // mean |J_k,xy|^2
  // Rows: the normal component of every reading of every usable group, minus the group's mean,
  // given the wall's friction coefficient in z and the compliances it is shared out by.
  std::vector<Eigen::RowVectorXd> blocks;
  std::vector<double> rhs;
  const auto build = [&](double mu, const VectorXd& c_now) {
    blocks.clear();
    rhs.clear();
    lever2.setZero();
    for (std::size_t g : use) {
      const auto& rd = groups[g].readings;
      const std::size_t first = blocks.size();
      const Eigen::Vector2d normal = group_normal(groups[g]);
      Eigen::RowVectorXd mean_a = Eigen::RowVectorXd::Zero(static_cast<Eigen::Index>(p));
      double mean_b = 0.0;
      for (const Reading& reading : rd) {
        double jac[3][tracker::kMaxJoints];
        kin.position_jacobian(reading.q_rad, jac);
        const tracker::Vec3 tip = kin.tip_position(reading.q_rad);
        const Eigen::Vector2d f(reading.f_n.x, reading.f_n.y);
        const double fz = z_friction_n(jac, n, c_now, f, normal, mu);
        Eigen::RowVectorXd a(static_cast<Eigen::Index>(p));
        for (std::size_t k = 0; k < n; ++k) {
          const Eigen::Vector2d jk(jac[0][k], jac[1][k]);
          a(static_cast<Eigen::Index>(k)) = normal.dot(jk) * (jk.dot(f) + jac[2][k] * fz);
          lever2(static_cast<Eigen::Index>(k)) += jk.squaredNorm();
        }
        a(static_cast<Eigen::Index>(n)) = normal.dot(f);
        lever2(static_cast<Eigen::Index>(n)) += 1.0;
        const double b = -normal.dot(Eigen::Vector2d(tip.x, tip.y));
        blocks.push_back(a);
        rhs.push_back(b);
        mean_a += a;
        mean_b += b;
      }
      const double m = static_cast<double>(rd.size());
      for (std::size_t i = first; i < blocks.size(); ++i) {
        blocks[i] -= mean_a / m;
        rhs[i] -= mean_b / m;
      }
    }
  };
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
  const auto rows = static_cast<Eigen::Index>(readings);
  MatrixXd m_full(rows, static_cast<Eigen::Index>(p));
  VectorXd b(rows);
  const auto assemble = [&](double mu, const VectorXd& c_now) {
    build(mu, c_now);
    for (std::size_t i = 0; i < blocks.size(); ++i) {
      m_full.row(static_cast<Eigen::Index>(i)) = blocks[i] * c_nom.asDiagonal();
      b(static_cast<Eigen::Index>(i)) = rhs[i];
    }
  };
  // The wall's friction coefficient, for its force in z that the sensor does not see: where
  // the tip slides along the wall (an oblique touch bends the arm sideways more than friction
  // holds), the force's tangential part is mu times its normal part, so the coefficient is
  // what the most tilted readings show (a high quantile of the ratio, at the larger loads).
  // Only with the walls' normals given: the force's own direction says nothing of its tilt.
  double best_mu = 0.0;
  if (options.z_friction) {
    std::vector<double> ratio;
    for (std::size_t g : use) {
      const ContactGroup& grp = groups[g];
      if (!(Eigen::Vector2d(grp.normal.x, grp.normal.y).norm() > 0.5)) continue;
      const Eigen::Vector2d normal = group_normal(grp);
      double f_max = 0.0;
      for (const Reading& reading : grp.readings)
        f_max = std::max(f_max, normal.dot(Eigen::Vector2d(reading.f_n.x, reading.f_n.y)));
      for (const Reading& reading : grp.readings) {
        const Eigen::Vector2d f(reading.f_n.x, reading.f_n.y);
        const double fn = normal.dot(f);
        if (!(fn > 0.5 * f_max) || !(fn > 0.0)) continue;
        ratio.push_back(std::abs(f.x() * normal.y() - f.y() * normal.x()) / fn);
      }
    }
    if (!ratio.empty()) {
      std::sort(ratio.begin(), ratio.end());
      best_mu =
          ratio[static_cast<std::size_t>(kTiltQuantile * static_cast<double>(ratio.size() - 1))];
    }
  }
  // The vertical force is shared out by the compliances (stuck: the force that keeps the tip
  // at its height), so the rows are rebuilt from the compliances they give, a few rounds from
  // nominal.
  VectorXd c_now = c_nom;
  for (int round = 0; round < kFrictionRounds && best_mu > 0.0; ++round) {
    assemble(best_mu, c_now);
    // Under the prior (what the data do not determine stays near nominal), the noise from the
    // unregularised fit.
    const Solve ls = solve(m_full, b, 1.0);
    const double s2_now = std::max(ls.rss / std::max(dof - static_cast<double>(p), 1.0), 1e-30);
    const double pv_now = options.prior_rel * options.prior_rel;
    MatrixXd info_now = m_full.transpose() * m_full / s2_now;
    info_now.diagonal().array() += 1.0 / pv_now;
    const VectorXd x_now = info_now.ldlt().solve(m_full.transpose() * b / s2_now +
                                                 VectorXd::Constant(m_full.cols(), 1.0 / pv_now));
    for (Eigen::Index k = 0; k < c_now.size(); ++k) {
      const double scale = std::isfinite(x_now(k)) ? x_now(k) : 1.0;
      c_now(k) = c_nom(k) * std::clamp(scale, 1.0 / kMaxFactorOffNominal, kMaxFactorOffNominal);
    }
  }
  assemble(best_mu, c_now);
  r.z_friction_mu = best_mu;
  lever2 /= static_cast<double>(readings);

  std::vector<std::size_t> fitted, dropped;
  const VectorXd col_norms = m_full.colwise().norm().transpose();
  const double biggest = col_norms.maxCoeff();
  for (std::size_t k = 0; k < p; ++k) {
    (col_norms(static_cast<Eigen::Index>(k)) > kZeroColumn * biggest ? fitted : dropped)
        .push_back(k);
  }
  if (fitted.empty()) {
    r.message =
        "compliance fit: the readings determine no compliance at all (no joint has a lever in "
        "the table plane)";
    return r;
  }
  const auto nf = static_cast<Eigen::Index>(fitted.size());
  MatrixXd mf(rows, nf);
  for (Eigen::Index u = 0; u < nf; ++u)
    mf.col(u) = m_full.col(static_cast<Eigen::Index>(fitted[u]));

  // Noise from the unregularised fit's residuals (over the rank it resolves).
  const Solve ls = solve(mf, b, 1.0);
  Eigen::Index rank = 0;
  for (Eigen::Index j = 0; j < ls.singular.size(); ++j)
    rank += ls.singular(j) > 1e-9 * ls.singular(0);
  const double s2 = std::max(ls.rss / std::max(dof - static_cast<double>(rank), 1.0), 1e-30);
  r.condition_number = ls.singular(0) / ls.singular(ls.singular.size() - 1);

  // MAP: (M^T M / s2 + I / prior^2) x = M^T b / s2 + 1 / prior^2.
  const double pv = options.prior_rel * options.prior_rel;
  MatrixXd info = mf.transpose() * mf / s2;
  info.diagonal().array() += 1.0 / pv;
  const VectorXd rhs_map = mf.transpose() * b / s2 + VectorXd::Constant(nf, 1.0 / pv);
  const Eigen::LDLT<MatrixXd> ldlt(info);
  const VectorXd x = ldlt.solve(rhs_map);
  const MatrixXd cov = ldlt.solve(MatrixXd::Identity(nf, nf));
  std::vector<bool> determined(static_cast<std::size_t>(nf));
  for (Eigen::Index u = 0; u < nf; ++u) {
    determined[static_cast<std::size_t>(u)] =
        std::sqrt(cov(u, u)) <= options.rel_sigma_max * std::abs(x(u));
  }
  // Sums: undetermined compliances linked by strongly anti-correlated posteriors.
  std::vector<std::vector<Eigen::Index>> sums;
  {
    std::vector<bool> grouped(static_cast<std::size_t>(nf), false);
    for (Eigen::Index u = 0; u < nf; ++u) {
      if (determined[static_cast<std::size_t>(u)] || grouped[static_cast<std::size_t>(u)]) continue;
      std::vector<Eigen::Index> members{u};
      for (std::size_t i = 0; i < members.size(); ++i) {
        const Eigen::Index a = members[i];
        for (Eigen::Index v = 0; v < nf; ++v) {
          const auto vv = static_cast<std::size_t>(v);
          if (determined[vv] || grouped[vv] || v == u ||
              std::find(members.begin(), members.end(), v) != members.end())
            continue;
          if (cov(a, v) / std::sqrt(cov(a, a) * cov(v, v)) < kSumCorrelation) members.push_back(v);
        }
      }
      for (Eigen::Index m : members) grouped[static_cast<std::size_t>(m)] = true;
      if (members.size() < 2) continue;
      std::sort(members.begin(), members.end());
      sums.push_back(members);
    }
  }
  // Without scale_sums an undetermined compliance keeps its nominal value, the members of a sum
  // share one scale of their nominal values (what the data determine of them: their joint
  // action), and the determined are fitted again given that (the same prior), so the model
  // applied is consistent with the data.
  VectorXd xf = x;
  if (!options.scale_sums) {
    std::vector<std::vector<Eigen::Index>> units;  // one column each: a single or a sum
    VectorXd b_d = b;
    std::vector<bool> in_sum(static_cast<std::size_t>(nf), false);
    for (const auto& members : sums) {
      units.push_back(members);
      for (Eigen::Index m : members) in_sum[static_cast<std::size_t>(m)] = true;
    }
    for (Eigen::Index u = 0; u < nf; ++u) {
      if (determined[static_cast<std::size_t>(u)]) {
        units.push_back({u});
      } else if (!in_sum[static_cast<std::size_t>(u)]) {
        xf(u) = 1.0;
        b_d -= mf.col(u);
      }
    }
    if (!units.empty()) {
      const auto nd = static_cast<Eigen::Index>(units.size());
      MatrixXd md = MatrixXd::Zero(rows, nd);
      for (Eigen::Index c = 0; c < nd; ++c)
        for (Eigen::Index m : units[static_cast<std::size_t>(c)]) md.col(c) += mf.col(m);
      MatrixXd info_d = md.transpose() * md / s2;
      info_d.diagonal().array() += 1.0 / pv;
      const VectorXd xd =
          info_d.ldlt().solve(md.transpose() * b_d / s2 + VectorXd::Constant(nd, 1.0 / pv));
      for (Eigen::Index c = 0; c < nd; ++c)
        for (Eigen::Index m : units[static_cast<std::size_t>(c)]) xf(m) = xd(c);
    }
  }
  r.residual_rms_m = std::sqrt((b - mf * xf).squaredNorm() / dof);

  // Plausibility of what is applied, before anything is reported as identified.
  for (Eigen::Index u = 0; u < nf; ++u) {
    const std::string name = param_name(fitted[static_cast<std::size_t>(u)], n);
    if (!(xf(u) > 0.0)) {
      r.message = "compliance fit: " + name + " comes out negative (compliance " + fmt(xf(u)) +
                  " x nominal): the arm would move towards the force as it grows; "
                  "check the force sensor's sign and frame and the bias";
      return r;
    }
    if (xf(u) > kMaxFactorOffNominal || xf(u) < 1.0 / kMaxFactorOffNominal) {
      r.message = "compliance fit: " + name + " comes out at " + fmt(1.0 / xf(u)) +
                  " x the nominal stiffness, more than a factor " + fmt(kMaxFactorOffNominal) +
                  " off: check the arm description, the force sensor's gain and the readings";
      return r;
    }
  }

  for (std::size_t k : dropped) r.unidentifiable.push_back(param_name(k, n));
  for (Eigen::Index u = 0; u < nf; ++u) {
    const auto uu = static_cast<std::size_t>(u);
    const double sx = std::sqrt(cov(u, u));
    if (!determined[uu]) {
      r.unidentifiable.push_back(param_name(fitted[uu], n));
    } else if (sx > 0.5 * options.rel_sigma_max * xf(u)) {
      r.warnings.push_back(param_name(fitted[uu], n) + " is poorly determined (" +
                           fmt(100.0 * sx / xf(u), "%.1f") + " % standard error)");
    }
    const std::size_t k = fitted[uu];
    const double k_nom = 1.0 / c_nom(static_cast<Eigen::Index>(k));
    const double value = k_nom / xf(u), sigma = k_nom * sx / (xf(u) * xf(u));
    if (k == n) {
      r.probe_stiffness_n_per_m = value;
      r.probe_stiffness_sigma = sigma;
    } else {
      r.stiffness_nm_per_rad[k] = value;
      r.stiffness_sigma[k] = sigma;
    }
  }
  for (const auto& members : sums) {
    VectorXd w = VectorXd::Zero(nf);
    std::string names;
    for (Eigen::Index m : members) {
      const std::size_t k = fitted[static_cast<std::size_t>(m)];
      w(m) = c_nom(static_cast<Eigen::Index>(k)) * lever2(static_cast<Eigen::Index>(k));
      names += (names.empty() ? "" : "+") + param_name(k, n);
    }
    const double sum = w.dot(x), sum_sigma = std::sqrt(w.dot(cov * w));
    r.compliance_sum_names.push_back(names);
    r.compliance_sum_m_per_n.push_back(sum);
    r.compliance_sum_sigma_m_per_n.push_back(sum_sigma);
    r.warnings.push_back(names + ": only the sum of these compliances is determined (" +
                         fmt(100.0 * sum_sigma / sum, "%.1f") + " % standard error)" +
                         (options.scale_sums
                              ? "; each keeps its estimate under the prior"
                              : "; they share one scale of their nominal values, fitted"));
  }
  std::sort(r.unidentifiable.begin(), r.unidentifiable.end());
  r.ok = true;
  return r;
}

}  // namespace contourd::calib
