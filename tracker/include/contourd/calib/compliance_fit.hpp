#pragma once
/// @file
/// Identification of the joint and probe stiffnesses from loaded touches: at a fixed contact
/// point FK(q) + C(q) F is constant, so within a group the change of FK against F gives C(q).

#include <span>
#include <string>
#include <vector>

#include "contourd/calib/readings.hpp"

namespace contourd::calib {

struct ComplianceOptions {
  /// A compliance whose standard error exceeds this fraction of its value is not determined
  /// by the data: it is named unidentifiable and keeps its nominal value.
  double rel_sigma_max = 0.1;
  /// Undetermined compliances take their estimate under the prior (what the data say of them,
  /// shrunk towards nominal); false keeps them nominal and fits the determined ones given that.
  /// Either way they are named unidentifiable.
  bool scale_sums = false;
  /// Prior standard deviation of each compliance, as a fraction of its nominal value (a cell's
  /// typical stiffness deviation): what the data do not determine stays near nominal.
  double prior_rel = 0.25;
  /// Model the wall's friction in z: loading the tip bends the pitch joints, which would move it
  /// along the wall vertically; friction holds it (stuck) or slides at mu times the normal
  /// force, and the force sensor does not see that vertical force. The coefficient is read off
  /// the tilt of the forces against the groups' given normals (where the tip slid along the
  /// wall); groups without normals, or false here: no vertical force.
  bool z_friction = true;
};

struct ComplianceResult {
  bool ok = false;
  std::string message;  ///< when refused: why (negative, wildly off, too few readings)
  /// Per joint, base first: the estimate under the prior; nominal for a joint with no lever in
  /// the plane and, without scale_sums, for the undetermined ones; sigma: posterior standard error.
  std::vector<double> stiffness_nm_per_rad, stiffness_sigma;
  double probe_stiffness_n_per_m = 0, probe_stiffness_sigma = 0;
  std::vector<std::string> unidentifiable, warnings;
  /// Sums of compliances the data determine better than the single ones (joints whose levers
  /// are nearly parallel in every touched pose: anti-correlated posteriors), as the Cartesian
  /// compliance they add at the mean lever of the readings, with their names
  /// ("stiffness_j2+stiffness_j4").
  std::vector<double> compliance_sum_m_per_n;
  std::vector<std::string> compliance_sum_names;
  double condition_number = 0, residual_rms_m = 0;
  std::size_t equations = 0;
  /// The wall's friction coefficient in z the fit found (0 without options.z_friction).
  double z_friction_mu = 0;
  /// Standard error of each compliance_sum_m_per_n.
  std::vector<double> compliance_sum_sigma_m_per_n;
};

/// Linear least squares in the compliances from FK(q_i) - FK(q_j) = -(C(q_i)F_i - C(q_j)F_j)
/// within each group (kinematic errors cancel in the differences).
ComplianceResult fit_compliance(const ArmSpec& nominal, std::span<const ContactGroup> groups,
                                const ComplianceOptions& options = {});

/// Sets each group's `normal` to the outward normal of its solid's outline (table frame) at the
/// point nearest to the group's mean tip centre at rest under `arm` (FK + C F). Along the wall
/// the tip slips once friction gives way, so only the component along this normal is held; the
/// force's own direction is tilted by that friction (up to atan(mu) off the normal).
void set_contact_normals(const ArmSpec& arm, std::span<const std::vector<Vec2>> solids_m,
                         std::span<ContactGroup> groups);

/// Sets every reading's `offset_m` to what the wall's vertical friction force (mu: a
/// ComplianceResult's z_friction_mu) bends `arm` (with the identified compliances) by in the
/// table plane, for the kinematic fit's rest points. Needs the groups' normals.
void set_z_friction_offsets(const ArmSpec& arm, double mu, std::span<ContactGroup> groups);

/// `arm` with the identified stiffnesses (joints and probe) of an ok result.
ArmSpec with_compliance(const ArmSpec& arm, const ComplianceResult& c);

}  // namespace contourd::calib
