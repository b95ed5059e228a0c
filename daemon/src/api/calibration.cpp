// The calibration records and the active model: GetCalibration, ListCalibrations,
// UseCalibration and ClearCalibration. A calibration made on one backend describes that cell
// only, and a model is swapped only while nothing moves (the tracker takes it while idle).
// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <numbers>
#include <optional>

#include "contourd/daemon/api/calibration_convert.hpp"
#include "contourd/daemon/api/request_handler.hpp"
#include "contourd/daemon/api_convert.hpp"

namespace contourd::daemon::api {

namespace v1 = contour::v1;
using boost::asio::awaitable;

namespace {

constexpr double kDegPerRad = 180.0 / std::numbers::pi;
constexpr std::uint32_t kMaxCalibrationsPage = 1000;

void set_vec3_mm(const tracker::Vec3& v_m, v1::Vec3Mm& out) {
  out.set_x_mm(v_m.x * 1e3);
  out.set_y_mm(v_m.y * 1e3);
  out.set_z_mm(v_m.z * 1e3);
}

}  // namespace

void fill_calibration(const CalibrationRecord& r, bool active, v1::Calibration& out) {
  out.set_id(static_cast<std::uint64_t>(r.id));
  out.set_created_unix_ms(r.created_unix_ms);
  out.set_done(r.done);
  out.set_ok(r.ok);
  out.set_active(active);
  out.set_message(r.message);
  out.set_artefact(r.artefact);
  out.set_backend(r.backend);
  out.set_only(v1::Calibrate::Only_IsValid(r.only) ? static_cast<v1::Calibrate::Only>(r.only)
                                                   : v1::Calibrate::ONLY_UNSPECIFIED);
  for (double k : r.nominal_stiffness_nm_per_rad) out.add_nominal_stiffness_n_m_per_rad(k);
  for (double k : r.stiffness_nm_per_rad) out.add_stiffness_n_m_per_rad(k);
  for (double s : r.stiffness_sigma) out.add_stiffness_sigma(s);
  out.set_nominal_probe_stiffness_n_per_m(r.nominal_probe_stiffness_n_per_m);
  out.set_probe_stiffness_n_per_m(r.probe_stiffness_n_per_m);
  out.set_probe_stiffness_sigma(r.probe_stiffness_sigma);
  for (double z : r.zero_offset_rad) out.add_zero_offset_deg(z * kDegPerRad);
  for (double s : r.zero_offset_sigma_rad) out.add_zero_offset_sigma_deg(s * kDegPerRad);
  for (const auto& e : r.origin_error_m) set_vec3_mm(e, *out.add_origin_error_mm());
  set_vec3_mm(r.tool_offset_error_m, *out.mutable_tool_offset_error_mm());
  out.set_condition_number(r.condition_number);
  out.set_residual_before_mm(r.residual_before_m * 1e3);
  out.set_residual_after_mm(r.residual_after_m * 1e3);
  for (const auto& u : r.unidentifiable) out.add_unidentifiable(u);
  for (const auto& w : r.warnings) out.add_warnings(w);
  out.set_duration_s(r.duration_s);
  out.set_touches(r.touches);
  out.set_readings(r.readings);
  out.add_force_drift_n(r.force_drift_n.x);
  out.add_force_drift_n(r.force_drift_n.y);
  out.set_tip_radius_error_mm(r.tip_radius_error_m * 1e3);
  for (double c : r.compliance_sum_m_per_n) out.add_compliance_sum(c);
  for (const auto& n : r.compliance_sum_names) out.add_compliance_sum_names(n);
  for (double b : r.dead_band_rad) out.add_dead_band_deg(b * kDegPerRad);
  for (double s : r.dead_band_sigma_rad) out.add_dead_band_sigma_deg(s * kDegPerRad);
}

void RequestHandler::get_calibration(const v1::GetCalibration& m, std::int64_t active,
                                     v1::Response& r) {
  auto id = static_cast<std::int64_t>(m.id());
  if (id == 0) {
    id = active;
    if (id == 0) {
      set_error(r, v1::Error::NOT_FOUND, "get_calibration.id",
                "the nominal model is in use: no calibration is active (contourctl calibration "
                "list shows the stored ones)");
      return;
    }
  }
  const auto rec = p_.store.get_calibration(id);
  if (!rec) {
    set_error(r, v1::Error::NOT_FOUND, "get_calibration.id",
              fmt::format("no calibration {}", m.id()));
    return;
  }
  fill_calibration(*rec, rec->id == active, *r.mutable_calibration());
}

void RequestHandler::list_calibrations(const v1::ListCalibrations& m, std::int64_t active,
                                       v1::Response& r) {
  const std::uint32_t limit = m.limit() == 0 ? 100 : m.limit();
  if (limit > kMaxCalibrationsPage) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "list_calibrations.limit",
              fmt::format("limit must be at most {}, got {}", kMaxCalibrationsPage, m.limit()));
    return;
  }
  auto* out = r.mutable_calibrations();
  for (const auto& c : p_.store.list_calibrations(m.offset(), limit))
    fill_calibration(c, c.id == active, *out->add_calibrations());
  out->set_total(p_.store.count_calibrations());
  out->set_active_id(static_cast<std::uint64_t>(active));
}

