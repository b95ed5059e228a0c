#include "contourd/daemon/api/compare.hpp"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <chrono>
#include <cmath>
#include <numbers>
#include <stdexcept>
#include <string>
#include <vector>

#include "contourd/daemon/api/location_pose.hpp"
#include "contourd/fit/compare.hpp"
#include "contourd/fit/register.hpp"

namespace contourd::daemon::api {

namespace v1 = contour::v1;

namespace {

constexpr double kDefaultToleranceMm = 0.1;
constexpr double kRadToDeg = 180.0 / std::numbers::pi;

// A stored contour that can be compared: present, finished, closed, without a fault.
std::optional<RequestError> comparable(const std::optional<ContourMeta>& meta, std::uint64_t id,
                                       const char* field) {
  const std::string f = std::string("compare_contours.") + field;
  if (id == 0)
    return RequestError{v1::Error::INVALID_ARGUMENT, f,
                        fmt::format("{} is not set: give a contour id (contourctl list)", field)};
  if (!meta)
    return RequestError{v1::Error::NOT_FOUND, f, fmt::format("{}: no contour {}", field, id)};
  if (meta->in_progress) {
    return RequestError{
        v1::Error::INVALID_ARGUMENT, f,
        fmt::format("{}: contour {} is still being recorded; wait for it to end", field, id)};
  }
  if (meta->fault != 0) {
    return RequestError{
        v1::Error::INVALID_ARGUMENT, f,
        fmt::format("{}: contour {} ended in a fault ({}{}{}): compare complete traces only", field,
                    id, fault_name(meta->fault), meta->fault_message.empty() ? "" : ": ",
                    meta->fault_message)};
  }
  if (!meta->closed) {
    return RequestError{v1::Error::INVALID_ARGUMENT, f,
                        fmt::format("{}: contour {} is not closed: only closed contours can be "
                                    "compared (trace it again until it closes)",
                                    field, id)};
  }
  return std::nullopt;
}

std::vector<fit::Vec2> contact_points(Store& store, const ContourMeta& meta) {
  std::vector<fit::Vec2> out;
  for (const auto& p : store.points(meta.id, 0, meta.point_count + 1)) out.push_back(p.p_m);
  return out;
}

}  // namespace

void compare_contours(Store& store, const v1::CompareContours& m, v1::Response& r) {
  const double tol_mm = m.tolerance_mm() == 0.0 ? kDefaultToleranceMm : m.tolerance_mm();
  if (!(tol_mm > 0.0) || !std::isfinite(tol_mm)) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "compare_contours.tolerance_mm",
              fmt::format("tolerance_mm must be positive (0: {} mm), got {}", kDefaultToleranceMm,
                          m.tolerance_mm()));
    return;
  }
  const auto ref = store.get(static_cast<std::int64_t>(m.reference_id()));
  if (auto err = comparable(ref, m.reference_id(), "reference_id")) {
    set_error(r, std::move(*err));
    return;
  }
  const auto other = store.get(static_cast<std::int64_t>(m.other_id()));
  if (auto err = comparable(other, m.other_id(), "other_id")) {
    set_error(r, std::move(*err));
    return;
  }
  const auto t0 = std::chrono::steady_clock::now();
  const std::vector<fit::Vec2> ref_pts = contact_points(store, *ref);
  const std::vector<fit::Vec2> other_pts = contact_points(store, *other);
  std::optional<fit::Outline> ref_outline, other_outline;
  try {
    ref_outline.emplace(ref_pts);
  } catch (const std::invalid_argument& e) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "compare_contours.reference_id",
              fmt::format("reference_id: contour {} is no outline: {}", ref->id, e.what()));
    return;
  }
  try {
    other_outline.emplace(other_pts);
  } catch (const std::invalid_argument& e) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "compare_contours.other_id",
              fmt::format("other_id: contour {} is no outline: {}", other->id, e.what()));
    return;
  }

  fit::Pose2 alignment;
  const char* method = "registration";
  if (m.location_id() != 0) {
    if (auto err = location_pose(store, static_cast<std::int64_t>(m.reference_id()),
                                 static_cast<std::int64_t>(m.location_id()),
                                 "compare_contours.location_id", alignment)) {
      set_error(r, std::move(*err));
      return;
    }
    method = "location";
  } else {
    alignment = fit::register_outline(*ref_outline, other_pts).pose;
  }
  const fit::Comparison c = fit::compare_outlines(
      *ref_outline, other_outline->transformed(alignment.inverse()), tol_mm * 1e-3);

  auto* out = r.mutable_comparison();
  out->set_reference_id(m.reference_id());
  out->set_other_id(m.other_id());
  out->set_location_id(m.location_id());
  out->mutable_alignment()->set_x_mm(alignment.x_m * 1e3);
  out->mutable_alignment()->set_y_mm(alignment.y_m * 1e3);
  out->mutable_alignment()->set_theta_deg(alignment.theta_rad * kRadToDeg);
  out->set_rms_mm(c.rms_m * 1e3);
  out->set_max_out_mm(c.max_out_m * 1e3);
  out->set_max_in_mm(c.max_in_m * 1e3);
  out->set_tolerance_mm(tol_mm);
  out->set_method(method);
  for (const auto& f : c.features) {
    auto* o = out->add_features();
    o->set_kind(f.kind == fit::Feature::Kind::kOut ? v1::Feature::KIND_OUT : v1::Feature::KIND_IN);
    o->set_x_mm(f.peak_m.x * 1e3);
    o->set_y_mm(f.peak_m.y * 1e3);
    o->set_s_mm(f.s_m * 1e3);
    o->set_length_mm(f.length_m * 1e3);
    o->set_height_mm(f.height_m * 1e3);
  }
  for (const auto& d : c.deviations) {
    auto* o = out->add_deviations();
    o->set_s_mm(d.s_m * 1e3);
    o->set_x_mm(d.p_m.x * 1e3);
    o->set_y_mm(d.p_m.y * 1e3);
    o->set_d_mm(d.d_m * 1e3);
  }
  spdlog::info(
      "compare {} with {} ({}): RMS {:.3f} mm, out {:.3f} mm, in {:.3f} mm, {} features beyond "
      "{:g} mm, {:.1f} mm not measured, {:.0f} ms",
      m.reference_id(), m.other_id(), method, c.rms_m * 1e3, c.max_out_m * 1e3, c.max_in_m * 1e3,
      c.features.size(), tol_mm, c.unmeasured_length_m * 1e3,
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
}

}  // namespace contourd::daemon::api
