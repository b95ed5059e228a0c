// The stored calibrations through the built contourd on the simulated cell: the records are put
// in the database before the daemon starts (the procedure that makes them is tested on its
// own); the daemon activates the stored active one at start, lists and shows them, makes an ok
// one of its own backend active (a refused, interrupted or other backend's one, and any change
// while the arm moves, are refused naming why), goes back to nominal, records the model in use
// with each contour, and keeps the choice across a restart.
#include <gtest/gtest.h>
#include <sqlite3.h>

#include <cmath>

#include "contourd/daemon/arm_models.hpp"
#include "contourd/daemon/store.hpp"
#include "contourd/tracker/kinematics.hpp"
#include "harness.hpp"

using namespace contourd::test;
using contourd::daemon::CalibrationRecord;
using contourd::daemon::Store;

namespace {

struct Ids {
  std::int64_t ok = 0, refused = 0, hardware = 0, running = 0;
};

CalibrationRecord accepted(const std::string& backend) {
  const auto arm = contourd::tracker::default_arm();
  CalibrationRecord r;
  r.created_unix_ms = 1700000000000;
  r.done = true;
  r.ok = true;
  r.message = "calibrated";
  r.artefact = "calibration-plate.json";
  r.backend = backend;
  for (const auto& j : arm.joints) {
    r.nominal_stiffness_nm_per_rad.push_back(j.stiffness_nm_per_rad);
    r.stiffness_nm_per_rad.push_back(j.stiffness_nm_per_rad * 1.05);
    r.stiffness_sigma.push_back(j.stiffness_nm_per_rad * 0.01);
    r.zero_offset_rad.push_back(0.0);
  }
  r.tip_radius_error_m = 0.00001;
  r.tool_offset_error_m = {0.001, 0.0, 0.0};  // the tip 1 mm along the last link's x axis
  r.residual_before_m = 0.0003;
  r.residual_after_m = 0.00001;
  r.condition_number = 120.0;
  r.unidentifiable = {"stiffness_j5"};
  return r;
}

Ids put_records(const std::string& db_path) {
  Store s(db_path);
  Ids ids;
  ids.ok = s.create_calibration(accepted("sim"));
  CalibrationRecord refused = accepted("sim");
  refused.ok = false;
  refused.message = "residual 1.9 mm against 0.01 mm of noise: the artefact does not match";
  ids.refused = s.create_calibration(refused);
  ids.hardware = s.create_calibration(accepted("hardware"));
  CalibrationRecord running = accepted("sim");
  running.done = false;
  running.ok = false;
  running.message = "touching";
  ids.running = s.create_calibration(running);
  s.set_active_calibration(ids.ok);
  return ids;
}

v1::Response use(Client& c, std::int64_t id) {
  v1::Request r;
  r.mutable_use_calibration()->set_id(static_cast<std::uint64_t>(id));
  return c.call(r);
}

v1::Response get(Client& c, std::int64_t id) {
  v1::Request r;
  r.mutable_get_calibration()->set_id(static_cast<std::uint64_t>(id));
  return c.call(r);
}

v1::Response clear(Client& c) {
  v1::Request r;
  r.mutable_clear_calibration();
  return c.call(r);
}

class DaemonCalibration : public DaemonTest {};

}  // namespace

