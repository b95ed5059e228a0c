// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
// Calibrate on the I/O thread: the artefact file is parsed and the touch plan made up front (a
// bad file, option or an artefact out of reach is refused before anything moves), a record is
// stored in progress, then a coroutine has the tracker thread make every planned touch, loaded
// to several forces, and keeps the readings. At the end it fits the compliances, then the
// kinematic parameters with those applied, and either refuses (the record says why; the model in
// use stays) or stores every parameter and makes the new model active. Never half-applied: the
// model changes only through ArmModels::activate of a complete, accepted record.
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <boost/asio/co_spawn.hpp>
#include <boost/asio/detached.hpp>
#include <boost/asio/this_coro.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <chrono>
#include <cmath>
#include <limits>
#include <numbers>
#include <optional>
#include <span>
#include <stdexcept>

#include "contourd/calib/calib.hpp"
#include "contourd/calib/plan.hpp"
#include "contourd/daemon/api/request_handler.hpp"
#include "contourd/daemon/api_convert.hpp"
#include "contourd/daemon/arm_models.hpp"
#include "contourd/daemon/calibrate_options.hpp"
#include "contourd/part/part.hpp"
#include "wall_clock.hpp"

namespace contourd::daemon::api {

namespace asio = boost::asio;
namespace v1 = contour::v1;
using asio::awaitable;

namespace {

/// A solid touched at fewer points than this cannot be told from a shifted copy of itself.
constexpr std::size_t kMinTouchesPerSolid = 3;

const char* only_name(v1::Calibrate::Only o) {
  switch (o) {
    case v1::Calibrate::ONLY_COMPLIANCE:
      return "compliance only";
    case v1::Calibrate::ONLY_KINEMATICS:
      return "kinematics only";
    default:
      return "compliance and kinematics";
  }
}

/// Per solid: the RMS of the touches' residuals under `arm` (the tip centre at rest, FK + C F with
/// F the force on the probe, against the solid grown by the tip radius), and the overall RMS.
struct SolidResiduals {
  std::vector<double> rms_m;
  double overall_rms_m = 0.0;
};
SolidResiduals residuals(const tracker::Kinematics& arm,
                         std::span<const std::vector<tracker::Vec2>> solids,
                         std::span<const calib::ContactGroup> groups) {
  SolidResiduals out;
  std::vector<double> sum(solids.size(), 0.0);
  std::vector<std::size_t> n(solids.size(), 0);
  double all = 0.0;
  std::size_t all_n = 0;
  for (const auto& g : groups) {
    for (const auto& r : g.readings) {
      const tracker::Vec2 centre =
          arm.tip_position(r.q_rad).xy() + arm.deflection_xy(r.q_rad, r.f_n) + r.offset_m;
      const double d = sim::signed_distance(solids[g.solid], centre) - arm.spec().tip_radius_m;
      sum[g.solid] += d * d;
      ++n[g.solid];
      all += d * d;
      ++all_n;
    }
  }
  for (std::size_t s = 0; s < solids.size(); ++s)
    out.rms_m.push_back(n[s] > 0 ? std::sqrt(sum[s] / static_cast<double>(n[s])) : 0.0);
  out.overall_rms_m = all_n > 0 ? std::sqrt(all / static_cast<double>(all_n)) : 0.0;
  return out;
}

tracker::Vec2 vertex_mean(const std::vector<tracker::Vec2>& poly) {
  tracker::Vec2 c;
  for (const auto& v : poly) c += v * (1.0 / static_cast<double>(poly.size()));
  return c;
}

std::string names(const std::vector<std::string>& v) {
  std::string out;
  for (const auto& s : v) out += (out.empty() ? "" : ", ") + s;
  return out;
}

}  // namespace

struct RequestHandler::CalibrateJob {
  CalibrationRecord record;
  CalibrateSetup setup;
  v1::Calibrate::Only only = v1::Calibrate::ONLY_UNSPECIFIED;
  std::vector<std::vector<tracker::Vec2>> solids;  ///< table frame, counter-clockwise
  calib::TouchPlan plan;
  std::vector<calib::ContactGroup> groups;
  /// The record active when the calibration started: what a partial one keeps.
  std::optional<CalibrationRecord> base;
  double t0_s = 0.0;
  bool have_first_bias = false;
  tracker::Vec2 first_bias_n;
};

bool RequestHandler::refuse_while_calibrating(v1::Response& r, const char* what) {
  if (!calibrating_.active) return false;
  set_error(r, v1::Error::BUSY, "",
            fmt::format("{}: calibration {} is running (touching the artefact); Abort first", what,
                        calibrating_.calibration_id));
  return true;
}

awaitable<void> RequestHandler::calibrate(const v1::Calibrate& m, v1::Response& r) {
  if (auto bad = check_name(m.artefact_name(), "calibrate.artefact_name")) {
    set_error(r, std::move(*bad));
    co_return;
  }
  auto job = std::make_shared<CalibrateJob>();
  if (auto err = to_calibrate_setup(m, p_.config.trace.params, job->setup, p_.config.safety)) {
    set_error(r, std::move(*err));
    co_return;
  }
  const std::string name = m.artefact_name().empty() ? "<artefact>" : m.artefact_name();
  if (m.artefact_json().empty()) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "calibrate.artefact_json",
              "no artefact: send the text of the artefact's part file (contourctl calibrate "
              "--artefact FILE), e.g. sim/parts/calibration-plate.json");
    co_return;
  }
  if (m.only() != v1::Calibrate::ONLY_UNSPECIFIED && m.only() != v1::Calibrate::ONLY_COMPLIANCE &&
      m.only() != v1::Calibrate::ONLY_KINEMATICS) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "calibrate.only",
              fmt::format("only must be unspecified (both), compliance or kinematics; got {}",
                          static_cast<int>(m.only())));
    co_return;
  }
  try {
    const sim::Part part = sim::parse_part(m.artefact_json(), name);
    for (const auto& s : part.solids) job->solids.push_back(s.outline_m);
  } catch (const std::exception& e) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "calibrate.artefact_json",
              fmt::format("the artefact file is not valid: {}", e.what()));
    co_return;
  }
  const tracker::Kinematics& arm = p_.models.active();
  const auto tip = p_.tracker.status().tip_m;
  try {
    job->plan = calib::plan_touches(arm, job->solids, {tip.x, tip.y}, job->setup.plan);
  } catch (const std::invalid_argument& e) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "calibrate.params",
              fmt::format("{}: {}", name, e.what()));
    co_return;
  }
  for (std::size_t s = 0; s < job->solids.size(); ++s) {
    if (job->plan.per_solid[s] >= kMinTouchesPerSolid) continue;
    std::string why;
    for (const auto& w : job->plan.left_out)
      if (w.starts_with(fmt::format("solid {}:", s + 1))) {
        why = w;
        break;
      }
    const auto c = vertex_mean(job->solids[s]);
    set_error(
        r, v1::Error::INVALID_ARGUMENT, "calibrate.artefact_json",
        fmt::format("{}: solid {} at ({:.1f}, {:.1f}) mm can be touched at {} point(s), "
                    "at least {} are needed{}{}; place the artefact where the arm reaches "
                    "all of it, or touch from more directions (directions_per_solid)",
                    name, s + 1, c.x * 1e3, c.y * 1e3, job->plan.per_solid[s], kMinTouchesPerSolid,
                    why.empty() ? "" : " (", why + (why.empty() ? "" : ")")));
    co_return;
  }
  if (p_.stopping()) {
    set_error(r, v1::Error::UNAVAILABLE, "", "contourd is stopping");
    co_return;
  }
  if (refuse_while_locating(r, "Calibrate") || refuse_while_calibrating(r, "Calibrate")) co_return;
  if (const auto st = p_.tracker.status(); st.activity != Activity::kIdle) {
    set_error(r, v1::Error::BUSY, "",
              fmt::format("the tracker is busy ({}); Abort or ResetFault first",
                          tracker::to_string(st.phase)));
    co_return;
  }
  job->only = m.only();
  auto& rec = job->record;
  rec.created_unix_ms = now_unix_ms();
  rec.artefact = name;
  rec.backend = p_.backend.name;
  rec.only = static_cast<int>(m.only());
  rec.message = "touching";
  const auto& nominal = p_.models.nominal().spec();
  for (const auto& j : nominal.joints)
    rec.nominal_stiffness_nm_per_rad.push_back(j.stiffness_nm_per_rad);
  rec.nominal_probe_stiffness_n_per_m = nominal.probe_stiffness_n_per_m;
  // Held before the store works: nothing else may start meanwhile.
  calibrating_ = {true, false, 0, fmt::format("calibrating on {}", name)};
  try {
    const std::int64_t active = p_.models.active_id();
    co_await in_store([&] {
      if (active != 0) job->base = p_.store.get_calibration(active);
      rec.id = p_.store.create_calibration(rec);
    });
  } catch (...) {
    calibrating_ = {};
    throw;
  }
  job->t0_s = p_.tracker.status().t_s;
  calibrating_.calibration_id = rec.id;
  r.mutable_calibrate_started()->set_calibration_id(static_cast<std::uint64_t>(rec.id));
  touch_event(
      fmt::format("calibration {}: {} on '{}': {} touches on {} solids, each loaded to {} forces{}",
                  rec.id, only_name(job->only), name, job->plan.touches.size(), job->solids.size(),
                  job->setup.force_levels_n.size(),
                  job->plan.left_out.empty()
                      ? std::string()
                      : fmt::format(" ({} out of reach left out)", job->plan.left_out.size())));
  asio::co_spawn(co_await asio::this_coro::executor, run_calibrate(job), asio::detached);
}

