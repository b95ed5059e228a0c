#include "contourd/daemon/safety.hpp"

#include <fmt/format.h>

#include <cmath>

namespace contourd::daemon {
namespace {

/// One [safety] key: its name and where it lives.
struct SafetyKey {
  const char* name;
  double SafetyConfig::*field = nullptr;
  double tracker::SafetyLimits::*limit = nullptr;
};

constexpr SafetyKey kKeys[] = {
    {"f_safety_n", nullptr, &tracker::SafetyLimits::f_safety_n},
    {"f_jam_max_n", &SafetyConfig::f_jam_max_n},
    {"f_contact_max_n", &SafetyConfig::f_contact_max_n},
    {"speed_max_m_s", &SafetyConfig::speed_max_m_s},
    {"accel_max_m_s2", &SafetyConfig::accel_max_m_s2},
    {"sensor_stale_max_s", &SafetyConfig::sensor_stale_max_s},
    {"sensor_frozen_max_s", &SafetyConfig::sensor_frozen_max_s},
    {"joint_speed_max_rad_s", nullptr, &tracker::SafetyLimits::joint_speed_max_rad_s},
    {"joint_step_max_rad", nullptr, &tracker::SafetyLimits::joint_step_max_rad},
    {"x_min_m", nullptr, &tracker::SafetyLimits::x_min_m},
    {"x_max_m", nullptr, &tracker::SafetyLimits::x_max_m},
    {"y_min_m", nullptr, &tracker::SafetyLimits::y_min_m},
    {"y_max_m", nullptr, &tracker::SafetyLimits::y_max_m},
    {"z_min_m", nullptr, &tracker::SafetyLimits::z_min_m},
    {"z_max_m", nullptr, &tracker::SafetyLimits::z_max_m},
    {"box_margin_m", nullptr, &tracker::SafetyLimits::box_margin_m},
};

/// The workspace box's edges ("x_min_m" .. "z_max_m") may be negative, its margin 0.
bool is_box_key(std::string_view name) {
  if (name == "box_margin_m") return true;
  return name.size() == 7 && (name[0] == 'x' || name[0] == 'y' || name[0] == 'z') &&
         (name.substr(1) == "_min_m" || name.substr(1) == "_max_m");
}

double& limit_at(SafetyConfig& s, const SafetyKey& k) {
  return k.field != nullptr ? s.*k.field : s.tracker.*k.limit;
}
double limit_at(const SafetyConfig& s, const SafetyKey& k) {
  return k.field != nullptr ? s.*k.field : s.tracker.*k.limit;
}

/// The trace parameters each limit bounds from above.
struct Bound {
  const char* param;
  double tracker::TrackerParams::*field;
  const char* unit;
  const char* limit;
  double SafetyConfig::*max = nullptr;
  double tracker::SafetyLimits::*tracker_max = nullptr;
};

double max_of(const SafetyConfig& s, const Bound& b) {
  return b.max != nullptr ? s.*b.max : s.tracker.*b.tracker_max;
}

constexpr Bound kBounds[] = {
    {"f_jam_n", &tracker::TrackerParams::f_jam_n, "N", "f_jam_max_n", &SafetyConfig::f_jam_max_n},
    {"f_touch_n", &tracker::TrackerParams::f_touch_n, "N", "f_contact_max_n",
     &SafetyConfig::f_contact_max_n},
    {"f_band_max_n", &tracker::TrackerParams::f_band_max_n, "N", "f_contact_max_n",
     &SafetyConfig::f_contact_max_n},
    {"f_contact_min_n", &tracker::TrackerParams::f_contact_min_n, "N", "f_contact_max_n",
     &SafetyConfig::f_contact_max_n},
    {"transit_speed_m_s", &tracker::TrackerParams::transit_speed_m_s, "m/s", "speed_max_m_s",
     &SafetyConfig::speed_max_m_s},
    {"approach_speed_m_s", &tracker::TrackerParams::approach_speed_m_s, "m/s", "speed_max_m_s",
     &SafetyConfig::speed_max_m_s},
    {"tangential_speed_m_s", &tracker::TrackerParams::tangential_speed_m_s, "m/s", "speed_max_m_s",
     &SafetyConfig::speed_max_m_s},
    {"step_speed_m_s", &tracker::TrackerParams::step_speed_m_s, "m/s", "speed_max_m_s",
     &SafetyConfig::speed_max_m_s},
    {"normal_speed_max_m_s", &tracker::TrackerParams::normal_speed_max_m_s, "m/s", "speed_max_m_s",
     &SafetyConfig::speed_max_m_s},
    {"transit_accel_m_s2", &tracker::TrackerParams::transit_accel_m_s2, "m/s^2", "accel_max_m_s2",
     &SafetyConfig::accel_max_m_s2},
    {"step_accel_m_s2", &tracker::TrackerParams::step_accel_m_s2, "m/s^2", "accel_max_m_s2",
     &SafetyConfig::accel_max_m_s2},
    {"tangential_accel_m_s2", &tracker::TrackerParams::tangential_accel_m_s2, "m/s^2",
     "accel_max_m_s2", &SafetyConfig::accel_max_m_s2},
    {"sensor_stale_s", &tracker::TrackerParams::sensor_stale_s, "s", "sensor_stale_max_s",
     &SafetyConfig::sensor_stale_max_s},
    {"sensor_frozen_s", &tracker::TrackerParams::sensor_frozen_s, "s", "sensor_frozen_max_s",
     &SafetyConfig::sensor_frozen_max_s},
    {"safe_height_m", &tracker::TrackerParams::safe_height_m, "m", "z_max_m", nullptr,
     &tracker::SafetyLimits::z_max_m},
    {"tracing_height_m", &tracker::TrackerParams::tracing_height_m, "m", "z_max_m", nullptr,
     &tracker::SafetyLimits::z_max_m},
};

}  // namespace

std::map<std::string, double> safety_to_map(const SafetyConfig& s) {
  std::map<std::string, double> out;
  for (const SafetyKey& k : kKeys) out[k.name] = limit_at(s, k);
  return out;
}

std::string set_safety_key(SafetyConfig& s, std::string_view name, double value) {
  for (const SafetyKey& k : kKeys) {
    if (name != k.name) continue;
    if (!std::isfinite(value)) return fmt::format("safety.{} must be finite, got {}", name, value);
    // The box's edges may be negative; every other limit is a magnitude.
    if (!is_box_key(name) && !(value > 0.0))
      return fmt::format("safety.{} must be positive, got {}", name, value);
    limit_at(s, k) = value;
    return {};
  }
  std::string known;
  for (const SafetyKey& k : kKeys) known += (known.empty() ? "" : ", ") + std::string(k.name);
  return fmt::format("unknown key safety.{}; known: {}", name, known);
}

std::string safety_config_issue(const SafetyConfig& s) {
  const tracker::SafetyLimits& t = s.tracker;
  const struct {
    const char* axis;
    double lo, hi;
  } box[] = {{"x", t.x_min_m, t.x_max_m}, {"y", t.y_min_m, t.y_max_m}, {"z", t.z_min_m, t.z_max_m}};
  for (const auto& b : box)
    if (!(b.lo < b.hi))
      return fmt::format(
          "safety.{0}_min_m ({1}) must be below safety.{0}_max_m ({2}): the workspace box's "
          "edges, table frame, m",
          b.axis, b.lo, b.hi);
  if (s.tracker.box_margin_m < 0.0)
    return fmt::format("safety.box_margin_m ({}) must be 0 m or more", s.tracker.box_margin_m);
  if (const char* issue = tracker::safety_limits_issue(s.tracker)) return issue;
  if (!(s.tracker.f_safety_n > s.f_jam_max_n))
    return fmt::format(
        "safety.f_safety_n ({} N) must be above safety.f_jam_max_n ({} N): the jam fault of a "
        "trace acts first, the cell's safety force only beyond it",
        s.tracker.f_safety_n, s.f_jam_max_n);
  if (!(s.f_contact_max_n < s.f_jam_max_n))
    return fmt::format("safety.f_contact_max_n ({} N) must be below safety.f_jam_max_n ({} N)",
                       s.f_contact_max_n, s.f_jam_max_n);
  return {};
}

std::string beyond_limit(std::string_view what, double value, std::string_view unit,
                         std::string_view limit_name, double limit) {
  if (value <= limit) return {};
  return fmt::format(
      "{} = {:g} {} is beyond the cell's safety envelope: [safety] {} = {:g} {}; ask for at "
      "most {:g} {} (the limit is the cell's configuration, no request can lift it)",
      what, value, unit, limit_name, limit, unit, limit, unit);
}

std::string outside_box(std::string_view what, double x_m, double y_m, const SafetyConfig& sc) {
  const tracker::SafetyLimits& s = sc.tracker;
  if (x_m >= s.x_min_m && x_m <= s.x_max_m && y_m >= s.y_min_m && y_m <= s.y_max_m) return {};
  return fmt::format(
      "{} ({:.1f}, {:.1f}) mm is outside the cell's workspace box: [safety] x_min_m .. x_max_m "
      "= {:.1f} .. {:.1f} mm, y_min_m .. y_max_m = {:.1f} .. {:.1f} mm; give a point inside it",
      what, x_m * 1e3, y_m * 1e3, s.x_min_m * 1e3, s.x_max_m * 1e3, s.y_min_m * 1e3,
      s.y_max_m * 1e3);
}

std::optional<EnvelopeIssue> check_envelope(const tracker::TrackerParams& p,
                                            const SafetyConfig& s) {
  for (const Bound& b : kBounds) {
    std::string msg = beyond_limit(b.param, p.*b.field, b.unit, b.limit, max_of(s, b));
    if (!msg.empty()) return EnvelopeIssue{b.param, std::move(msg)};
  }
  const double z_min_m = s.tracker.z_min_m;
  if (p.tracing_height_m < z_min_m)
    return EnvelopeIssue{
        "tracing_height_m",
        fmt::format("tracing_height_m = {:g} m is below the cell's workspace box: [safety] "
                    "z_min_m = {:g} m; ask for at least {:g} m",
                    p.tracing_height_m, z_min_m, z_min_m)};
  return std::nullopt;
}

}  // namespace contourd::daemon
