#include "contourd/daemon/calibrate_options.hpp"

#include <fmt/format.h>

#include <cmath>

#include "option_range.hpp"

namespace contourd::daemon {
namespace {

namespace v1 = contour::v1;

/// The loading levels are made from these three; kept apart from CalibrateSetup so that a
/// request may set any of them.
struct Levels {
  double count = 4, min_n = 1.0, max_n = 5.0;
};

/// One option: its name (API units), the factor to SI, the accepted range (API units, min
/// exclusive unless `min_inclusive`) and where it goes (one of the three).
struct Option {
  const char* name;
  double to_si;
  double min, max;
  bool min_inclusive;
  bool integral;
  double CalibrateSetup::*setup = nullptr;
  double calib::PlanOptions::*plan = nullptr;
  double Levels::*levels = nullptr;
};

constexpr Option kOptions[] = {
    {"directions_per_solid", 1.0, 3, 36, true, true},
    {"points_per_edge", 1.0, 1, 20, true, true},
    {"force_levels", 1.0, 2, 6, true, true, nullptr, nullptr, &Levels::count},
    {"force_min_n", 1.0, 0, 20, false, false, nullptr, nullptr, &Levels::min_n},
    {"force_max_n", 1.0, 0, 20, false, false, nullptr, nullptr, &Levels::max_n},
    {"standoff_mm", 1e-3, 1, 30, true, false, nullptr, &calib::PlanOptions::standoff_m},
    {"overtravel_mm", 1e-3, 0.5, 30, true, false, nullptr, &calib::PlanOptions::overtravel_m},
    {"edge_min_mm", 1e-3, 5, 500, true, false, nullptr, &calib::PlanOptions::edge_min_m},
    {"touch_speed_mm_s", 1e-3, 0, 50, false, false, &CalibrateSetup::touch_speed_m_s},
    {"rebias_s", 1.0, 0, 10, true, false, &CalibrateSetup::rebias_s},
    {"residual_max_mm", 1e-3, 0, 10, false, false, &CalibrateSetup::residual_max_m},
    {"condition_max", 1.0, 1, 1e15, false, false, &CalibrateSetup::condition_max},
    {"stiffness_ratio_max", 1.0, 1, 100, false, false, &CalibrateSetup::stiffness_ratio_max},
    {"rel_sigma_max", 1.0, 0, 10, false, false, &CalibrateSetup::rel_sigma_max},
};

std::string known_names() {
  std::string out;
  for (const auto& o : kOptions) out += (out.empty() ? "" : ", ") + std::string(o.name);
  return out;
}

double get(const Option& o, const CalibrateSetup& s, const Levels& l) {
  if (o.setup != nullptr) return s.*o.setup / o.to_si;
  if (o.plan != nullptr) return s.plan.*o.plan / o.to_si;
  if (o.levels != nullptr) return l.*o.levels;
  if (std::string_view(o.name) == "directions_per_solid")
    return static_cast<double>(s.plan.directions_per_solid);
  return static_cast<double>(s.plan.points_per_edge);
}

void set(const Option& o, double v, CalibrateSetup& s, Levels& l) {
  if (o.setup != nullptr)
    s.*o.setup = v * o.to_si;
  else if (o.plan != nullptr)
    s.plan.*o.plan = v * o.to_si;
  else if (o.levels != nullptr)
    l.*o.levels = v;
  else if (std::string_view(o.name) == "directions_per_solid")
    s.plan.directions_per_solid = static_cast<std::size_t>(v);
  else
    s.plan.points_per_edge = static_cast<std::size_t>(v);
}

}  // namespace

std::map<std::string, double> calibrate_defaults() {
  const CalibrateSetup s;
  const Levels l;
  std::map<std::string, double> out;
  for (const auto& o : kOptions) out[o.name] = get(o, s, l);
  return out;
}

std::optional<RequestError> to_calibrate_setup(const v1::Calibrate& m,
                                               const tracker::TrackerParams& trace,
                                               CalibrateSetup& out, const SafetyConfig& safety) {
  out = CalibrateSetup{};
  out.plan.tracing_height_m = trace.tracing_height_m;
  out.plan.safe_height_m = trace.safe_height_m;
  out.plan.backoff_m = trace.retreat_backoff_m;
  Levels levels;
  for (const auto& [name, value] : m.params()) {
    const Option* opt = nullptr;
    for (const auto& o : kOptions)
      if (name == o.name) opt = &o;
    const std::string field = "calibrate.params." + name;
    if (opt == nullptr)
      return RequestError{
          v1::Error::INVALID_ARGUMENT, field,
          fmt::format("unknown calibrate option '{}'; known: {}", name, known_names())};
    std::string issue = detail::option_range_issue(
        name, {opt->min, opt->max, opt->min_inclusive, opt->integral}, value);
    if (!issue.empty()) return RequestError{v1::Error::INVALID_ARGUMENT, field, std::move(issue)};
    set(*opt, value, out, levels);
  }
  // The loading stays in contact (above the contact threshold) and clear of the jam fault.
  if (!(levels.min_n > trace.f_contact_min_n) || !(levels.max_n < trace.f_jam_n) ||
      !(levels.min_n < levels.max_n))
    return RequestError{
        v1::Error::INVALID_ARGUMENT, "calibrate.params.force_min_n",
        fmt::format("the loading levels must rise from above the contact threshold "
                    "f_contact_min_n ({:g} N) to below the jam limit f_jam_n ({:g} N); got "
                    "force_min_n {:g} N, force_max_n {:g} N",
                    trace.f_contact_min_n, trace.f_jam_n, levels.min_n, levels.max_n)};
  if (std::string msg =
          beyond_limit("force_max_n", levels.max_n, "N", "f_contact_max_n", safety.f_contact_max_n);
      !msg.empty())
    return RequestError{v1::Error::INVALID_ARGUMENT, "calibrate.params.force_max_n",
                        std::move(msg)};
  if (std::string msg = beyond_limit("touch_speed_mm_s", out.touch_speed_m_s * 1e3, "mm/s",
                                     "speed_max_m_s (in mm/s)", safety.speed_max_m_s * 1e3);
      !msg.empty())
    return RequestError{v1::Error::INVALID_ARGUMENT, "calibrate.params.touch_speed_mm_s",
                        std::move(msg)};
  const auto n = static_cast<std::size_t>(levels.count);
  out.force_levels_n.clear();
  for (std::size_t i = 0; i < n; ++i)
    out.force_levels_n.push_back(levels.min_n + (levels.max_n - levels.min_n) *
                                                    static_cast<double>(i) /
                                                    static_cast<double>(n - 1));
  return std::nullopt;
}

}  // namespace contourd::daemon
