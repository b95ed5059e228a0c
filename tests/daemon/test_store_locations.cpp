// The store's location records: written and read back whole (pose, sigma, determined
// components, alternatives, touches with their joints), listed per reference newest first
// without touches, gone with their reference, ended when a previous run left them unfinished,
// and a version-1 database migrated without losing its contours.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <string>

#include "contourd/daemon/store.hpp"

namespace fs = std::filesystem;
using namespace contourd::daemon;

namespace {

fs::path fresh_dir(const std::string& name) {
  const fs::path d =
      fs::temp_directory_path() / ("contourd-loc-" + name + "-" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

std::int64_t closed_contour(Store& s, const std::string& name) {
  ContourMeta m;
  m.name = name;
  m.joint_count = 3;
  const auto id = s.create_contour(m);
  s.finish_contour(id, true, true, 0, "", 1.0);
  return id;
}

LocationTouch touch(double x_m, double y_m, double residual_m, bool found = true) {
  LocationTouch t;
  t.found = found;
  t.x_m = x_m;
  t.y_m = y_m;
  t.fx_n = -1.5 * x_m;
  t.fy_n = 2.0 + y_m;
  t.residual_m = residual_m;
  t.q_rad.n = 3;
  t.q_rad.v[0] = x_m + 0.1;
  t.q_rad.v[1] = -y_m;
  t.q_rad.v[2] = 0.75;
  return t;
}

}  // namespace

TEST(StoreLocations, RoundTripARecordWithItsTouchesAndReplaceIt) {
  const auto dir = fresh_dir("roundtrip");
  Store s((dir / "c.db").string());
  const auto ref = closed_contour(s, "casting-a");

  LocationRecord l;
  l.reference_id = ref;
  l.created_unix_ms = 1700000000123;
  l.message = "touching";
  l.touches = {touch(0.03, 0.01, 1e-5), touch(-0.02, 0.04, -2e-5, false)};
  const auto id = s.add_location(l);
  EXPECT_GT(id, 0);

  auto got = s.get_location(id);
  ASSERT_TRUE(got);
  EXPECT_EQ(got->id, id);
  EXPECT_EQ(got->reference_id, ref);
  EXPECT_EQ(got->created_unix_ms, 1700000000123);
  EXPECT_FALSE(got->done);
  EXPECT_FALSE(got->ok);
  EXPECT_EQ(got->message, "touching");
  EXPECT_EQ(got->calibration, "none");
  EXPECT_EQ(got->method, "touches");
  ASSERT_EQ(got->touches.size(), 2U);
  EXPECT_TRUE(got->touches[0].found);
  EXPECT_FALSE(got->touches[1].found);
  EXPECT_EQ(got->touches[1].x_m, -0.02);
  EXPECT_EQ(got->touches[1].fy_n, 2.04);
  EXPECT_EQ(got->touches[1].residual_m, -2e-5);
  ASSERT_EQ(got->touches[1].q_rad.n, 3U);
  EXPECT_EQ(got->touches[1].q_rad.v[1], -0.04);

  // The finished record replaces the one in progress, touches included.
  l.id = id;
  l.done = true;
  l.ok = true;
  l.message = "located";
  l.pose = {0.012, -0.007, 0.2};
  l.sigma_x_m = 1e-5;
  l.sigma_y_m = 2e-5;
  l.sigma_theta_rad = 3e-4;
  l.theta_determined = false;
  l.residual_rms_m = 1.5e-5;
  l.duration_s = 12.5;
  l.method = "trace+registration";
  l.trace_id = 42;
  l.alternatives = {{0.1, 0.2, 1.5707963}, {-0.1, 0.0, 3.14159}};
  l.touches.push_back(touch(0.0, -0.05, 3e-6));
  EXPECT_TRUE(s.update_location(l));
  got = s.get_location(id);
  ASSERT_TRUE(got);
  EXPECT_TRUE(got->done);
  EXPECT_TRUE(got->ok);
  EXPECT_EQ(got->message, "located");
  EXPECT_EQ(got->pose.x_m, 0.012);
  EXPECT_EQ(got->pose.y_m, -0.007);
  EXPECT_EQ(got->pose.theta_rad, 0.2);
  EXPECT_EQ(got->sigma_y_m, 2e-5);
  EXPECT_EQ(got->sigma_theta_rad, 3e-4);
  EXPECT_TRUE(got->x_determined);
  EXPECT_FALSE(got->theta_determined);
  EXPECT_EQ(got->residual_rms_m, 1.5e-5);
  EXPECT_EQ(got->duration_s, 12.5);
  EXPECT_EQ(got->method, "trace+registration");
  EXPECT_EQ(got->trace_id, 42);
  ASSERT_EQ(got->alternatives.size(), 2U);
  EXPECT_EQ(got->alternatives[0].theta_rad, 1.5707963);
  EXPECT_EQ(got->alternatives[1].x_m, -0.1);
  ASSERT_EQ(got->touches.size(), 3U);
  EXPECT_EQ(got->touches[2].y_m, -0.05);

  l.id = id + 100;
  EXPECT_FALSE(s.update_location(l));
  EXPECT_FALSE(s.get_location(id + 100));
}

TEST(StoreLocations, ListsPerReferenceNewestFirstWithoutTouchesAndGoWithTheReference) {
  const auto dir = fresh_dir("list");
  Store s((dir / "c.db").string());
  const auto a = closed_contour(s, "a");
  const auto b = closed_contour(s, "b");
  std::vector<std::int64_t> of_a;
  for (int i = 0; i < 3; ++i) {
    LocationRecord l;
    l.reference_id = a;
    l.touches = {touch(0.01 * i, 0.0, 0.0)};
    of_a.push_back(s.add_location(l));
    LocationRecord m;
    m.reference_id = b;
    (void)s.add_location(m);
  }
  EXPECT_EQ(s.count_locations(a), 3U);
  EXPECT_EQ(s.count_locations(0), 6U);
  const auto page = s.list_locations(a, 1, 5);
  ASSERT_EQ(page.size(), 2U);
  EXPECT_EQ(page[0].id, of_a[1]);
  EXPECT_EQ(page[1].id, of_a[0]);
  EXPECT_TRUE(page[0].touches.empty());
  const auto all = s.list_locations(0, 0, 100);
  ASSERT_EQ(all.size(), 6U);
  EXPECT_GT(all.front().id, all.back().id);

  EXPECT_TRUE(s.remove(a));
  EXPECT_EQ(s.count_locations(a), 0U);
  EXPECT_FALSE(s.get_location(of_a[2]));
  EXPECT_EQ(s.count_locations(b), 3U);

  // A location needs a stored reference.
  LocationRecord orphan;
  orphan.reference_id = a;
  EXPECT_THROW((void)s.add_location(orphan), std::runtime_error);
}

TEST(StoreLocations, UnfinishedLocationsOfAPreviousRunAreEndedRefused) {
  const auto dir = fresh_dir("interrupt");
  const auto path = (dir / "c.db").string();
  std::int64_t unfinished = 0, finished = 0;
  {
    Store s(path);
    const auto ref = closed_contour(s, "r");
    LocationRecord l;
    l.reference_id = ref;
    unfinished = s.add_location(l);
    l.done = true;
    l.ok = true;
    l.message = "located";
    finished = s.add_location(l);
  }
  Store s(path);
  EXPECT_EQ(s.mark_locations_interrupted(), 1);
  const auto got = s.get_location(unfinished);
  ASSERT_TRUE(got);
  EXPECT_TRUE(got->done);
  EXPECT_FALSE(got->ok);
  EXPECT_NE(got->message.find("interrupted"), std::string::npos) << got->message;
  EXPECT_EQ(s.get_location(finished)->message, "located");
  EXPECT_EQ(s.mark_locations_interrupted(), 0);
}

TEST(StoreLocations, AVersionOneDatabaseIsMigratedKeepingItsContours) {
  const auto dir = fresh_dir("migrate");
  const auto path = (dir / "c.db").string();
  std::int64_t id = 0;
  {
    Store s(path);
    id = closed_contour(s, "old");
  }
  // Back to the first schema behind the store's back.
  const std::string cmd = "sqlite3 '" + path +
                          "' 'DROP TABLE location_touches; DROP TABLE locations; "
                          "ALTER TABLE contours DROP COLUMN force_drift_x_n; "
                          "ALTER TABLE contours DROP COLUMN force_drift_y_n; "
                          "DROP TABLE calibrations; DROP TABLE settings; "
                          "ALTER TABLE contours DROP COLUMN calibration; PRAGMA user_version = 1'";
  if (std::system(cmd.c_str()) != 0) GTEST_SKIP() << "sqlite3 command-line tool not available";
  Store s(path);
  EXPECT_EQ(s.schema_version(), Store::kSchemaVersion);
  ASSERT_TRUE(s.get(id));
  EXPECT_EQ(s.get(id)->name, "old");
  LocationRecord l;
  l.reference_id = id;
  EXPECT_GT(s.add_location(l), 0);
  fs::remove_all(dir);
}
