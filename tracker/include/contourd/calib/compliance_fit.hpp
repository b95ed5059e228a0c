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
  /// Joints whose compliances only act as a sum (reported in compliance_sum_*) are each scaled
  /// by the sum's factor, so C(q) matches the data; false keeps them nominal. Either way they
  /// are named unidentifiable.
  bool scale_sums = true;
};

struct ComplianceResult {
  bool ok = false;
  std::string message;  ///< when refused: why (negative, wildly off, too few readings)
  /// Per joint, base first; nominal where unidentifiable, except the members of a sum with
  /// scale_sums, which carry the sum's factor (and its error as their sigma).
  std::vector<double> stiffness_nm_per_rad, stiffness_sigma;
  double probe_stiffness_n_per_m = 0, probe_stiffness_sigma = 0;
  std::vector<std::string> unidentifiable, warnings;
  /// Sums of compliances the data determine where the single ones are not (joints whose levers
  /// are parallel in every touched pose), as the Cartesian compliance they add at the mean
  /// lever of the readings, with their names ("stiffness_j2+stiffness_j4").
  std::vector<double> compliance_sum_m_per_n;
  std::vector<std::string> compliance_sum_names;
  double condition_number = 0, residual_rms_m = 0;
  std::size_t equations = 0;
  /// Standard error of each compliance_sum_m_per_n.
  std::vector<double> compliance_sum_sigma_m_per_n;
};

/// Linear least squares in the compliances from FK(q_i) - FK(q_j) = -(C(q_i)F_i - C(q_j)F_j)
/// within each group (kinematic errors cancel in the differences).
ComplianceResult fit_compliance(const ArmSpec& nominal, std::span<const ContactGroup> groups,
                                const ComplianceOptions& options = {});

/// `arm` with the identified stiffnesses (joints and probe) of an ok result.
ArmSpec with_compliance(const ArmSpec& arm, const ComplianceResult& c);

}  // namespace contourd::calib
