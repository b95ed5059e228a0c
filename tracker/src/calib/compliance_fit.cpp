#include "contourd/calib/compliance_fit.hpp"

namespace contourd::calib {

ComplianceResult fit_compliance(const ArmSpec& nominal, std::span<const ContactGroup> groups,
                                const ComplianceOptions& options) {
  (void)nominal;
  (void)groups;
  (void)options;
  ComplianceResult r;
  r.message = "not built yet";
  return r;
}

}  // namespace contourd::calib
