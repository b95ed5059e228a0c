// The store's calibration records (written and read back whole, replaced, listed newest first,
// ended when a previous run left them unfinished), the active calibration kept across opens,
// the calibration a contour was recorded with, a version-2 database migrated without losing
// anything; and the arm models a record makes active.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <string>

#include "contourd/daemon/arm_models.hpp"
#include "contourd/daemon/store.hpp"
#include "contourd/tracker/kinematics.hpp"

namespace fs = std::filesystem;
using namespace contourd::daemon;
using contourd::tracker::Vec3;

namespace {

fs::path fresh_dir(const std::string& name) {
  const fs::path d =
      fs::temp_directory_path() / ("contourd-cal-" + name + "-" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

// A record with every field set to something distinct.
CalibrationRecord full_record() {
  CalibrationRecord r;
  r.created_unix_ms = 1700000000456;
  r.done = true;
  r.ok = true;
  r.message = "calibrated: 36 touches";
  r.artefact = "calibration-plate.json";
  r.backend = "sim";
  r.only = 2;
  r.nominal_stiffness_nm_per_rad = {1000, 1000, 800};
  r.stiffness_nm_per_rad = {950.5, 1040.25, 812.0};
  r.stiffness_sigma = {12.5, 20.0, 31.0};
  r.nominal_probe_stiffness_n_per_m = 20000;
  r.probe_stiffness_n_per_m = 18750;
  r.probe_stiffness_sigma = 410;
  r.zero_offset_rad = {0.001, -0.0025, 0.0};
  r.zero_offset_sigma_rad = {1e-5, 2e-5, 3e-5};
  r.origin_error_m = {Vec3{0.0001, -0.0002, 0.0}, Vec3{0.0, 0.0003, 0.0}, Vec3{-0.0004, 0, 0}};
  r.tool_offset_error_m = Vec3{0.00005, -0.00006, 0.0};
  r.tip_radius_error_m = 0.00002;
  r.condition_number = 345.5;
  r.residual_before_m = 0.00031;
  r.residual_after_m = 0.000012;
  r.unidentifiable = {"stiffness_j5", "zero_offset_j2", "origin_error_j3"};
  r.warnings = {"tip_radius is poorly determined"};
  r.compliance_sum_m_per_n = {1.5e-6};
  r.compliance_sum_names = {"stiffness_j2+stiffness_j3"};
  r.duration_s = 212.5;
  r.touches = 36;
  r.readings = 180;
  r.force_drift_n = {0.012, -0.034};
  r.dead_band_rad = {0.0009, 0.0014, 0.0};
  r.dead_band_sigma_rad = {7e-5, 3e-4, 0.0};
  return r;
}

void expect_same(const CalibrationRecord& a, const CalibrationRecord& b) {
  EXPECT_EQ(a.created_unix_ms, b.created_unix_ms);
  EXPECT_EQ(a.done, b.done);
  EXPECT_EQ(a.ok, b.ok);
  EXPECT_EQ(a.message, b.message);
  EXPECT_EQ(a.artefact, b.artefact);
  EXPECT_EQ(a.backend, b.backend);
  EXPECT_EQ(a.only, b.only);
  EXPECT_EQ(a.nominal_stiffness_nm_per_rad, b.nominal_stiffness_nm_per_rad);
  EXPECT_EQ(a.stiffness_nm_per_rad, b.stiffness_nm_per_rad);
  EXPECT_EQ(a.stiffness_sigma, b.stiffness_sigma);
  EXPECT_EQ(a.nominal_probe_stiffness_n_per_m, b.nominal_probe_stiffness_n_per_m);
  EXPECT_EQ(a.probe_stiffness_n_per_m, b.probe_stiffness_n_per_m);
  EXPECT_EQ(a.probe_stiffness_sigma, b.probe_stiffness_sigma);
  EXPECT_EQ(a.zero_offset_rad, b.zero_offset_rad);
  EXPECT_EQ(a.zero_offset_sigma_rad, b.zero_offset_sigma_rad);
  ASSERT_EQ(a.origin_error_m.size(), b.origin_error_m.size());
  for (std::size_t j = 0; j < a.origin_error_m.size(); ++j) {
    EXPECT_EQ(a.origin_error_m[j].x, b.origin_error_m[j].x) << j;
    EXPECT_EQ(a.origin_error_m[j].y, b.origin_error_m[j].y) << j;
    EXPECT_EQ(a.origin_error_m[j].z, b.origin_error_m[j].z) << j;
  }
  EXPECT_EQ(a.tool_offset_error_m.x, b.tool_offset_error_m.x);
  EXPECT_EQ(a.tool_offset_error_m.y, b.tool_offset_error_m.y);
  EXPECT_EQ(a.tool_offset_error_m.z, b.tool_offset_error_m.z);
  EXPECT_EQ(a.tip_radius_error_m, b.tip_radius_error_m);
  EXPECT_EQ(a.condition_number, b.condition_number);
  EXPECT_EQ(a.residual_before_m, b.residual_before_m);
  EXPECT_EQ(a.residual_after_m, b.residual_after_m);
  EXPECT_EQ(a.unidentifiable, b.unidentifiable);
  EXPECT_EQ(a.warnings, b.warnings);
  EXPECT_EQ(a.compliance_sum_m_per_n, b.compliance_sum_m_per_n);
  EXPECT_EQ(a.compliance_sum_names, b.compliance_sum_names);
  EXPECT_EQ(a.dead_band_rad, b.dead_band_rad);
  EXPECT_EQ(a.dead_band_sigma_rad, b.dead_band_sigma_rad);
  EXPECT_EQ(a.duration_s, b.duration_s);
  EXPECT_EQ(a.touches, b.touches);
  EXPECT_EQ(a.readings, b.readings);
  EXPECT_EQ(a.force_drift_n.x, b.force_drift_n.x);
  EXPECT_EQ(a.force_drift_n.y, b.force_drift_n.y);
}

}  // namespace

TEST(StoreCalibrations, RoundTripARecordWholeAndReplaceIt) {
  const auto dir = fresh_dir("roundtrip");
  Store s((dir / "c.db").string());
  CalibrationRecord started;
  started.created_unix_ms = 1700000000456;
  started.artefact = "calibration-plate.json";
  started.backend = "sim";
  started.message = "touching";
  const auto id = s.create_calibration(started);
  EXPECT_GT(id, 0);
  auto got = s.get_calibration(id);
  ASSERT_TRUE(got);
  EXPECT_EQ(got->id, id);
  EXPECT_FALSE(got->done);
  EXPECT_EQ(got->message, "touching");
  EXPECT_TRUE(got->stiffness_nm_per_rad.empty());

  CalibrationRecord done = full_record();
  done.id = id;
  s.update_calibration(done);
  got = s.get_calibration(id);
  ASSERT_TRUE(got);
  EXPECT_EQ(got->id, id);
  expect_same(*got, done);
  EXPECT_FALSE(s.get_calibration(id + 1));
  CalibrationRecord none = done;
  none.id = id + 7;
  EXPECT_THROW(s.update_calibration(none), std::runtime_error);
  fs::remove_all(dir);
}

TEST(StoreCalibrations, ListsNewestFirstKeepsTheHistoryAndTheActiveOneAcrossOpens) {
  const auto dir = fresh_dir("list");
  const auto path = (dir / "c.db").string();
  std::int64_t ids[3] = {};
  {
    Store s(path);
    EXPECT_EQ(s.active_calibration(), 0) << "a new store uses the nominal model";
    for (int i = 0; i < 3; ++i) {
      CalibrationRecord r = full_record();
      r.artefact = "plate-" + std::to_string(i);
      ids[i] = s.create_calibration(r);
    }
    s.set_active_calibration(ids[1]);
    EXPECT_EQ(s.active_calibration(), ids[1]);
  }
  Store s(path);
  EXPECT_EQ(s.active_calibration(), ids[1]);
  EXPECT_EQ(s.count_calibrations(), 3U);
  const auto all = s.list_calibrations(0, 10);
  ASSERT_EQ(all.size(), 3U);
  EXPECT_EQ(all[0].id, ids[2]);
  EXPECT_EQ(all[0].artefact, "plate-2");
  EXPECT_EQ(all[2].id, ids[0]);
  EXPECT_EQ(all[1].stiffness_nm_per_rad, full_record().stiffness_nm_per_rad);
  const auto page = s.list_calibrations(1, 1);
  ASSERT_EQ(page.size(), 1U);
  EXPECT_EQ(page[0].id, ids[1]);
  s.set_active_calibration(0);
  EXPECT_EQ(s.active_calibration(), 0);
  fs::remove_all(dir);
}

TEST(StoreCalibrations, UnfinishedCalibrationsOfAPreviousRunAreEndedRefused) {
  const auto dir = fresh_dir("interrupted");
  Store s((dir / "c.db").string());
  CalibrationRecord running;
  running.message = "touching";
  const auto left = s.create_calibration(running);
  const auto finished = s.create_calibration(full_record());
  EXPECT_EQ(s.mark_calibrations_interrupted(), 1);
  const auto got = s.get_calibration(left);
  ASSERT_TRUE(got);
  EXPECT_TRUE(got->done);
  EXPECT_FALSE(got->ok);
  EXPECT_NE(got->message.find("interrupted"), std::string::npos) << got->message;
  EXPECT_TRUE(s.get_calibration(finished)->ok);
  EXPECT_EQ(s.mark_calibrations_interrupted(), 0);
  fs::remove_all(dir);
}

TEST(StoreCalibrations, AContourKeepsTheCalibrationItWasRecordedWith) {
  const auto dir = fresh_dir("contour");
  Store s((dir / "c.db").string());
  ContourMeta m;
  m.name = "calibrated";
  m.joint_count = 3;
  m.calibration = "cal-4";
  const auto a = s.create_contour(m);
  ContourMeta n;
  n.name = "nominal";
  n.joint_count = 3;
  const auto b = s.create_contour(n);
  EXPECT_EQ(s.get(a)->calibration, "cal-4");
  EXPECT_EQ(s.get(b)->calibration, "none");
  EXPECT_EQ(s.list(0, 10).at(1).calibration, "cal-4");
  fs::remove_all(dir);
}

TEST(StoreCalibrations, AVersionThreeDatabaseGainsTheDeadBandsItsCalibrationsHadNone) {
  const auto dir = fresh_dir("migrate3");
  const auto path = (dir / "c.db").string();
  std::int64_t old_id = 0;
  {
    Store s(path);
    old_id = s.create_calibration(full_record());
  }
  const std::string cmd = "sqlite3 '" + path +
                          "' 'ALTER TABLE calibrations DROP COLUMN dead_band_json; "
                          "ALTER TABLE calibrations DROP COLUMN dead_band_sigma_json; "
                          "PRAGMA user_version = 3'";
  if (std::system(cmd.c_str()) != 0) GTEST_SKIP() << "sqlite3 command-line tool not available";
  Store s(path);
  EXPECT_EQ(s.schema_version(), Store::kSchemaVersion);
  const auto old = s.get_calibration(old_id);
  ASSERT_TRUE(old);
  EXPECT_EQ(old->artefact, full_record().artefact);
  EXPECT_TRUE(old->dead_band_rad.empty()) << "stored before bands were kept: none";
  const auto fresh = s.get_calibration(s.create_calibration(full_record()));
  ASSERT_TRUE(fresh);
  EXPECT_EQ(fresh->dead_band_rad, full_record().dead_band_rad);
  fs::remove_all(dir);
}

TEST(StoreCalibrations, AVersionTwoDatabaseIsMigratedKeepingItsContoursAndLocations) {
  const auto dir = fresh_dir("migrate");
  const auto path = (dir / "c.db").string();
  std::int64_t contour = 0, location = 0;
  {
    Store s(path);
    ContourMeta m;
    m.name = "old";
    m.joint_count = 3;
    contour = s.create_contour(m);
    s.finish_contour(contour, true, true, 0, "", 2.0);
    LocationRecord l;
    l.reference_id = contour;
    l.message = "located";
    location = s.add_location(l);
  }
  // Back to the second schema behind the store's back.
  const std::string cmd =
      "sqlite3 '" + path +
      "' 'DROP TABLE calibrations; DROP TABLE settings; "
      "ALTER TABLE contours DROP COLUMN calibration; "
      "ALTER TABLE contours DROP COLUMN force_drift_x_n; "
      "ALTER TABLE contours DROP COLUMN force_drift_y_n; PRAGMA user_version = 2'";
  if (std::system(cmd.c_str()) != 0) GTEST_SKIP() << "sqlite3 command-line tool not available";
  Store s(path);
  EXPECT_EQ(s.schema_version(), Store::kSchemaVersion);
  ASSERT_TRUE(s.get(contour));
  EXPECT_EQ(s.get(contour)->name, "old");
  EXPECT_TRUE(s.get(contour)->closed);
  EXPECT_EQ(s.get(contour)->calibration, "none") << "traced before calibrations existed";
  ASSERT_TRUE(s.get_location(location));
  EXPECT_EQ(s.get_location(location)->message, "located");
  EXPECT_EQ(s.active_calibration(), 0);
  EXPECT_GT(s.create_calibration(full_record()), 0);
  fs::remove_all(dir);
}

// ---------------------------------------------------------------------------------------------

TEST(ArmModels, AnOkRecordBecomesTheActiveModelAndEveryModelStaysAlive) {
  const auto nominal = contourd::tracker::default_arm();
  ArmModels models(nominal);
  EXPECT_EQ(models.active_id(), 0);
  EXPECT_EQ(models.active_name(), "none");
  EXPECT_EQ(&models.active(), &models.nominal());
  const contourd::tracker::Kinematics* handed = nullptr;
  models.set_swap([&](const contourd::tracker::Kinematics& k, std::string&) {
    handed = &k;
    return true;
  });

  CalibrationRecord r;
  r.id = 7;
  r.done = true;
  r.ok = true;
  const std::size_t n = nominal.joints.size();
  for (std::size_t j = 0; j < n; ++j) {
    r.stiffness_nm_per_rad.push_back(nominal.joints[j].stiffness_nm_per_rad * (1.0 + 0.1 * j));
    r.origin_error_m.push_back(Vec3{0.0001 * static_cast<double>(j), 0.0, 0.0});
    r.zero_offset_rad.push_back(0.001 * static_cast<double>(j + 1));
    r.dead_band_rad.push_back(0.0002 * static_cast<double>(j));
  }
  r.probe_stiffness_n_per_m = nominal.probe_stiffness_n_per_m * 0.9;
  r.tool_offset_error_m = Vec3{0.0, 0.0002, 0.0};
  r.tip_radius_error_m = 0.00003;
  std::string why;
  ASSERT_TRUE(models.activate(r, why)) << why;
  EXPECT_EQ(models.active_id(), 7);
  EXPECT_EQ(models.active_name(), "cal-7");
  EXPECT_EQ(handed, &models.active()) << "the tracker thread gets the model made active";
  const auto& spec = models.active().spec();
  for (std::size_t j = 0; j < n; ++j) {
    EXPECT_DOUBLE_EQ(spec.joints[j].stiffness_nm_per_rad, r.stiffness_nm_per_rad[j]) << j;
    EXPECT_DOUBLE_EQ(spec.joints[j].origin_xyz_m.x,
                     nominal.joints[j].origin_xyz_m.x + r.origin_error_m[j].x)
        << j;
    EXPECT_DOUBLE_EQ(spec.joints[j].zero_offset_rad,
                     nominal.joints[j].zero_offset_rad + r.zero_offset_rad[j])
        << j;
    EXPECT_EQ(spec.joints[j].dead_band_rad, r.dead_band_rad[j]) << j;
  }
  EXPECT_DOUBLE_EQ(spec.probe_stiffness_n_per_m, r.probe_stiffness_n_per_m);
  EXPECT_DOUBLE_EQ(spec.tool_offset_m.y, nominal.tool_offset_m.y + 0.0002);
  EXPECT_DOUBLE_EQ(spec.tip_radius_m, nominal.tip_radius_m + 0.00003);
  EXPECT_DOUBLE_EQ(models.nominal().spec().tip_radius_m, nominal.tip_radius_m);

  // Back to nominal: the calibrated model the tracker thread may still point at stays valid.
  const contourd::tracker::Kinematics* calibrated = &models.active();
  ASSERT_TRUE(models.activate(CalibrationRecord{}, why)) << why;
  EXPECT_EQ(&models.active(), &models.nominal());
  EXPECT_EQ(models.active_name(), "none");
  EXPECT_DOUBLE_EQ(calibrated->spec().tip_radius_m, nominal.tip_radius_m + 0.00003);
}

TEST(ArmModels, ARefusedOrUnfinishedRecordOrABusyTrackerChangesNothing) {
  ArmModels models(contourd::tracker::default_arm());
  CalibrationRecord r;
  r.id = 3;
  r.done = true;
  r.ok = false;
  r.message = "residual 2.1 mm: the artefact does not match what was touched";
  std::string why;
  EXPECT_FALSE(models.activate(r, why));
  EXPECT_NE(why.find("refused"), std::string::npos) << why;
  EXPECT_NE(why.find("does not match"), std::string::npos) << why;
  r.ok = true;
  r.done = false;
  EXPECT_FALSE(models.activate(r, why));
  EXPECT_NE(why.find("still running"), std::string::npos) << why;
  r.done = true;
  r.stiffness_nm_per_rad = {1000.0};  // the arm has more joints
  EXPECT_FALSE(models.activate(r, why));
  EXPECT_NE(why.find("stiffness_nm_per_rad"), std::string::npos) << why;
  r.stiffness_nm_per_rad.clear();
  models.set_swap([](const contourd::tracker::Kinematics&, std::string& w) {
    w = "the arm is moving";
    return false;
  });
  EXPECT_FALSE(models.activate(r, why));
  EXPECT_EQ(why, "the arm is moving");
  EXPECT_EQ(models.active_id(), 0);
  EXPECT_EQ(&models.active(), &models.nominal());
}
