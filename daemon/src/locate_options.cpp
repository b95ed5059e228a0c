#include "contourd/daemon/locate_options.hpp"

#include <fmt/format.h>

#include <cmath>
#include <numbers>

#include "option_range.hpp"

namespace contourd::daemon {
namespace {

namespace v1 = contour::v1;
constexpr double kRadPerDeg = std::numbers::pi / 180.0;

/// One option: its name (API units), the factor to SI, the accepted range (API units) and
/// where it goes.
struct Option {
  const char* name;
  double to_si;
  double min, max;  ///< min exclusive unless `min_inclusive`
  bool min_inclusive;
  bool integral;
  double LocateSetup::*setup = nullptr;
  double fit::LocateOptions::*plan = nullptr;
};

constexpr Option kOptions[] = {
    {"touches_max", 1.0, 3, 50, true, true, nullptr, nullptr},
    {"sigma_xy_max_mm", 1e-3, 0, 10, false, false, nullptr, &fit::LocateOptions::sigma_xy_max_m},
    {"sigma_theta_max_deg", kRadPerDeg, 0, 10, false, false, nullptr,
     &fit::LocateOptions::sigma_theta_max_rad},
    {"min_gain", 1.0, 0, 1, true, false, nullptr, &fit::LocateOptions::min_gain},
    {"residual_max_mm", 1e-3, 0, 50, false, false, nullptr, &fit::LocateOptions::residual_max_m},
    {"standoff_mm", 1e-3, 0, 100, false, false, nullptr, &fit::LocateOptions::standoff_m},
    {"search_mm", 1e-3, 0, 200, false, false, nullptr, &fit::LocateOptions::search_m},
    {"near_sigma_xy_mm", 1e-3, 0, 500, false, false, nullptr, &fit::LocateOptions::near_sigma_xy_m},
    {"near_sigma_theta_deg", kRadPerDeg, 0, 180, false, false, nullptr,
     &fit::LocateOptions::near_sigma_theta_rad},
    {"measurement_sigma_mm", 1e-3, 0, 5, false, false, nullptr,
     &fit::LocateOptions::measurement_sigma_m},
    {"touch_speed_mm_s", 1e-3, 0, 50, false, false, &LocateSetup::touch_speed_m_s, nullptr},
};

std::string known_names() {
  std::string out;
  for (const auto& o : kOptions) out += (out.empty() ? "" : ", ") + std::string(o.name);
  return out;
}

LocateSetup defaults(double tip_radius_m) {
  LocateSetup s;
  s.options.tip_radius_m = tip_radius_m;
  return s;
}

}  // namespace

std::map<std::string, double> locate_defaults(double tip_radius_m) {
  const LocateSetup s = defaults(tip_radius_m);
  std::map<std::string, double> out;
  for (const auto& o : kOptions) {
    if (o.plan != nullptr)
      out[o.name] = s.options.*o.plan / o.to_si;
    else if (o.setup != nullptr)
      out[o.name] = s.*o.setup / o.to_si;
    else
      out[o.name] = s.options.touches_max;
  }
  return out;
}

std::optional<RequestError> to_locate_setup(const v1::LocatePart& m, double tip_radius_m,
                                            LocateSetup& out, const SafetyConfig& safety) {
  out = defaults(tip_radius_m);
  for (const auto& [name, value] : m.params()) {
    const Option* opt = nullptr;
    for (const auto& o : kOptions)
      if (name == o.name) opt = &o;
    const std::string field = "locate_part.params." + name;
    if (opt == nullptr)
      return RequestError{
          v1::Error::INVALID_ARGUMENT, field,
          fmt::format("unknown locate option '{}'; known: {}", name, known_names())};
    std::string issue = detail::option_range_issue(
        name, {opt->min, opt->max, opt->min_inclusive, opt->integral}, value);
    if (!issue.empty()) return RequestError{v1::Error::INVALID_ARGUMENT, field, std::move(issue)};
    if (opt->plan != nullptr)
      out.options.*opt->plan = value * opt->to_si;
    else if (opt->setup != nullptr)
      out.*opt->setup = value * opt->to_si;
    else
      out.options.touches_max = static_cast<int>(value);
  }
  if (m.touches_max() != 0) {
    if (m.touches_max() < 3 || m.touches_max() > 50)
      return RequestError{v1::Error::INVALID_ARGUMENT, "locate_part.touches_max",
                          fmt::format("touches_max must be 3 .. 50 (0: the default {}), got {}",
                                      fit::LocateOptions{}.touches_max, m.touches_max())};
    out.options.touches_max = static_cast<int>(m.touches_max());
  }
  const double near[] = {m.has_near_x_mm() ? m.near_x_mm() : 0.0,
                         m.has_near_y_mm() ? m.near_y_mm() : 0.0,
                         m.has_near_theta_deg() ? m.near_theta_deg() : 0.0};
  const char* near_names[] = {"near_x_mm", "near_y_mm", "near_theta_deg"};
  const double near_max[] = {1000.0, 1000.0, 360.0};
  for (int i = 0; i < 3; ++i)
    if (!std::isfinite(near[i]) || std::abs(near[i]) > near_max[i])
      return RequestError{v1::Error::INVALID_ARGUMENT, std::string("locate_part.") + near_names[i],
                          fmt::format("{} must be finite and at most {:g} in size, got {:g}",
                                      near_names[i], near_max[i], near[i])};
  out.options.near = {near[0] * 1e-3, near[1] * 1e-3, near[2] * kRadPerDeg};
  if (std::string msg = beyond_limit("touch_speed_mm_s", out.touch_speed_m_s * 1e3, "mm/s",
                                     "speed_max_m_s (in mm/s)", safety.speed_max_m_s * 1e3);
      !msg.empty())
    return RequestError{v1::Error::INVALID_ARGUMENT, "locate_part.params.touch_speed_mm_s",
                        std::move(msg)};
  if (m.has_near_x_mm() || m.has_near_y_mm()) {
    if (std::string msg =
            outside_box("near pose", out.options.near.x_m, out.options.near.y_m, safety);
        !msg.empty())
      return RequestError{v1::Error::INVALID_ARGUMENT, "locate_part.near_x_mm", std::move(msg)};
  }
  return std::nullopt;
}

}  // namespace contourd::daemon
