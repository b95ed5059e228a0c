// The built contourd after an unclean stop (no motion until an operator's ResetFault) and the
// control lease of a client that starts motion and waits: its lost connection aborts the motion
// after [lease] grace_s on the tracker's clock unless it comes back with its session token, an
// operator's TakeControl, and a contour traced on another backend refused for replay.
#include <gtest/gtest.h>
#include <sqlite3.h>

#include <map>
#include <string>

#include "harness.hpp"

using namespace contourd::test;

namespace {

v1::Response start_trace(Client& c, const std::map<std::string, double>& params = {}) {
  v1::Request r;
  auto* st = r.mutable_start_trace();
  st->set_name("t");
  for (const auto& [k, v] : params) (*st->mutable_params())[k] = v;
  return c.call(r);
}

/// Slow along the part: still tracing seconds of tracker time after it started.
v1::Response start_slow_trace(Client& c) {
  return start_trace(c, {{"tangential_speed_m_s", 0.01}});
}

v1::Response abort_motion(Client& c) {
  v1::Request r;
  r.mutable_abort();
  return c.call(r);
}
v1::Response reset_fault(Client& c) {
  v1::Request r;
  r.mutable_reset_fault();
  return c.call(r);
}
v1::Response acquire_with(Client& c, const std::string& token) {
  v1::Request r;
  r.mutable_acquire_control()->set_session_token(token);
  return c.call(r);
}
v1::Response take_control(Client& c, const std::string& reason) {
  v1::Request r;
  r.mutable_take_control()->set_reason(reason);
  return c.call(r);
}

/// Waits until the contour is no longer recorded and the tracker is idle (or in fault).
v1::ContourInfo wait_trace_end(Client& c, std::uint64_t id, double timeout_s = 120.0) {
  const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                           std::chrono::duration<double>(timeout_s));
  for (;;) {
    const auto info = contour_info(c, id);
    const auto s = c.status();
    if (!info.in_progress() &&
        (s.activity() == v1::ACTIVITY_IDLE || s.activity() == v1::ACTIVITY_FAULT))
      return info;
    if (Clock::now() > deadline)
      throw std::runtime_error("trace did not end in time: " + s.DebugString());
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
}

/// Tracing, with some points stored: the status then.
v1::Status wait_tracing(Client& c) {
  bool ok = false;
  const auto s = wait_status(
      c,
      [](const v1::Status& s) {
        return s.activity() == v1::ACTIVITY_TRACING && s.points_stored() >= 20;
      },
      60.0, &ok);
  if (!ok) throw std::runtime_error("not tracing: " + s.DebugString());
  return s;
}

/// Waits until the daemon's log says `text` (what the daemon did, not when).
bool wait_log(Daemon& d, const std::string& text, double timeout_s = 30.0) {
  const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                           std::chrono::duration<double>(timeout_s));
  while (Clock::now() < deadline) {
    if (d.log_text().find(text) != std::string::npos) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return false;
}

/// Real-time pacing (lock-step: the tracker's clock never runs ahead of the wall's), so that
/// the default 2 s grace of tracker time is at least 2 s for the test to come back in.
Daemon::Options paced() {
  Daemon::Options o;
  o.sim_speed = "1";
  return o;
}

class DaemonRestart : public DaemonTest {};

}  // namespace

TEST_F(DaemonRestart, AfterAnUncleanStopMotionWaitsForResetFault) {
  const auto dir = make_temp_dir("unclean");
  daemon_ = std::make_unique<Daemon>(dir);
  {
    Client c(daemon_->socket_path());
    EXPECT_FALSE(c.status().needs_reset());
  }
  EXPECT_TRUE(fs::exists(daemon_->db_path() + ".running"));
  ASSERT_EQ(daemon_->stop(SIGKILL), 128 + SIGKILL);
  daemon_ = std::make_unique<Daemon>(dir);
  EXPECT_NE(daemon_->log_text().find("did not stop cleanly last time"), std::string::npos)
      << daemon_->log_text();
  Client c(daemon_->socket_path());
  const auto s = c.status();
  EXPECT_TRUE(s.needs_reset());
  EXPECT_NE(s.message().find("ResetFault"), std::string::npos) << s.message();
  ASSERT_TRUE(c.acquire().has_control());
  for (int what = 0; what < 2; ++what) {
    v1::Request r;
    if (what == 0)
      r.mutable_start_trace();
    else
      r.mutable_home();
    const auto resp = c.call(r);
    ASSERT_TRUE(resp.has_error()) << resp.DebugString();
    EXPECT_EQ(resp.error().code(), v1::Error::NEEDS_RESET);
    EXPECT_NE(resp.error().message().find("did not stop cleanly"), std::string::npos)
        << resp.error().message();
    EXPECT_NE(resp.error().message().find("send ResetFault"), std::string::npos)
        << resp.error().message();
  }
  const auto reset = reset_fault(c);
  ASSERT_TRUE(reset.has_ack()) << reset.DebugString();
  EXPECT_FALSE(c.status().needs_reset());
  EXPECT_NE(daemon_->log_text().find("acknowledged with ResetFault"), std::string::npos);
  const auto started = start_trace(c);
  ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
  ASSERT_TRUE(abort_motion(c).has_ack());
  (void)wait_trace_end(c, started.trace_started().contour_id());
  // A clean stop (SIGTERM) leaves no marker: the next start moves without a reset.
  c.close();
  ASSERT_EQ(daemon_->stop(SIGTERM), 0) << daemon_->log_text();
  EXPECT_FALSE(fs::exists(daemon_->db_path() + ".running"));
  daemon_ = std::make_unique<Daemon>(dir);
  Client again(daemon_->socket_path());
  EXPECT_FALSE(again.status().needs_reset());
  ASSERT_TRUE(again.acquire().has_control());
  const auto next = start_trace(again);
  EXPECT_TRUE(next.has_trace_started()) << next.DebugString();
}

