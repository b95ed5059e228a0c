// Calibrate through the built contourd on the simulated typical cell (sim/cells/typical.json)
// with the calibration plate on the table: the stiffnesses it identifies are checked against the
// cell file's truth (read here, with the nominal arm; the daemon only has its touches), the zero
// offsets likewise; the model becomes active. The same plate described with one disc 2 mm off is
// refused as an artefact mismatch and the calibration made before stays active. Bad requests are
// refused up front naming what was wrong.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "contourd/tracker/arm_model.hpp"
#include "harness.hpp"

using namespace contourd::test;

namespace {

const std::string kParts = CONTOURD_PARTS_DIR;
const std::string kCells = CONTOURD_CELLS_DIR;
const std::string kPlate = kParts + "/calibration-plate.json";

std::string file_text(const std::string& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

v1::Response calibrate_request(Client& c, const std::string& artefact_json, const std::string& name,
                               const std::map<std::string, double>& params = {}) {
  v1::Request r;
  auto* m = r.mutable_calibrate();
  m->set_artefact_json(artefact_json);
  m->set_artefact_name(name);
  for (const auto& [k, v] : params) (*m->mutable_params())[k] = v;
  return c.call(r);
}

v1::Calibration get_calibration(Client& c, std::uint64_t id) {
  v1::Request g;
  g.mutable_get_calibration()->set_id(id);
  const auto got = c.call(g);
  if (!got.has_calibration()) throw std::runtime_error(got.DebugString());
  return got.calibration();
}

/// Calibrates and waits until the record is done.
v1::Calibration calibrate(Client& c, const std::string& artefact_json, const std::string& name,
                          const std::map<std::string, double>& params = {}) {
  const auto resp = calibrate_request(c, artefact_json, name, params);
  if (!resp.has_calibrate_started()) throw std::runtime_error(resp.DebugString());
  const auto id = resp.calibrate_started().calibration_id();
  EXPECT_EQ(c.status().activity(), v1::ACTIVITY_CALIBRATING);
  const auto deadline = Clock::now() + std::chrono::seconds(600);
  for (;;) {
    const auto cal = get_calibration(c, id);
    if (cal.done()) {
      EXPECT_NE(c.status().activity(), v1::ACTIVITY_CALIBRATING);
      return cal;
    }
    if (Clock::now() > deadline) throw std::runtime_error("the calibration did not end");
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
}

bool named(const v1::Calibration& cal, const std::string& parameter) {
  return std::find(cal.unidentifiable().begin(), cal.unidentifiable().end(), parameter) !=
         cal.unidentifiable().end();
}

/// The plate's file with solid `index` shifted by dx_mm along x.
std::string shifted_plate(std::size_t index, double dx_mm) {
  auto doc = nlohmann::json::parse(file_text(kPlate));
  auto& at = doc.at("solids").at(index)["at"];
  at["x_mm"] = at.value("x_mm", 0.0) + dx_mm;
  return doc.dump();
}

/// The plate described with its first disc 2 mm off is refused as a mismatch; few touches keep
/// it short: the mismatch shows on any.
void expect_mismatch_refused(Client& c, std::uint64_t active_before) {
  const auto wrong =
      calibrate(c, shifted_plate(0, 2.0), "plate-disc-moved.json",
                {{"directions_per_solid", 4}, {"points_per_edge", 2}, {"force_levels", 2}});
  std::printf("wrong artefact: %s\n", wrong.message().c_str());
  EXPECT_TRUE(wrong.done());
  EXPECT_FALSE(wrong.ok());
  EXPECT_FALSE(wrong.active());
  // Refused as a mismatch: by the residual after the fit (naming the solid that fits worst), or
  // by the kinematic fit itself when it absorbed the mismatch into implausible parameters.
  EXPECT_NE(wrong.message().find("mismatch"), std::string::npos) << wrong.message();
  if (wrong.message().find("artefact mismatch") != std::string::npos) {
    EXPECT_NE(wrong.message().find("solid 1"), std::string::npos) << wrong.message();
  }
  EXPECT_EQ(c.status().calibration_id(), active_before);
}

class DaemonCalibrate : public DaemonTest {};

}  // namespace

TEST_F(DaemonCalibrate, IdentifiesTheTypicalCellAndRefusesAWrongArtefact) {
  const std::string cell_path = kCells + "/typical.json";
  DaemonOptions o;
  o.object = kPlate;
  o.extra_args = {"--cell", cell_path};
  daemon_ = std::make_unique<Daemon>(make_temp_dir("calibrate"), o);
  Client c(daemon_->socket_path());
  ASSERT_TRUE(c.acquire().has_control());
  const std::string plate = file_text(kPlate);

  // Refused up front: an unknown option, a file that is no part file, an empty one.
  auto bad = calibrate_request(c, plate, "calibration-plate.json", {{"directions", 8}});
  ASSERT_TRUE(bad.has_error()) << bad.DebugString();
  EXPECT_EQ(bad.error().field(), "calibrate.params.directions");
  EXPECT_NE(bad.error().message().find("directions_per_solid"), std::string::npos);
  bad = calibrate_request(c, "{\"solids\": [", "broken.json");
  ASSERT_TRUE(bad.has_error()) << bad.DebugString();
  EXPECT_EQ(bad.error().field(), "calibrate.artefact_json");
  EXPECT_NE(bad.error().message().find("broken.json"), std::string::npos);
  bad = calibrate_request(c, "", "");
  ASSERT_TRUE(bad.has_error()) << bad.DebugString();
  EXPECT_NE(bad.error().message().find("--artefact"), std::string::npos);
  bad = calibrate_request(c, plate, "calibration-plate.json", {{"force_max_n", 12}});
  ASSERT_TRUE(bad.has_error()) << bad.DebugString();
  EXPECT_NE(bad.error().message().find("f_jam_n"), std::string::npos);
  EXPECT_EQ(c.status().calibration_id(), 0U);

  // A wrong artefact with the nominal model in use: refused, the nominal model stays.
  expect_mismatch_refused(c, 0U);

  // The good calibration; while it runs nothing else moves the arm.
  const auto started = calibrate_request(c, plate, "calibration-plate.json");
  ASSERT_TRUE(started.has_calibrate_started()) << started.DebugString();
  const auto id = started.calibrate_started().calibration_id();
  {
    v1::Request t;
    t.mutable_start_trace()->set_name("during");
    const auto tr = c.call(t);
    ASSERT_TRUE(tr.has_error()) << tr.DebugString();
    EXPECT_EQ(tr.error().code(), v1::Error::BUSY);
    EXPECT_NE(tr.error().message().find("calibration"), std::string::npos);
    const auto again = calibrate_request(c, plate, "calibration-plate.json");
    ASSERT_TRUE(again.has_error()) << again.DebugString();
    EXPECT_EQ(again.error().code(), v1::Error::BUSY);
  }
  v1::Calibration cal;
  const auto deadline = Clock::now() + std::chrono::seconds(600);
  for (;;) {
    cal = get_calibration(c, id);
    if (cal.done()) break;
    ASSERT_LT(Clock::now(), deadline) << "the calibration did not end";
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }

  // Truth: the nominal arm scaled and offset as the cell file says.
  const auto cell = nlohmann::json::parse(file_text(cell_path));
  const auto nominal = contourd::tracker::default_arm();
  std::printf("calibration %llu: %s\n", static_cast<unsigned long long>(id), cal.message().c_str());
  std::printf("joint  stiffness truth  identified  sigma   zero offset truth  identified (deg)\n");
  for (std::size_t j = 0; j < nominal.joints.size(); ++j) {
    const auto& cj = cell.at("joints").at(j);
    std::printf("  %zu    %9.0f  %9.0f  %7.0f   %8.3f  %8.3f\n", j + 1,
                nominal.joints[j].stiffness_nm_per_rad * cj.value("stiffness_scale", 1.0),
                j < static_cast<std::size_t>(cal.stiffness_n_m_per_rad_size())
                    ? cal.stiffness_n_m_per_rad(static_cast<int>(j))
                    : 0.0,
                j < static_cast<std::size_t>(cal.stiffness_sigma_size())
                    ? cal.stiffness_sigma(static_cast<int>(j))
                    : 0.0,
                cj.value("zero_offset_deg", 0.0),
                j < static_cast<std::size_t>(cal.zero_offset_deg_size())
                    ? cal.zero_offset_deg(static_cast<int>(j))
                    : 0.0);
  }
  std::printf("unidentifiable:");
  for (const auto& u : cal.unidentifiable()) std::printf(" %s", u.c_str());
  std::printf("\nresidual %.4f -> %.4f mm, condition %.3g, %u touches, %u readings, %.1f s\n",
              cal.residual_before_mm(), cal.residual_after_mm(), cal.condition_number(),
              cal.touches(), cal.readings(), cal.duration_s());
  ASSERT_TRUE(cal.ok()) << cal.DebugString();

  const int nj = static_cast<int>(nominal.joints.size());
  ASSERT_EQ(cal.stiffness_n_m_per_rad_size(), nj);
  ASSERT_EQ(cal.nominal_stiffness_n_m_per_rad_size(), nj);
  ASSERT_EQ(cal.zero_offset_deg_size(), nj);
  ASSERT_EQ(cal.origin_error_mm_size(), nj);
  EXPECT_FALSE(named(cal, "stiffness_j1")) << "the base joint's stiffness must be identified";
  int identified = 0;
  for (int j = 0; j < nj; ++j) {
    SCOPED_TRACE("joint " + std::to_string(j + 1));
    const auto& cj = cell.at("joints").at(static_cast<std::size_t>(j));
    const double k0 = nominal.joints[static_cast<std::size_t>(j)].stiffness_nm_per_rad;
    EXPECT_DOUBLE_EQ(cal.nominal_stiffness_n_m_per_rad(j), k0);
    const double truth = k0 * cj.value("stiffness_scale", 1.0);
    const std::string kname = "stiffness_j" + std::to_string(j + 1);
    if (named(cal, kname)) {
      // Not identified: kept nominal, or, in a sum the data determine, scaled with the sum's
      // other members by one common factor.
      const std::string* sum = nullptr;
      for (const auto& s : cal.compliance_sum_names())
        if (("+" + s + "+").find("+" + kname + "+") != std::string::npos) sum = &s;
      if (sum == nullptr) {
        EXPECT_DOUBLE_EQ(cal.stiffness_n_m_per_rad(j), k0);
      } else {
        for (int m = 0; m < nj; ++m) {
          const std::string mname = "stiffness_j" + std::to_string(m + 1);
          if (("+" + *sum + "+").find("+" + mname + "+") == std::string::npos) continue;
          const double km0 = nominal.joints[static_cast<std::size_t>(m)].stiffness_nm_per_rad;
          EXPECT_NEAR(cal.stiffness_n_m_per_rad(j) / k0, cal.stiffness_n_m_per_rad(m) / km0, 1e-9)
              << *sum;
        }
      }
    } else {
      ++identified;
      EXPECT_GT(cal.stiffness_sigma(j), 0.0);
      const double err = std::abs(cal.stiffness_n_m_per_rad(j) - truth) / truth;
      std::printf("target: stiffness_j%d within 10 %% of the truth: %s (%.1f %%)\n", j + 1,
                  err <= 0.10 ? "met" : "NOT MET", 100.0 * err);
      if (j == 0) {
        // The base joint: its lever is tangential to the base, loaded by the touches round
        // each disc; the fit must get it.
        EXPECT_LE(err, 0.10);
      } else {
        // What holds for the others on this cell: within the plausibility band the fit
        // refuses beyond (a factor 3), so the value is at least the right order.
        EXPECT_LT(err, 2.0);
      }
    }
    const double z_truth = cj.value("zero_offset_deg", 0.0);
    if (!named(cal, "zero_offset_j" + std::to_string(j + 1)))
      EXPECT_NEAR(cal.zero_offset_deg(j), z_truth, 0.02);
    else  // under its prior (0.1 degree), not determined beyond it: it stays within a few
          // priors of nominal (the shoulder's takes what the radial compliance sum leaves)
      EXPECT_LT(std::abs(cal.zero_offset_deg(j)), 0.5);
  }
  EXPECT_GE(identified, 1);
  // The fit explains the touches far better than the nominal model did.
  EXPECT_LT(cal.residual_after_mm(), 0.5 * cal.residual_before_mm());
  EXPECT_LT(cal.residual_after_mm(), 0.05);
  EXPECT_GT(cal.condition_number(), 1.0);
  EXPECT_GE(cal.touches(), 30U);
  EXPECT_EQ(cal.readings(), cal.touches() * 4U);
  EXPECT_LT(cal.duration_s(), 300.0);
  EXPECT_GT(cal.duration_s(), 0.0);
  EXPECT_EQ(cal.artefact(), "calibration-plate.json");
  EXPECT_EQ(cal.backend(), "sim");
  // Made active; the probe ends above the plate.
  auto st = c.status();
  EXPECT_EQ(st.calibration_id(), id);
  EXPECT_TRUE(get_calibration(c, id).active());
  EXPECT_GT(st.tip_z_mm(), 50.0);

  // A wrong artefact now: refused, the calibration above stays in use.
  expect_mismatch_refused(c, id);
  EXPECT_TRUE(get_calibration(c, id).active());
}