bool RequestHandler::refuse_model_swap(v1::Response& r, const char* what) {
  const Activity a = p_.tracker.status().activity;
  const char* doing = a == Activity::kTracing     ? "tracing"
                      : a == Activity::kReplaying ? "replaying"
                      : a == Activity::kHoming    ? "homing"
                      : a == Activity::kLocating  ? "touching"
                                                  : nullptr;
  if (locating_.active) doing = "locating a part";
  if (doing == nullptr) return false;
  set_error(r, v1::Error::BUSY, "",
            fmt::format("{}: the arm is {}; the model changes only while nothing moves (wait, "
                        "or Abort, then ask again)",
                        what, doing));
  return true;
}

awaitable<void> RequestHandler::use_calibration(std::uint64_t session, const v1::UseCalibration& m,
                                                v1::Response& r) {
  const auto id = static_cast<std::int64_t>(m.id());
  if (id == 0) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "use_calibration.id",
              "id 0 names no calibration: give a stored one's id, or ClearCalibration "
              "(contourctl calibration clear) for the nominal model");
    co_return;
  }
  if (refuse_model_swap(r, "UseCalibration")) co_return;
  std::optional<CalibrationRecord> rec;
  co_await in_store([&] { rec = p_.store.get_calibration(id); });
  // Other requests ran while the store read: what moves is asked again.
  if (refuse_model_swap(r, "UseCalibration") || refuse_while_calibrating(r, "UseCalibration"))
    co_return;
  if (!rec) {
    set_error(r, v1::Error::NOT_FOUND, "use_calibration.id", fmt::format("no calibration {}", id));
    co_return;
  }
  if (!rec->done) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "use_calibration.id",
              fmt::format("calibration {} is still running: wait until it is done", id));
    co_return;
  }
  if (!rec->ok) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "use_calibration.id",
              fmt::format("calibration {} was refused ({}); only an ok calibration can be used: "
                          "calibrate again",
                          id, rec->message));
    co_return;
  }
  if (rec->backend != p_.backend.name) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "use_calibration.id",
              fmt::format("calibration {} was made on the {} backend and this daemon runs the "
                          "{} backend: a calibration holds only for the cell it was made on",
                          id, rec->backend, p_.backend.name));
    co_return;
  }
  std::string why;
  if (!p_.models.activate(*rec, why)) {
    set_error(r, v1::Error::BUSY, "", fmt::format("UseCalibration {}: {}", id, why));
    co_return;
  }
  co_await in_store([&] { p_.store.set_active_calibration(id); });
  spdlog::info("client {}: calibration {} ({}) is the active model", session, id, rec->artefact);
  fill_calibration(*rec, true, *r.mutable_calibration());
}

awaitable<void> RequestHandler::clear_calibration(std::uint64_t session, v1::Response& r) {
  if (refuse_model_swap(r, "ClearCalibration")) co_return;
  const std::int64_t was = p_.models.active_id();
  std::string why;
  if (!p_.models.activate(CalibrationRecord{}, why)) {
    set_error(r, v1::Error::BUSY, "", fmt::format("ClearCalibration: {}", why));
    co_return;
  }
  co_await in_store([&] { p_.store.set_active_calibration(0); });
  if (was != 0)
    spdlog::info("client {}: calibration {} cleared: the nominal model is in use", session, was);
  r.mutable_ack()->set_message(
      was != 0 ? fmt::format("calibration {} cleared: the nominal model is in use", was)
               : std::string("the nominal model was already in use"));
}

}  // namespace contourd::daemon::api