TEST_F(DaemonRestart, LostHolderAbortsItsTraceAfterTheGraceOnTheTrackersClock) {
  const auto dir = make_temp_dir("grace");
  // Paced: at full speed a descheduled test can find the trace already closed.
  Daemon::Options o = paced();
  o.extra_args = {"--lease-grace-s", "0.5"};
  daemon_ = std::make_unique<Daemon>(dir, o);
  std::uint64_t id = 0;
  v1::Status before;
  {
    Client holder(daemon_->socket_path());
    const auto control = holder.acquire();
    ASSERT_TRUE(control.has_control());
    EXPECT_EQ(control.control().session_token().size(), 32u);
    const auto started = start_slow_trace(holder);
    ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
    id = started.trace_started().contour_id();
    before = wait_tracing(holder);
  }  // the holder's connection goes, mid-trace
  Client other(daemon_->socket_path());
  const auto info = wait_trace_end(other, id);
  EXPECT_EQ(info.fault(), v1::FAULT_LEASE_LOST) << info.DebugString();
  EXPECT_FALSE(info.complete());
  // The trace went on while the holder was away, at least the grace of tracker time.
  EXPECT_GT(info.point_count(), before.point_count());
  EXPECT_GE(info.duration_s(), before.trace_time_s() + 0.5);
  const auto s = other.status();
  EXPECT_EQ(s.activity(), v1::ACTIVITY_IDLE) << s.DebugString();  // retreated, not held in contact
  EXPECT_EQ(s.fault(), v1::FAULT_LEASE_LOST);
  EXPECT_NE(s.fault_message().find("did not come back within 0.5 s"), std::string::npos)
      << s.fault_message();
  EXPECT_TRUE(s.needs_reset());
  ASSERT_TRUE(other.acquire().has_control());
  const auto again = start_trace(other);
  ASSERT_TRUE(again.has_error()) << again.DebugString();
  EXPECT_EQ(again.error().code(), v1::Error::NEEDS_RESET);
  ASSERT_TRUE(reset_fault(other).has_ack());
  const auto after = other.status();
  EXPECT_FALSE(after.needs_reset());
  EXPECT_EQ(after.fault(), v1::FAULT_NONE);
  EXPECT_TRUE(start_trace(other).has_trace_started());
}

TEST_F(DaemonRestart, HolderBackWithItsTokenKeepsItsTraceGoing) {
  const auto dir = make_temp_dir("token");
  daemon_ = std::make_unique<Daemon>(dir, paced());
  std::string token;
  std::uint64_t id = 0;
  v1::Status before;
  {
    Client holder(daemon_->socket_path());
    const auto control = holder.acquire();
    ASSERT_TRUE(control.has_control());
    token = control.control().session_token();
    const auto started = start_slow_trace(holder);
    ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
    id = started.trace_started().contour_id();
    before = wait_tracing(holder);
  }
  ASSERT_TRUE(wait_log(*daemon_, "kept for its session token"));
  Client back(daemon_->socket_path());
  const auto other = back.acquire();
  ASSERT_TRUE(other.has_error()) << other.DebugString();
  EXPECT_EQ(other.error().code(), v1::Error::LEASE_HELD);
  const auto wrong = acquire_with(back, std::string(32, '0'));
  ASSERT_TRUE(wrong.has_error()) << wrong.DebugString();
  EXPECT_EQ(wrong.error().code(), v1::Error::LEASE_HELD);
  EXPECT_NE(wrong.error().message().find("does not match"), std::string::npos);
  const auto resumed = acquire_with(back, token);
  ASSERT_TRUE(resumed.has_control()) << resumed.DebugString();
  EXPECT_TRUE(resumed.control().holder());
  // Well past the grace of tracker time: still tracing, no fault.
  bool ok = false;
  const auto later = wait_status(
      back,
      [&](const v1::Status& s) {
        return s.trace_time_s() >= before.trace_time_s() + 2.5 ||
               s.activity() != v1::ACTIVITY_TRACING;
      },
      120.0, &ok);
  ASSERT_TRUE(ok);
  EXPECT_EQ(later.activity(), v1::ACTIVITY_TRACING) << later.DebugString();
  EXPECT_EQ(later.fault(), v1::FAULT_NONE);
  EXPECT_TRUE(later.you_hold_control());
  ASSERT_TRUE(abort_motion(back).has_ack());
  const auto info = wait_trace_end(back, id);
  EXPECT_EQ(info.fault(), v1::FAULT_NONE) << info.DebugString();
  EXPECT_FALSE(back.status().needs_reset());
  EXPECT_NE(daemon_->log_text().find("with its session token: lease resumed"), std::string::npos);
}