TEST_F(DaemonCalibration, ListsShowsUsesAndClearsStoredCalibrations) {
  const fs::path dir = make_temp_dir("calib");
  // The store the daemon will open, written first (it migrates and takes it as it is).
  const Ids ids = put_records((dir / "contours.db").string());
  // Real time: the trace below is still running when the model change is asked for.
  Daemon::Options real_time;
  real_time.sim_speed = "1";
  daemon_ = std::make_unique<Daemon>(dir, real_time);
  Client c(daemon_->socket_path());

  EXPECT_EQ(c.status().calibration_id(), static_cast<std::uint64_t>(ids.ok))
      << "the stored active calibration is the model in use from the start";
  EXPECT_NE(daemon_->log_text().find("arm model: calibration " + std::to_string(ids.ok)),
            std::string::npos);
  auto r = get(c, 0);
  ASSERT_TRUE(r.has_calibration()) << r.DebugString();
  EXPECT_EQ(r.calibration().id(), static_cast<std::uint64_t>(ids.ok));
  EXPECT_TRUE(r.calibration().active());
  EXPECT_TRUE(r.calibration().ok());
  ASSERT_EQ(r.calibration().stiffness_n_m_per_rad_size(),
            r.calibration().nominal_stiffness_n_m_per_rad_size());
  EXPECT_NEAR(r.calibration().stiffness_n_m_per_rad(0),
              1.05 * r.calibration().nominal_stiffness_n_m_per_rad(0), 1e-9);
  EXPECT_NEAR(r.calibration().residual_after_mm(), 0.01, 1e-12);
  EXPECT_NEAR(r.calibration().tip_radius_error_mm(), 0.01, 1e-12);
  ASSERT_EQ(r.calibration().unidentifiable_size(), 1);
  EXPECT_EQ(r.calibration().unidentifiable(0), "stiffness_j5");

  v1::Request list;
  list.mutable_list_calibrations();
  r = c.call(list);
  ASSERT_TRUE(r.has_calibrations()) << r.DebugString();
  EXPECT_EQ(r.calibrations().total(), 4U);
  EXPECT_EQ(r.calibrations().active_id(), static_cast<std::uint64_t>(ids.ok));
  ASSERT_EQ(r.calibrations().calibrations_size(), 4);
  EXPECT_EQ(r.calibrations().calibrations(0).id(), static_cast<std::uint64_t>(ids.running))
      << "newest first";
  EXPECT_EQ(r.calibrations().calibrations(3).id(), static_cast<std::uint64_t>(ids.ok));
  for (const auto& k : r.calibrations().calibrations())
    EXPECT_EQ(k.active(), k.id() == static_cast<std::uint64_t>(ids.ok)) << k.id();
  list.mutable_list_calibrations()->set_limit(5000);
  r = c.call(list);
  ASSERT_TRUE(r.has_error());
  EXPECT_EQ(r.error().code(), v1::Error::INVALID_ARGUMENT);
  EXPECT_EQ(r.error().field(), "list_calibrations.limit");

  r = get(c, 99);
  ASSERT_TRUE(r.has_error());
  EXPECT_EQ(r.error().code(), v1::Error::NOT_FOUND);

  // Changing the model needs the lease.
  r = use(c, ids.ok);
  ASSERT_TRUE(r.has_error());
  EXPECT_EQ(r.error().code(), v1::Error::NOT_LEASE_HOLDER);
  ASSERT_TRUE(c.acquire().has_control());

  r = use(c, ids.refused);
  ASSERT_TRUE(r.has_error());
  EXPECT_EQ(r.error().code(), v1::Error::INVALID_ARGUMENT);
  EXPECT_NE(r.error().message().find("was refused"), std::string::npos) << r.error().message();
  EXPECT_NE(r.error().message().find("does not match"), std::string::npos) << r.error().message();
  r = use(c, ids.hardware);
  ASSERT_TRUE(r.has_error());
  EXPECT_EQ(r.error().code(), v1::Error::INVALID_ARGUMENT);
  EXPECT_NE(r.error().message().find("hardware backend"), std::string::npos) << r.error().message();
  // Left unfinished by "the previous run": ended refused at the start.
  r = use(c, ids.running);
  ASSERT_TRUE(r.has_error());
  EXPECT_EQ(r.error().code(), v1::Error::INVALID_ARGUMENT);
  EXPECT_NE(r.error().message().find("interrupted"), std::string::npos) << r.error().message();
  r = use(c, 99);
  ASSERT_TRUE(r.has_error());
  EXPECT_EQ(r.error().code(), v1::Error::NOT_FOUND);
  EXPECT_EQ(c.status().calibration_id(), static_cast<std::uint64_t>(ids.ok))
      << "a refusal changes nothing";

  // A contour records the model it was traced with; while it moves the model stays.
  v1::Request start;
  start.mutable_start_trace()->set_name("calibrated");
  r = c.call(start);
  ASSERT_TRUE(r.has_trace_started()) << r.DebugString();
  const auto traced = r.trace_started().contour_id();
  EXPECT_EQ(contour_info(c, traced).calibration(), "cal-" + std::to_string(ids.ok));
  bool moving = false;
  (void)wait_status(
      c, [](const v1::Status& s) { return s.activity() == v1::ACTIVITY_TRACING; }, 30.0, &moving);
  ASSERT_TRUE(moving);
  r = clear(c);
  ASSERT_TRUE(r.has_error());
  EXPECT_EQ(r.error().code(), v1::Error::BUSY);
  EXPECT_NE(r.error().message().find("tracing"), std::string::npos) << r.error().message();
  v1::Request abort;
  abort.mutable_abort();
  ASSERT_TRUE(c.call(abort).has_ack());
  bool idle = false;
  (void)wait_status(
      c,
      [&](const v1::Status& s) {
        return s.activity() == v1::ACTIVITY_IDLE && !contour_info(c, traced).in_progress();
      },
      120.0, &idle);
  ASSERT_TRUE(idle);

  r = clear(c);
  ASSERT_TRUE(r.has_ack()) << r.DebugString();
  EXPECT_EQ(c.status().calibration_id(), 0U);
  r = get(c, 0);
  ASSERT_TRUE(r.has_error());
  EXPECT_EQ(r.error().code(), v1::Error::NOT_FOUND) << "no calibration is active";
  r = c.call(start);
  ASSERT_TRUE(r.has_trace_started()) << r.DebugString();
  EXPECT_EQ(contour_info(c, r.trace_started().contour_id()).calibration(), "none");
  ASSERT_TRUE(c.call(abort).has_ack());
  (void)wait_status(
      c, [](const v1::Status& s) { return s.activity() == v1::ACTIVITY_IDLE; }, 120.0, &idle);
  ASSERT_TRUE(idle);

  // The tracker thread takes the model: the measured tip it reports is the used model's
  // forward kinematics of the joints in the same status (the nominal one's before).
  const contourd::tracker::Kinematics nominal_kin(contourd::tracker::default_arm());
  const contourd::tracker::Kinematics calibrated_kin(
      contourd::daemon::calibrated_arm(contourd::tracker::default_arm(), accepted("sim")));
  const auto off_model_mm = [](const contourd::tracker::Kinematics& k, const v1::Status& s) {
    contourd::tracker::JointVector q;
    q.n = static_cast<std::size_t>(s.joint_q_rad_size());
    for (std::size_t j = 0; j < q.n; ++j) q.v[j] = s.joint_q_rad(static_cast<int>(j));
    const auto tip = k.tip_position(q);
    return std::hypot(s.tip_x_mm() - tip.x * 1e3, s.tip_y_mm() - tip.y * 1e3,
                      s.tip_z_mm() - tip.z * 1e3);
  };
  EXPECT_LT(off_model_mm(nominal_kin, c.status()), 1e-6);
  EXPECT_GT(off_model_mm(calibrated_kin, c.status()), 0.9);
  r = use(c, ids.ok);
  ASSERT_TRUE(r.has_calibration()) << r.DebugString();
  EXPECT_TRUE(r.calibration().active());
  bool taken = false;
  (void)wait_status(
      c, [&](const v1::Status& s) { return off_model_mm(calibrated_kin, s) < 1e-6; }, 10.0, &taken);
  EXPECT_TRUE(taken);
  EXPECT_EQ(c.status().calibration_id(), static_cast<std::uint64_t>(ids.ok));

  // The choice survives a restart.
  c.close();
  ASSERT_EQ(daemon_->stop(), 0) << daemon_->log_text();
  daemon_ = std::make_unique<Daemon>(dir);
  Client again(daemon_->socket_path());
  EXPECT_EQ(again.status().calibration_id(), static_cast<std::uint64_t>(ids.ok));
}

