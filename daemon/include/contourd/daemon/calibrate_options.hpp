#pragma once
/// @file
/// Calibrate's options: the touch plan's, the loading levels, the touch speed, the bias
/// re-measurement and the refusal limits, set by name from the request's params (API units, as
/// the names say: mm, mm/s, N, s) over the defaults.

#include <map>
#include <optional>
#include <string>
#include <vector>

#include "contour/v1/api.pb.h"
#include "contourd/calib/plan.hpp"
#include "contourd/daemon/api_convert.hpp"
#include "contourd/tracker/params.hpp"

namespace contourd::daemon {

struct CalibrateSetup {
  calib::PlanOptions plan;
  /// Each touch is loaded to these forces in turn (force_levels evenly from force_min_n to
  /// force_max_n), N.
  std::vector<double> force_levels_n;
  double touch_speed_m_s = 0.005;
  double rebias_s = 0.2;  ///< after each touch's back-off the bias is measured this long
  /// Artefact mismatch: the kinematic fit's residual RMS after calibration above this.
  double residual_max_m = 0.05e-3;
  double condition_max = 1e6;  ///< the kinematic fit is meaningless above this
  /// A stiffness identified outside nominal / this .. nominal * this is refused as wildly off.
  double stiffness_ratio_max = 3.0;
  /// A joint whose stiffness sigma / value is above this is unidentifiable (kept nominal).
  double rel_sigma_max = 0.05;
};

/// The defaults by name, in the names' units (what GetConfig lists as calibrate_params).
std::map<std::string, double> calibrate_defaults();

/// Converts and validates a Calibrate's params over the defaults; the force levels must lie in
/// the trace's force range (above f_contact_min_n, below f_jam_n of `trace`).
/// @return the first problem found (field "calibrate.params.<name>" and the range), or nullopt
/// with `out` filled.
/// The touch speed is at most [safety] speed_max_m_s, the highest level f_contact_max_n.
std::optional<RequestError> to_calibrate_setup(const contour::v1::Calibrate& m,
                                               const tracker::TrackerParams& trace,
                                               CalibrateSetup& out,
                                               const SafetyConfig& safety = {});

}  // namespace contourd::daemon
