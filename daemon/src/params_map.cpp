#include "contourd/daemon/params_map.hpp"

#include <fmt/format.h>

#include <cmath>

#include "contourd/tracker/params_visit.hpp"

namespace contourd::daemon {
namespace {

using tracker::TrackerParams;

// The parameters' defaults: what the name-only questions walk.
constexpr TrackerParams kDefaults{};

constexpr char kind_of(double) noexcept { return 'd'; }
constexpr char kind_of(int) noexcept { return 'i'; }
constexpr char kind_of(bool) noexcept { return 'b'; }

std::string assign(std::string_view /*name*/, double& field, double value) {
  field = value;
  return {};
}
std::string assign(std::string_view name, int& field, double value) {
  if (value != std::floor(value) || std::fabs(value) > 2e9)
    return fmt::format("{} must be an integer, got {}", name, value);
  field = static_cast<int>(value);
  return {};
}
std::string assign(std::string_view name, bool& field, double value) {
  if (value != 0.0 && value != 1.0)
    return fmt::format("{} is a boolean: give 0 or 1, got {}", name, value);
  field = value != 0.0;
  return {};
}

}  // namespace

std::string set_param(TrackerParams& p, std::string_view name, double value) {
  bool found = false;
  std::string error;
  tracker::visit_params(p, [&](std::string_view field_name, auto& field) {
    if (found || field_name != name) return;
    found = true;
    error = std::isfinite(value) ? assign(name, field, value)
                                 : fmt::format("{} must be finite, got {}", name, value);
  });
  if (found) return error;
  if (name == "mode" || name == "direction")
    return fmt::format("'{}' is not a numeric parameter: use the request's {} field", name, name);
  return fmt::format("unknown tracker parameter '{}'", name);
}

std::map<std::string, double> params_to_map(const TrackerParams& p) {
  std::map<std::string, double> out;
  tracker::visit_params(
      p, [&](const char* name, const auto& field) { out[name] = static_cast<double>(field); });
  return out;
}

const std::vector<std::string>& param_names() {
  static const std::vector<std::string> names = [] {
    std::vector<std::string> v;
    tracker::visit_params(kDefaults, [&](const char* name, const auto&) { v.emplace_back(name); });
    return v;
  }();
  return names;
}

char param_kind(std::string_view name) noexcept {
  char kind = '\0';
  tracker::visit_params(kDefaults, [&](std::string_view field_name, const auto& field) {
    if (field_name == name) kind = kind_of(field);
  });
  return kind;
}

const char* to_string(tracker::Mode m) noexcept {
  return m == tracker::Mode::kStepwise ? "stepwise" : "continuous";
}
const char* to_string(tracker::Direction d) noexcept {
  return d == tracker::Direction::kCw ? "cw" : "ccw";
}

}  // namespace contourd::daemon