awaitable<void> RequestHandler::end_calibrate(CalibrateJob& job, bool ok, std::string message,
                                              bool active) {
  auto& rec = job.record;
  rec.done = true;
  rec.ok = ok;
  rec.message = std::move(message);
  rec.duration_s = p_.tracker.status().t_s - job.t0_s;
  try {
    co_await in_store([&] {
      p_.store.update_calibration(rec);
      if (active) p_.store.set_active_calibration(rec.id);
    });
  } catch (const std::exception& e) {
    spdlog::error("store: calibration {}: {}", rec.id, e.what());
  }
  calibrating_ = {};
  touch_event(fmt::format("calibration {}: {}", rec.id, rec.message));
}

awaitable<void> RequestHandler::run_calibrate(std::shared_ptr<CalibrateJob> job) {
  auto& rec = job->record;
  const auto& setup = job->setup;
  const double r_tip = p_.models.active().spec().tip_radius_m;
  std::optional<std::string> failure;  // an exception's: ended after the catch
  try {
    const std::size_t total = job->plan.touches.size();
    for (std::size_t i = 0; i < total; ++i) {
      const calib::PlannedTouch& t = job->plan.touches[i];
      const std::size_t n = i + 1;
      if (calibrating_.abort || p_.stopping()) {
        co_await end_calibrate(
            *job, false,
            fmt::format("{} after {} of {} touches; the model in use is unchanged",
                        p_.stopping() ? "contourd stopped" : "aborted", i, total));
        co_return;
      }
      tracker::TouchRequest req;
      req.start_m = t.start_m;
      req.direction = t.direction;
      req.travel_max_m = t.travel_max_m;
      req.speed_m_s = setup.touch_speed_m_s;
      req.measure_bias = i == 0;
      req.free_m = t.free_m;
      req.slow_from_m = t.free_m;
      req.read_force_count = std::min(setup.force_levels_n.size(), tracker::kMaxReadForces);
      for (std::size_t k = 0; k < req.read_force_count; ++k)
        req.read_forces_n[k] = setup.force_levels_n[k];
      req.rebias_s = setup.rebias_s;
      // Low round a disc where the line from where the probe stands keeps clear of every solid.
      const auto tip = p_.tracker.status().tip_m;
      req.from_low =
          t.low_from_previous && calib::clear_between(job->solids, {tip.x, tip.y}, t.start_m, r_tip,
                                                      setup.plan.low_clearance_m);
      calibrating_.message =
          fmt::format("calibrating on {}: touch {} of {}", rec.artefact, n, total);
      const TouchAttempt a = co_await touch(req);
      if (!a.ran) {
        co_await end_calibrate(
            *job, false,
            fmt::format("touch {} of {} (solid {}): {}; the model in use is unchanged", n, total,
                        t.solid + 1, a.error));
        co_return;
      }
      if (!a.result.found) {
        co_await end_calibrate(
            *job, false,
            fmt::format("artefact mismatch: touch {} on solid {} found nothing within {:.1f} mm "
                        "of where '{}' puts its edge ({:.2f}, {:.2f}) mm; check that the "
                        "artefact placed is the one in the file, at its pose",
                        n, t.solid + 1, (t.travel_max_m - setup.plan.standoff_m) * 1e3,
                        rec.artefact, t.contact_m.x * 1e3, t.contact_m.y * 1e3));
        co_return;
      }
      calib::ContactGroup g;
      g.solid = t.solid;
      for (std::size_t k = 0; k < a.result.reading_count; ++k) {
        const auto& p = a.result.readings[k].point;
        // The probe feels the opposite of the force on the part the table measures.
        g.readings.push_back({p.q_rad, -p.f_table_n, {}});
      }
      if (a.result.rebiased) {
        if (!job->have_first_bias) {
          job->have_first_bias = true;
          job->first_bias_n = a.result.bias_n;
        }
        rec.force_drift_n = a.result.bias_n - job->first_bias_n;
      }
      rec.touches = static_cast<std::uint32_t>(n);
      rec.readings += static_cast<std::uint32_t>(g.readings.size());
      job->groups.push_back(std::move(g));
      rec.message = fmt::format("touching: {} of {}", n, total);
      co_await in_store([&] { p_.store.update_calibration(rec); });
      if (n % 8 == 0 || n == total)
        touch_event(fmt::format("calibration {}: {} of {} touches made", rec.id, n, total));
    }
    tracker::TouchRequest rise;
    rise.rise_only = true;
    if (const TouchAttempt a = co_await touch(rise); !a.ran) {
      co_await end_calibrate(*job, false, fmt::format("rising after the touches: {}", a.error));
      co_return;
    }
    co_await finish_calibrate(*job);
  } catch (const std::exception& e) {
    spdlog::error("calibration {}: {}", rec.id, e.what());
    failure = fmt::format("internal error: {}", e.what());
  }
  if (failure) co_await end_calibrate(*job, false, std::move(*failure));
}