// The model's store write runs on the store worker: while it waits for a database another
// process holds locked, the I/O thread goes on answering. Run on the I/O thread, the write would
// hold every client up until the lock went or SQLite's busy timeout (5 s) gave up, and the
// status below would come after ClearCalibration's answer.
TEST_F(DaemonCalibration, TheIoThreadAnswersWhileAStoreWriteWaitsForALockedDatabase) {
  const fs::path dir = make_temp_dir("calib-locked");
  const Ids ids = put_records((dir / "contours.db").string());
  daemon_ = std::make_unique<Daemon>(dir);
  Client holder(daemon_->socket_path());
  Client other(daemon_->socket_path());
  ASSERT_TRUE(holder.acquire().has_control());
  ASSERT_EQ(other.status().calibration_id(), static_cast<std::uint64_t>(ids.ok));

  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(daemon_->db_path().c_str(), &db), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(db, "BEGIN IMMEDIATE", nullptr, nullptr, nullptr), SQLITE_OK)
      << sqlite3_errmsg(db);  // the write lock: the daemon's writes wait for it
  v1::Request clear_req;
  clear_req.set_request_id(7);
  clear_req.mutable_clear_calibration();
  holder.send(clear_req);
  // Answered while the clear waits on the worker (the model is already the nominal one: the
  // record of the choice is what waits).
  const v1::Status during = other.status();
  EXPECT_EQ(during.activity(), v1::ACTIVITY_IDLE);
  EXPECT_FALSE(holder.recv(0.05)) << "ClearCalibration was answered while the database was "
                                     "locked: its write did not wait, or the status waited for it";
  ASSERT_EQ(sqlite3_exec(db, "ROLLBACK", nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_close(db);
  const auto answer = holder.recv(30.0);
  ASSERT_TRUE(answer && answer->has_response());
  EXPECT_EQ(answer->response().request_id(), 7U);
  if (answer->response().has_error())
    // Only if this machine took longer than SQLite's busy timeout over the status above.
    EXPECT_NE(answer->response().error().message().find("locked"), std::string::npos)
        << answer->response().DebugString();
  else
    EXPECT_TRUE(answer->response().has_ack()) << answer->response().DebugString();
}
