// The cell's workspace box ([safety] x_min_m .. z_max_m) on the built contourd and its simulated
// cell: a trace of square-60 whose walk would cross the box's edge is held inside it, faults
// FAULT_WORKSPACE with the box's message in the status and the stored contour, ends still and
// risen inside the box, the daemon keeps serving, and after a reset a trace of the part moved
// to fit inside the box closes. Every stored point's joints (FK of the default arm, the model
// the daemon runs on) and every status tip read lie inside the box.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <string>
#include <vector>

#include "contourd/tracker/arm_model.hpp"
#include "contourd/tracker/kinematics.hpp"
#include "harness.hpp"

using namespace contourd::test;

namespace {

// square-60 stands at the table centre (|x|, |y| <= 30 mm); from the left the probe walks +y up
// its left wall, so y_max 20 mm is crossed about 20 mm into the trace.
constexpr double kYMaxMm = 20.0;
// The measured tip lags and rings a little behind the command sent (the ODE cell's servo).
constexpr double kMeasuredSlackMm = 0.5;

v1::Response start_trace(Client& c, double x_mm, double y_mm, const std::string& name) {
  v1::Request r;
  r.mutable_start_trace()->set_name(name);
  r.mutable_start_trace()->set_start_x_mm(x_mm);
  r.mutable_start_trace()->set_start_y_mm(y_mm);
  // 10 mm/s along the part: a second or two of wall time to see it walk.
  (*r.mutable_start_trace()->mutable_params())["tangential_speed_m_s"] = 0.010;
  return c.call(r);
}

std::vector<v1::ContourPoint> all_points(Client& c, std::uint64_t id) {
  std::vector<v1::ContourPoint> out;
  for (std::uint32_t offset = 0;;) {
    v1::Request r;
    r.mutable_get_contour()->set_id(id);
    r.mutable_get_contour()->set_offset(offset);
    r.mutable_get_contour()->set_limit(2000);
    const auto resp = c.call(r);
    if (!resp.has_contour()) throw std::runtime_error(resp.DebugString());
    for (const auto& p : resp.contour().points()) out.push_back(p);
    offset += static_cast<std::uint32_t>(resp.contour().points_size());
    if (!resp.contour().more()) return out;
  }
}

/// Polls the status until the contour `id` is stored finished and the tracker rests; the
/// largest status tip y seen meanwhile goes to `max_tip_y_mm`.
v1::ContourInfo wait_end(Client& c, std::uint64_t id, double& max_tip_y_mm) {
  const auto deadline = Clock::now() + std::chrono::seconds(120);
  for (;;) {
    const auto s = c.status();
    max_tip_y_mm = std::max(max_tip_y_mm, s.tip_y_mm());
    const auto info = contour_info(c, id);
    if (!info.in_progress() &&
        (s.activity() == v1::ACTIVITY_IDLE || s.activity() == v1::ACTIVITY_FAULT))
      return info;
    if (Clock::now() > deadline) throw std::runtime_error("no end: " + s.DebugString());
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
}

/// The joints unchanged over 0.25 s of tracker time, resting: the status then.
v1::Status wait_still(Client& c) {
  const auto deadline = Clock::now() + std::chrono::seconds(60);
  for (;;) {
    const auto a = c.status();
    const auto b = wait_status(
        c, [&](const v1::Status& s) { return s.tracker_time_s() >= a.tracker_time_s() + 0.25; },
        60.0);
    bool same = a.joint_q_rad_size() == b.joint_q_rad_size() && a.joint_q_rad_size() > 0;
    for (int j = 0; same && j < a.joint_q_rad_size(); ++j)
      same = std::fabs(a.joint_q_rad(j) - b.joint_q_rad(j)) <= 1e-6;
    const bool resting = b.activity() == v1::ACTIVITY_IDLE || b.activity() == v1::ACTIVITY_FAULT;
    if (same && resting) return b;
    if (Clock::now() > deadline) {
      ADD_FAILURE() << "the arm did not come to rest: " << b.DebugString();
      return b;
    }
  }
}

/// The largest FK tip y (mm) of the stored points' joints.
double max_fk_y_mm(const std::vector<v1::ContourPoint>& pts) {
  static const contourd::tracker::Kinematics arm(contourd::tracker::default_arm());
  double y_mm = -1e9;
  for (const auto& p : pts) {
    contourd::tracker::JointVector q;
    q.n = static_cast<std::size_t>(p.q_rad_size());
    for (int j = 0; j < p.q_rad_size(); ++j) q[static_cast<std::size_t>(j)] = p.q_rad(j);
    y_mm = std::max(y_mm, arm.tip_position(q).y * 1e3);
  }
  return y_mm;
}

class WorkspaceBox : public DaemonTest {};

TEST_F(WorkspaceBox, ATraceThatWouldCrossTheBoxIsHeldInsideFaultsAndRecovers) {
  const auto dir = make_temp_dir("box");
  const auto config = dir / "contourd.toml";
  {
    std::ofstream f(config);
    f << "[safety]\ny_max_m = " << kYMaxMm * 1e-3 << "\n";
  }
  Daemon::Options o;
  o.extra_args = {"--config", config.string()};
  daemon_ = std::make_unique<Daemon>(dir, o);
  Client c(daemon_->socket_path());
  ASSERT_TRUE(c.acquire().has_control());
  {
    v1::Request r;
    r.mutable_get_config();
    const auto cfg = c.call(r);
    ASSERT_TRUE(cfg.has_config());
    EXPECT_DOUBLE_EQ(cfg.config().safety_limits().at("y_max_m"), kYMaxMm * 1e-3);
  }
  const double safe_height_mm = [&] {
    v1::Request r;
    r.mutable_get_config();
    return c.call(r).config().default_params().at("safe_height_m") * 1e3;
  }();

  // 15 mm left of square-60's left wall, heading for it.
  const auto started = start_trace(c, -45.0, 0.0, "crosses the box");
  ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
  const auto id = started.trace_started().contour_id();
  double max_tip_y_mm = -1e9;
  const auto info = wait_end(c, id, max_tip_y_mm);
  const auto s = wait_still(c);

  EXPECT_EQ(s.fault(), v1::FAULT_WORKSPACE) << s.DebugString();
  EXPECT_NE(s.fault_message().find("outside the cell's workspace box: tip ("), std::string::npos)
      << s.fault_message();
  EXPECT_NE(s.fault_message().find("beyond [safety] y_max_m = 0.020 m"), std::string::npos)
      << s.fault_message();
  EXPECT_EQ(info.fault(), v1::FAULT_WORKSPACE) << info.DebugString();
  EXPECT_NE(info.fault_message().find("outside the cell's workspace box"), std::string::npos)
      << info.fault_message();
  EXPECT_FALSE(info.complete());
  const auto pts = all_points(c, id);
  EXPECT_EQ(pts.size(), info.point_count());
  ASSERT_GT(pts.size(), 10u) << "it traced the wall up to the box's edge";
  // Inside the box throughout: the stored points' joints, every tip the status showed, and
  // where the arm came to rest (risen to the safe height, out of contact).
  EXPECT_LE(max_fk_y_mm(pts), kYMaxMm + 1e-3);
  EXPECT_GT(max_fk_y_mm(pts), kYMaxMm - 5.0) << "the trace walked up to the edge";
  EXPECT_LE(max_tip_y_mm, kYMaxMm + kMeasuredSlackMm);
  EXPECT_LE(s.tip_y_mm(), kYMaxMm + 1e-3);
  EXPECT_GT(s.tip_z_mm(), safe_height_mm - 1.0) << s.DebugString();
  EXPECT_LT(s.tip_x_mm(), -30.0) << "backed off the left wall";
  EXPECT_LT(std::hypot(s.force_x_n(), s.force_y_n()), 1.0);

  // Another client is served.
  {
    Client other(daemon_->socket_path());
    EXPECT_EQ(other.status().fault(), v1::FAULT_WORKSPACE);
    v1::Request r;
    r.mutable_list_contours();
    EXPECT_TRUE(other.call(r).has_contours());
  }

  // The part moved 25 mm toward -y fits inside the box (its top wall at y = 5 mm): reset, start
  // 15 mm left of it, and the trace closes without leaving the box.
  {
    v1::Request r;
    r.mutable_sim_move_part()->set_dx_mm(0.0);
    r.mutable_sim_move_part()->set_dy_mm(-25.0);
    const auto moved = c.call(r);
    ASSERT_TRUE(moved.has_ack()) << moved.DebugString();
  }
  {
    v1::Request r;
    r.mutable_reset_fault();
    const auto reset = c.call(r);
    ASSERT_TRUE(reset.has_ack()) << reset.DebugString();
  }
  const auto again = start_trace(c, -45.0, -25.0, "fits the box");
  ASSERT_TRUE(again.has_trace_started()) << again.DebugString();
  const auto id2 = again.trace_started().contour_id();
  double max_tip2_y_mm = -1e9;
  const auto info2 = wait_end(c, id2, max_tip2_y_mm);
  EXPECT_TRUE(info2.closed() && info2.complete() && info2.fault() == v1::FAULT_NONE)
      << info2.DebugString();
  const auto pts2 = all_points(c, id2);
  EXPECT_GT(pts2.size(), 100u);
  EXPECT_LE(max_fk_y_mm(pts2), kYMaxMm);
  EXPECT_LE(max_tip2_y_mm, kYMaxMm);
  std::printf(
      "workspace-box: points kept %zu, stored joints' tip y <= %.3f mm, status tip y <= %.3f mm "
      "(y_max %.1f mm); at rest (%.1f, %.1f, %.1f) mm; fitting part: %zu points, closed | %s: "
      "%s\n",
      pts.size(), max_fk_y_mm(pts), max_tip_y_mm, kYMaxMm, s.tip_x_mm(), s.tip_y_mm(), s.tip_z_mm(),
      pts2.size(), v1::Fault_Name(info.fault()).c_str(), info.fault_message().c_str());
}

}  // namespace