awaitable<void> RequestHandler::finish_calibrate(CalibrateJob& job) {
  // The tracker's clock is read here: its status has one reader, the I/O thread.
  const double end_s = p_.tracker.status().t_s;
  std::optional<std::string> refused;
  co_await in_fit([&] { refused = fit_calibration(job, end_s); });
  if (refused) {
    co_await end_calibrate(job, false,
                           fmt::format("refused: {}; the model in use is unchanged", *refused));
    co_return;
  }
  auto& rec = job.record;
  // The model is taken first (whether it is says the message); end_calibrate then stores the
  // record and the choice of it in one go, record first: a stored choice never names a record
  // that is not done.
  std::string why;
  const bool taken = p_.models.activate(rec, why);
  if (taken)
    rec.message += fmt::format("; cal-{} is in use", rec.id);
  else
    rec.message +=
        fmt::format("; not made active ({}): contourctl calibration use {} does it", why, rec.id);
  co_await end_calibrate(job, true, rec.message, taken);
}

std::optional<std::string> RequestHandler::fit_calibration(CalibrateJob& job, double end_s) {
  auto& rec = job.record;
  const auto& setup = job.setup;
  const tracker::ArmSpec& nominal = p_.models.nominal().spec();
  const std::size_t nj = nominal.joints.size();
  const bool do_compliance = job.only != v1::Calibrate::ONLY_KINEMATICS;
  const bool do_kinematics = job.only != v1::Calibrate::ONLY_COMPLIANCE;
  const auto refuse = [](std::string why) { return std::optional<std::string>(std::move(why)); };

  // What this calibration does not identify comes from the one in use (or the nominal arm).
  const CalibrationRecord* base = job.base ? &*job.base : nullptr;
  rec.stiffness_nm_per_rad = base ? base->stiffness_nm_per_rad : rec.nominal_stiffness_nm_per_rad;
  rec.stiffness_sigma = base ? base->stiffness_sigma : std::vector<double>(nj, 0.0);
  rec.probe_stiffness_n_per_m =
      base ? base->probe_stiffness_n_per_m : rec.nominal_probe_stiffness_n_per_m;
  rec.probe_stiffness_sigma = base ? base->probe_stiffness_sigma : 0.0;
  rec.zero_offset_rad = base ? base->zero_offset_rad : std::vector<double>(nj, 0.0);
  rec.zero_offset_sigma_rad = base ? base->zero_offset_sigma_rad : std::vector<double>(nj, 0.0);
  rec.origin_error_m = base ? base->origin_error_m : std::vector<tracker::Vec3>(nj);
  rec.tool_offset_error_m = base ? base->tool_offset_error_m : tracker::Vec3{};
  rec.tip_radius_error_m = base ? base->tip_radius_error_m : 0.0;
  rec.dead_band_rad = base ? base->dead_band_rad : std::vector<double>(nj, 0.0);
  rec.dead_band_sigma_rad = base ? base->dead_band_sigma_rad : std::vector<double>(nj, 0.0);
  rec.unidentifiable.clear();
  rec.warnings.clear();

  const auto model_of = [&](const CalibrationRecord& r) { return calibrated_arm(nominal, r); };

  // The compliance equations take the wall's normal at each contact, found on the outline at
  // the touches' rest points: with the model in use first, then, once the geometry is
  // identified, with the calibrated one (the contacts move by the kinematic errors, a few
  // tenths of a millimetre, which turns a 12 mm disc's normal by a degree or more).
  rec.residual_before_m =
      residuals(tracker::Kinematics(nominal), job.solids, job.groups).overall_rms_m;
  calib::set_contact_normals(model_of(rec), job.solids, job.groups);
  const int passes = do_compliance && do_kinematics ? 2 : 1;
  double z_friction_mu = 0.0;
  std::string band_note;
  for (int pass = 0; pass < passes; ++pass) {
    rec.unidentifiable.clear();
    rec.warnings.clear();
    if (do_compliance) {
      calib::ComplianceOptions co;
      co.rel_sigma_max = setup.rel_sigma_max;
      const calib::ComplianceResult c = calib::fit_compliance(nominal, job.groups, co);
      if (!c.ok) return refuse(fmt::format("the compliance fit failed: {}", c.message));
      for (std::size_t j = 0; j < nj && j < c.stiffness_nm_per_rad.size(); ++j) {
        const std::string pname = fmt::format("stiffness_j{}", j + 1);
        const bool unidentified = std::find(c.unidentifiable.begin(), c.unidentifiable.end(),
                                            pname) != c.unidentifiable.end();
        const double k = c.stiffness_nm_per_rad[j], k0 = rec.nominal_stiffness_nm_per_rad[j];
        if (unidentified) continue;
        if (!(k > 0.0))
          return refuse(
              fmt::format("joint {}'s stiffness came out {:.0f} N*m/rad (not positive): "
                          "the readings do not fit a compliant arm",
                          j + 1, k));
        if (k > k0 * setup.stiffness_ratio_max || k < k0 / setup.stiffness_ratio_max)
          return refuse(
              fmt::format("joint {}'s stiffness came out {:.0f} N*m/rad, {:.2f} times "
                          "the nominal {:.0f} (limit {:g} times either way: "
                          "stiffness_ratio_max)",
                          j + 1, k, k / k0, k0, setup.stiffness_ratio_max));
      }
      const double kp = c.probe_stiffness_n_per_m, kp0 = rec.nominal_probe_stiffness_n_per_m;
      if (!(kp > 0.0) || kp > kp0 * setup.stiffness_ratio_max ||
          kp < kp0 / setup.stiffness_ratio_max)
        return refuse(
            fmt::format("the probe's stiffness came out {:.0f} N/m against the nominal "
                        "{:.0f} (limit {:g} times either way: stiffness_ratio_max)",
                        kp, kp0, setup.stiffness_ratio_max));
      rec.stiffness_nm_per_rad = c.stiffness_nm_per_rad;
      rec.stiffness_sigma = c.stiffness_sigma;
      rec.probe_stiffness_n_per_m = kp;
      rec.probe_stiffness_sigma = c.probe_stiffness_sigma;
      rec.compliance_sum_m_per_n = c.compliance_sum_m_per_n;
      rec.compliance_sum_names = c.compliance_sum_names;
      rec.unidentifiable.insert(rec.unidentifiable.end(), c.unidentifiable.begin(),
                                c.unidentifiable.end());
      rec.warnings.insert(rec.warnings.end(), c.warnings.begin(), c.warnings.end());
      rec.condition_number = c.condition_number;
      z_friction_mu = c.z_friction_mu;
    }

    // The kinematic fit starts from the compliances just identified (or those in use).
    CalibrationRecord compliant = rec;
    compliant.zero_offset_rad.assign(nj, 0.0);
    compliant.origin_error_m.assign(nj, tracker::Vec3{});
    compliant.tool_offset_error_m = {};
    compliant.tip_radius_error_m = 0.0;
    compliant.dead_band_rad.assign(nj, 0.0);
    const tracker::ArmSpec with_c = model_of(compliant);
    calib::set_z_friction_offsets(with_c, z_friction_mu, job.groups);

    if (do_kinematics) {
      calib::KinematicOptions ko;
      // The artefact mismatch is judged here, on the fitted model, so it can name the solid.
      ko.residual_max_m = std::numeric_limits<double>::infinity();
      ko.condition_max = setup.condition_max;
      const calib::KinematicResult k = calib::fit_kinematics(with_c, job.solids, job.groups, ko);
      rec.condition_number = k.condition_number;
      if (!k.ok) return refuse(fmt::format("the kinematic fit failed: {}", k.message));
      if (!(k.condition_number <= setup.condition_max))
        return refuse(
            fmt::format("the kinematic fit's condition number is {:.3g}, above {:.3g} "
                        "(condition_max): the touches do not determine the parameters",
                        k.condition_number, setup.condition_max));
      const auto after = residuals(tracker::Kinematics(k.calibrated), job.solids, job.groups);
      // The bands found, for the messages.
      std::string bands;
      for (std::size_t j = 0; j < k.dead_band_rad.size(); ++j)
        if (k.dead_band_rad[j] != 0.0)
          bands += fmt::format("{}j{} {:.3f} +- {:.3f}", bands.empty() ? "" : ", ", j + 1,
                               k.dead_band_rad[j] * 180.0 / std::numbers::pi,
                               k.dead_band_sigma_rad[j] * 180.0 / std::numbers::pi);
      // The mismatch is judged on the model applied, the dead bands in it as the traces
      // compensate them.
      if (after.overall_rms_m > setup.residual_max_m) {
        std::size_t worst = 0;
        for (std::size_t s = 1; s < after.rms_m.size(); ++s)
          if (after.rms_m[s] > after.rms_m[worst]) worst = s;
        const auto c = vertex_mean(job.solids[worst]);
        return refuse(fmt::format(
            "artefact mismatch: the touches fit '{}' to {:.3f} mm RMS after calibration (the "
            "joints' dead bands modelled, deg: {}), far above the touch noise (limit {:.3f} mm: "
            "residual_max_mm); worst solid {} at ({:.1f}, {:.1f}) mm, {:.3f} mm RMS; check that "
            "the artefact placed is the one in the file, at its pose",
            rec.artefact, after.overall_rms_m * 1e3, bands.empty() ? "none" : bands,
            setup.residual_max_m * 1e3, worst + 1, c.x * 1e3, c.y * 1e3, after.rms_m[worst] * 1e3));
      }
      band_note = fmt::format(
          "; the joints' dead band (backlash, deg: {}) is in the model, compensated in traces",
          bands.empty() ? "none" : bands);
      rec.zero_offset_rad = k.zero_offset_rad;
      rec.zero_offset_sigma_rad = k.zero_offset_sigma_rad;
      rec.origin_error_m = k.origin_error_m;
      rec.tool_offset_error_m = k.tool_offset_error_m;
      rec.tip_radius_error_m = k.tip_radius_error_m;
      rec.dead_band_rad = k.dead_band_rad;
      rec.dead_band_sigma_rad = k.dead_band_sigma_rad;
      rec.residual_after_m = after.overall_rms_m;
      rec.unidentifiable.insert(rec.unidentifiable.end(), k.unidentifiable.begin(),
                                k.unidentifiable.end());
      rec.warnings.insert(rec.warnings.end(), k.warnings.begin(), k.warnings.end());
    } else {
      rec.residual_after_m =
          residuals(tracker::Kinematics(model_of(rec)), job.solids, job.groups).overall_rms_m;
    }

    if (pass + 1 < passes) calib::set_contact_normals(model_of(rec), job.solids, job.groups);
  }

  // Accepted: the whole record first, then the model built from it.
  rec.ok = true;
  rec.done = true;
  rec.duration_s = end_s - job.t0_s;
  std::string message = fmt::format(
      "calibrated ({}) by {} touches, {} readings in {:.0f} s: residual {:.3f} mm before, {:.3f} "
      "mm after",
      only_name(job.only), rec.touches, rec.readings, rec.duration_s, rec.residual_before_m * 1e3,
      rec.residual_after_m * 1e3);
  if (do_compliance)
    message +=
        fmt::format("; the wall's friction in z (unmeasured, modelled) {:.2f}", z_friction_mu);
  message += band_note;
  if (!rec.unidentifiable.empty())
    message += fmt::format("; not identifiable (kept near nominal by their priors): {}",
                           names(rec.unidentifiable));
  rec.message = message;
  return std::nullopt;
}

}  // namespace contourd::daemon::api