TEST_F(DaemonRestart, AnOperatorTakesOverAHeldOrOrphanedLeaseAndItIsLogged) {
  const auto dir = make_temp_dir("take");
  daemon_ = std::make_unique<Daemon>(dir, paced());
  Client a(daemon_->socket_path());
  Client b(daemon_->socket_path());
  ASSERT_TRUE(a.acquire().has_control());
  ASSERT_TRUE(b.acquire().has_error());
  const auto taken = take_control(b, "operator at the cell");
  ASSERT_TRUE(taken.has_control()) << taken.DebugString();
  EXPECT_TRUE(taken.control().holder());
  EXPECT_TRUE(b.status().you_hold_control());
  const auto refused = abort_motion(a);
  ASSERT_TRUE(refused.has_error());
  EXPECT_EQ(refused.error().code(), v1::Error::NOT_LEASE_HOLDER);
  EXPECT_NE(daemon_->log_text().find("took over the control lease from client"), std::string::npos)
      << daemon_->log_text();
  EXPECT_NE(daemon_->log_text().find("operator at the cell"), std::string::npos);
  // B starts a trace and vanishes; A takes the orphaned lease over: the trace goes on under A.
  const auto started = start_slow_trace(b);
  ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
  const auto before = wait_tracing(b);
  b.close();
  ASSERT_TRUE(wait_log(*daemon_, "kept for its session token"));
  ASSERT_TRUE(take_control(a, "b went away").has_control());
  EXPECT_TRUE(wait_log(*daemon_, "(whose connection was lost): b went away"));
  bool ok = false;
  const auto later = wait_status(
      a,
      [&](const v1::Status& s) {
        return s.trace_time_s() >= before.trace_time_s() + 2.5 ||
               s.activity() != v1::ACTIVITY_TRACING;
      },
      120.0, &ok);
  ASSERT_TRUE(ok);
  EXPECT_EQ(later.activity(), v1::ACTIVITY_TRACING) << later.DebugString();
  EXPECT_EQ(later.fault(), v1::FAULT_NONE);
  ASSERT_TRUE(abort_motion(a).has_ack());
  EXPECT_EQ(wait_trace_end(a, started.trace_started().contour_id()).fault(), v1::FAULT_NONE);
}

TEST_F(DaemonRestart, AContourTracedOnAnotherBackendIsNotReplayedWithoutTheOverride) {
  const auto dir = make_temp_dir("backend");
  daemon_ = std::make_unique<Daemon>(dir);
  std::uint64_t id = 0;
  {
    Client c(daemon_->socket_path());
    ASSERT_TRUE(c.acquire().has_control());
    const auto started = start_trace(c);
    ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
    id = started.trace_started().contour_id();
    const auto info = wait_trace_end(c, id);
    ASSERT_TRUE(info.closed()) << info.DebugString();
    EXPECT_EQ(info.backend(), "sim");
  }
  ASSERT_EQ(daemon_->stop(SIGTERM), 0);
  {
    // As if it had been traced on the real arm and the store brought to a simulator.
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open(daemon_->db_path().c_str(), &db), SQLITE_OK);
    const std::string sql =
        "UPDATE contours SET backend = 'hardware' WHERE id = " + std::to_string(id);
    EXPECT_EQ(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, nullptr), SQLITE_OK)
        << sqlite3_errmsg(db);
    sqlite3_close(db);
  }
  daemon_ = std::make_unique<Daemon>(dir);
  Client c(daemon_->socket_path());
  ASSERT_TRUE(c.acquire().has_control());
  v1::Request r;
  r.mutable_start_replay()->set_contour_id(id);
  const auto refused = c.call(r);
  ASSERT_TRUE(refused.has_error()) << refused.DebugString();
  EXPECT_EQ(refused.error().code(), v1::Error::INVALID_ARGUMENT);
  EXPECT_EQ(refused.error().field(), "start_replay.allow_other_backend");
  EXPECT_NE(refused.error().message().find("traced on the hardware backend"), std::string::npos)
      << refused.error().message();
  EXPECT_NE(refused.error().message().find("runs the sim backend"), std::string::npos);
  EXPECT_EQ(c.status().activity(), v1::ACTIVITY_IDLE);
  r.mutable_start_replay()->set_allow_other_backend(true);
  const auto replayed = c.call(r);
  ASSERT_TRUE(replayed.has_replay_started()) << replayed.DebugString();
  EXPECT_NE(daemon_->log_text().find("overridden"), std::string::npos);
}
