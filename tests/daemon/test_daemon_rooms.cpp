// Unit tests of the daemon's rooms that need no socket: the control lease, the request handler
// (lease rules, validation, unknown requests), the tracker link's reply correlation, inbound
// request conversion and device health.
#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <boost/asio/co_spawn.hpp>
#include <boost/asio/detached.hpp>
#include <boost/asio/io_context.hpp>
#include <chrono>
#include <filesystem>
#include <limits>
#include <memory>
#include <numbers>
#include <optional>
#include <thread>
#include <variant>

#include "contourd/daemon/api/lease.hpp"
#include "contourd/daemon/api/request_handler.hpp"
#include "contourd/daemon/api_convert.hpp"
#include "contourd/daemon/device_health.hpp"
#include "contourd/daemon/tracker_link.hpp"
#include "contourd/daemon/tracker_thread.hpp"

namespace fs = std::filesystem;
namespace asio = boost::asio;
namespace v1 = contour::v1;
using namespace contourd::daemon;
using namespace std::chrono_literals;

namespace {

// A device whose state and error text the test sets.
template <class Base>
class FakeDevice : public Base {
 public:
  std::error_code configure() override { return {}; }
  std::error_code activate() override { return {}; }
  std::error_code deactivate() override { return {}; }
  std::error_code cleanup() override { return {}; }
  std::error_code reset() override {
    ++resets;
    if (reset_fails) return std::make_error_code(std::errc::io_error);
    state_ = contourd::drivers::DeviceState::kActive;
    return {};
  }
  contourd::drivers::DeviceState state() const noexcept override { return state_; }
  std::string last_error() const override { return error_; }
  void set(contourd::drivers::DeviceState s, std::string error,
           contourd::drivers::ForceFault kind = contourd::drivers::ForceFault::kNone) {
    state_ = s;
    error_ = std::move(error);
    kind_ = kind;
  }
  int resets = 0;
  bool reset_fails = false;

 private:
  contourd::drivers::DeviceState state_ = contourd::drivers::DeviceState::kActive;
  std::string error_;

 protected:
  contourd::drivers::ForceFault kind_ = contourd::drivers::ForceFault::kNone;
};

class FakeArm : public FakeDevice<contourd::drivers::Arm> {
 public:
  std::size_t joint_count() const noexcept override { return 3; }
  bool read(contourd::drivers::JointState& out) noexcept override {
    out = {};
    out.count = 3;
    out.ok = true;
    return true;
  }
  bool write(const contourd::drivers::JointCommand&) noexcept override { return true; }
};

class FakeForce : public FakeDevice<contourd::drivers::ForceSensor> {
 public:
  contourd::drivers::ForceFault force_fault() const override { return kind_; }
  bool read(contourd::drivers::ForceReading& out) noexcept override {
    out = {};
    out.ok = true;
    return true;
  }
};

class FakeClock : public contourd::drivers::Clock {
 public:
  Duration now() const noexcept override { return Duration::zero(); }
};

class FakeBackend : public contourd::drivers::Backend {
 public:
  contourd::drivers::Arm& arm() noexcept override { return arm_; }
  contourd::drivers::ForceSensor& force_sensor() noexcept override { return force_; }
  const contourd::drivers::Clock& clock() const noexcept override { return clock_; }
  std::string name() const override { return "fake"; }
  FakeArm arm_;
  FakeForce force_;
  FakeClock clock_;
};

/// Awaits `a` into `out`, then stops `io` (the link's wait for its eventfd never ends).
template <class T>
asio::awaitable<void> await_into(asio::io_context& io, std::optional<T>& out,
                                 asio::awaitable<T> a) {
  out = co_await std::move(a);
  io.stop();
}

/// Runs `a` to completion on `io`.
template <class T>
T run(asio::io_context& io, asio::awaitable<T> a) {
  std::optional<T> result;
  asio::co_spawn(io, await_into(io, result, std::move(a)), asio::detached);
  io.restart();
  io.run();
  return std::move(*result);
}

/// Awaits a call's reply into `out`; the last of `left` calls stops the link.
asio::awaitable<void> call_into(TrackerLink& link, CommandBody body,
                                std::optional<CommandReply>& out, int& left) {
  out = co_await link.call(std::move(body));
  if (--left == 0) link.stop();
}

}  // namespace

// ---------------------------------------------------------------------------------------------

TEST(Lease, OneSessionHoldsItUntilItReleasesIt) {
  api::Lease lease;
  bool newly = false;
  EXPECT_FALSE(lease.held());
  EXPECT_EQ(lease.refusal(1, "Home"), "Home needs the control lease: send AcquireControl first");
  EXPECT_TRUE(lease.acquire(1, newly));
  EXPECT_TRUE(newly);
  EXPECT_TRUE(lease.acquire(1, newly));
  EXPECT_FALSE(newly) << "taking it again is not news";
  EXPECT_FALSE(lease.acquire(2, newly));
  EXPECT_EQ(lease.refusal(2, "Abort"),
            "Abort needs the control lease, which client 1 holds (TakeControl, contourctl "
            "--take-control, takes it over)");
  EXPECT_TRUE(lease.refusal(1, "Abort").empty());
  EXPECT_FALSE(lease.release(2));
  EXPECT_TRUE(lease.release(1));
  EXPECT_FALSE(lease.held());
  EXPECT_TRUE(lease.acquire(2, newly));
}

TEST(Lease, AHolderLostDuringMotionIsKeptForItsTokenAndCanBeTakenOver) {
  api::Lease lease;
  bool moving = true;
  std::vector<std::uint64_t> orphaned;
  lease.set_hooks([&] { return moving; }, [&](std::uint64_t g) { orphaned.push_back(g); });
  bool newly = false;
  ASSERT_TRUE(lease.acquire(1, newly));
  const std::string token = lease.token();
  EXPECT_EQ(token.size(), 32u);
  EXPECT_TRUE(lease.disconnected(1));
  EXPECT_TRUE(lease.orphaned());
  ASSERT_EQ(orphaned.size(), 1u);
  EXPECT_EQ(orphaned[0], lease.generation());
  EXPECT_FALSE(lease.held_by(1)) << "a gone session cannot use it";
  EXPECT_FALSE(lease.acquire(2, newly)) << "kept for its holder";
  EXPECT_NE(lease.refusal(2, "Abort").find("connection was lost"), std::string::npos);
  EXPECT_FALSE(lease.resume(2, std::string(32, '0')));
  EXPECT_FALSE(lease.resume(2, ""));
  ASSERT_TRUE(lease.resume(2, token));
  EXPECT_TRUE(lease.held_by(2));
  EXPECT_NE(lease.generation(), orphaned[0]) << "the grace watch of the orphan ends";
  // Gone again, then an operator takes it over: a new token, the old one is worthless.
  EXPECT_TRUE(lease.disconnected(2));
  EXPECT_EQ(lease.take(3), 2u);
  EXPECT_TRUE(lease.held_by(3));
  EXPECT_NE(lease.token(), token);
  EXPECT_FALSE(lease.resume(4, token));
  // Not moving: a lost connection releases it.
  moving = false;
  EXPECT_TRUE(lease.disconnected(3));
  EXPECT_FALSE(lease.held());
  EXPECT_EQ(orphaned.size(), 2u);
  // An orphan whose grace ran out is dropped.
  moving = true;
  ASSERT_TRUE(lease.acquire(5, newly));
  EXPECT_TRUE(lease.disconnected(5));
  lease.drop_orphan();
  EXPECT_FALSE(lease.held());
  EXPECT_TRUE(lease.acquire(6, newly));
}

// ---------------------------------------------------------------------------------------------

TEST(TrackerLink, MatchesRepliesToTheirCommandsByIdWhateverTheirOrder) {
  asio::io_context io;
  TrackerChannel channel;
  TrackerLink link(io, channel, {});
  link.start();
  // The tracker end: takes two commands, answers the second first.
  std::thread tracker_end([&] {
    std::vector<TrackerCommand> got;
    while (got.size() < 2) {
      TrackerCommand c;
      if (channel.take_command(c))
        got.push_back(std::move(c));
      else
        std::this_thread::sleep_for(1ms);
    }
    for (int i = 1; i >= 0; --i) {
      CommandReply r;
      r.id = got[static_cast<std::size_t>(i)].id;
      r.ok = std::holds_alternative<contourd::daemon::command::Home>(
          got[static_cast<std::size_t>(i)].body);
      channel.put_reply(std::move(r));
      channel.wake_io();
    }
  });
  std::optional<CommandReply> abort_reply, home_reply;
  int left = 2;
  asio::co_spawn(io, call_into(link, command::Abort{}, abort_reply, left), asio::detached);
  asio::co_spawn(io, call_into(link, command::Home{}, home_reply, left), asio::detached);
  io.run();
  tracker_end.join();
  ASSERT_TRUE(abort_reply && home_reply);
  EXPECT_FALSE(abort_reply->ok);
  EXPECT_TRUE(home_reply->ok);
  EXPECT_EQ(link.outstanding(), 0U);
}

TEST(TrackerLink, AnUnansweredCommandTimesOutAndItsLateReplyIsTakenInAndDisposed) {
  asio::io_context io;
  TrackerChannel channel;
  TrackerLink link(io, channel, {});
  link.start();
  const auto reply = run(io, link.call(command::Abort{}, 20ms));
  EXPECT_FALSE(reply);
  EXPECT_EQ(link.outstanding(), 1U);
  TrackerCommand c;
  ASSERT_TRUE(channel.take_command(c));
  CommandReply late;
  late.id = c.id;
  late.disposal.plan = std::make_unique<const contourd::tracker::ReplayPlan>();
  channel.put_reply(std::move(late));
  channel.wake_io();
  link.drain();
  EXPECT_EQ(link.outstanding(), 0U);
}

TEST(TrackerLink, DeliversEventsWhenTheTrackerEndWakesIt) {
  asio::io_context io;
  TrackerChannel channel;
  std::vector<std::int64_t> seen;
  TrackerLink link(io, channel, [&](const TrackerEvent& e) {
    seen.push_back(e.contour_id);
    if (seen.size() == 2) io.stop();
  });
  link.start();
  std::thread tracker_end([&] {
    std::this_thread::sleep_for(10ms);
    TrackerEvent e;
    e.contour_id = 7;
    ASSERT_TRUE(channel.put_event(e));
    e.contour_id = 8;
    ASSERT_TRUE(channel.put_event(e));
    channel.wake_io();
  });
  asio::steady_timer guard(io, 5s);
  guard.async_wait([&](boost::system::error_code) { io.stop(); });
  io.run();
  tracker_end.join();
  EXPECT_EQ(seen, (std::vector<std::int64_t>{7, 8}));
}

// ---------------------------------------------------------------------------------------------

class InboundTest : public ::testing::Test {
 protected:
  std::optional<RequestError> trace(const v1::StartTrace& m) {
    return to_trace_start(m, defaults, kin, out);
  }
  contourd::tracker::Kinematics kin{contourd::tracker::default_arm()};
  TraceDefaults defaults;
  TraceStart out;
};

TEST(FaultName, NamesEveryTrackerCodeAndTheStoresOwnEndsAndNothingElse) {
  EXPECT_STREQ(fault_name(0), "none");
  EXPECT_STREQ(fault_name(1), "jam");
  EXPECT_STREQ(fault_name(12), "replay_force");
  EXPECT_STREQ(fault_name(13), "shutdown");
  EXPECT_STREQ(fault_name(14), "crash");
  EXPECT_STREQ(fault_name(15), "part_moved");
  EXPECT_STREQ(fault_name(16), "safety_force");
  EXPECT_STREQ(fault_name(17), "store");
  EXPECT_STREQ(fault_name(18), "lease_lost");
  EXPECT_STREQ(fault_name(19), "unknown");
  EXPECT_STREQ(fault_name(-1), "unknown");
  EXPECT_STREQ(fault_name(256 + 1), "unknown");  // not taken modulo the enum's byte
}

TEST_F(InboundTest, AStartTraceIsConvertedToSiUnits) {
  v1::StartTrace m;
  m.set_mode(v1::TRACE_MODE_STEPWISE);
  m.set_direction(v1::DIRECTION_CW);
  m.set_start_x_mm(-100.0);
  m.set_start_y_mm(20.0);
  m.set_heading_deg(90.0);
  (*m.mutable_params())["step_m"] = 0.002;
  ASSERT_FALSE(trace(m));
  EXPECT_EQ(out.params.mode, contourd::tracker::Mode::kStepwise);
  EXPECT_EQ(out.params.direction, contourd::tracker::Direction::kCw);
  EXPECT_DOUBLE_EQ(out.params.step_m, 0.002);
  EXPECT_DOUBLE_EQ(out.request.start_m.x, -0.100);
  EXPECT_DOUBLE_EQ(out.request.start_m.y, 0.020);
  EXPECT_DOUBLE_EQ(out.request.heading_rad, std::numbers::pi / 2);
  EXPECT_FALSE(out.request.search);
}

TEST_F(InboundTest, WithoutAStartPointTheTraceSearchesAndHeadsForTheTableCentre) {
  ASSERT_FALSE(trace(v1::StartTrace{}));
  EXPECT_TRUE(out.request.search);
  EXPECT_DOUBLE_EQ(out.request.start_m.x, defaults.start_x_mm * 1e-3);
  EXPECT_DOUBLE_EQ(out.request.heading_rad, 0.0);  // from (-120, 0) mm towards the centre
}

TEST_F(InboundTest, BadStartTraceFieldsAreNamedWithTheReason) {
  v1::StartTrace m;
  m.set_mode(static_cast<v1::TraceMode>(9));
  auto e = trace(m);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->field, "start_trace.mode");
  EXPECT_EQ(e->message, "unknown mode 9");

  m = {};
  m.set_direction(static_cast<v1::Direction>(7));
  e = trace(m);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->field, "start_trace.direction");

  m = {};
  (*m.mutable_params())["no_such_param"] = 1.0;
  e = trace(m);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->field, "start_trace.params.no_such_param");

  m = {};
  m.set_start_x_mm(-100.0);
  e = trace(m);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->field, "start_trace.start_y_mm");
  EXPECT_EQ(e->message, "give both start_x_mm and start_y_mm, or neither");

  m.set_start_y_mm(std::numeric_limits<double>::quiet_NaN());
  e = trace(m);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->field, "start_trace.start_y_mm");

  m.set_start_x_mm(-5000.0);
  m.set_start_y_mm(0.0);
  e = trace(m);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->field, "start_trace.start_x_mm");
  EXPECT_NE(e->message.find("outside the cell's workspace box"), std::string::npos) << e->message;

  m = {};
  m.set_heading_deg(std::numeric_limits<double>::infinity());
  e = trace(m);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->field, "start_trace.heading_deg");
  EXPECT_EQ(e->code, v1::Error::INVALID_ARGUMENT);
}

TEST(Inbound, AStartReplayChecksItsScaleAndOffsetAndConvertsMillimetres) {
  v1::StartReplay m;
  ReplayStart out;
  ASSERT_FALSE(to_replay_start(m, out));
  EXPECT_EQ(out.speed_scale, 1.0) << "0 means full speed";
  m.set_normal_offset_mm(2.5);
  m.set_speed_scale(0.5);
  ASSERT_FALSE(to_replay_start(m, out));
  EXPECT_DOUBLE_EQ(out.normal_offset_m, 0.0025);
  EXPECT_EQ(out.speed_scale, 0.5);
  m.set_speed_scale(1.5);
  auto e = to_replay_start(m, out);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->field, "start_replay.speed_scale");
  m.set_speed_scale(1.0);
  m.set_normal_offset_mm(60.0);
  e = to_replay_start(m, out);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->field, "start_replay.normal_offset_mm");
  EXPECT_EQ(e->message, "normal_offset_mm must be in 0..50, got 60");
}

TEST(Inbound, ASimMoveConvertsToMetresAndRadiansAndRefusesNonFiniteOrHugeValues) {
  v1::SimMovePart m;
  m.set_dx_mm(2.0);
  m.set_dy_mm(-1.5);
  m.set_dtheta_deg(90.0);
  SimMove out;
  ASSERT_FALSE(to_sim_move(m, out));
  EXPECT_DOUBLE_EQ(out.dx_m, 0.002);
  EXPECT_DOUBLE_EQ(out.dy_m, -0.0015);
  EXPECT_DOUBLE_EQ(out.dtheta_rad, std::numbers::pi / 2);
  m.set_dy_mm(std::numeric_limits<double>::quiet_NaN());
  auto e = to_sim_move(m, out);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->field, "sim_move_part.dy_mm");
  EXPECT_EQ(e->message, "sim_move_part.dy_mm must be a finite number, got nan");
  m.set_dy_mm(0.0);
  m.set_dtheta_deg(-std::numeric_limits<double>::infinity());
  e = to_sim_move(m, out);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->field, "sim_move_part.dtheta_deg");
  m.set_dtheta_deg(0.0);
  m.set_dx_mm(1500.0);  // metres typed as millimetres
  e = to_sim_move(m, out);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->message, "sim_move_part.dx_mm must be within +-1000, got 1500");
}

TEST(Inbound, ASubscribeRateMustLieBetweenATenthOfAHertzAndTheMaximum) {
  v1::Subscribe m;
  m.set_rate_hz(50.0);
  EXPECT_FALSE(check_subscribe(m, 200.0));
  m.set_rate_hz(500.0);
  const auto e = check_subscribe(m, 200.0);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->field, "subscribe.rate_hz");
  EXPECT_EQ(e->message, "rate_hz must be in 0.1..200, got 500");
  m.set_rate_hz(0.05);
  EXPECT_TRUE(check_subscribe(m, 200.0));
}

// ---------------------------------------------------------------------------------------------

TEST(DeviceHealth, NamesTheDeviceDownAndTypesItsFault) {
  asio::io_context io;
  FakeBackend b;
  DeviceHealth health(io, b, "", "ft300 force table on /dev/ttyUSB1");
  EXPECT_TRUE(health.describe().empty());
  EXPECT_EQ(health.fault(), DeviceFault::kNone);
  b.force_.set(contourd::drivers::DeviceState::kFault,
               "saturated: fz = 327.67 N (sensor frame), range +-300.00 N",
               contourd::drivers::ForceFault::kSaturated);
  EXPECT_EQ(health.describe(),
            "force table (ft300 force table on /dev/ttyUSB1): saturated: fz = 327.67 N (sensor "
            "frame), range +-300.00 N");
  EXPECT_EQ(health.fault(), DeviceFault::kForceRange);
  b.force_.set(contourd::drivers::DeviceState::kFault, "no sample for 0.2 s");
  EXPECT_EQ(health.fault(), DeviceFault::kForceStale);
  b.arm_.set(contourd::drivers::DeviceState::kInactive, "");
  EXPECT_EQ(health.fault(), DeviceFault::kArm);
  EXPECT_EQ(health.describe().rfind("arm (fake arm): state ", 0), 0U) << health.describe();
}

TEST(DeviceHealth, ResetsOnlyTheFaultedDevicesAndSaysWhichFailed) {
  asio::io_context io;
  FakeBackend b;
  DeviceHealth health(io, b, "", "");
  EXPECT_TRUE(run(io, health.reset_faulted()).text.empty()) << "nothing in fault: nothing reset";
  b.arm_.set(contourd::drivers::DeviceState::kFault, "servo 3: overload");
  b.force_.set(contourd::drivers::DeviceState::kFault, "stale");
  b.force_.reset_fails = true;
  const DeviceResetReport r = run(io, health.reset_faulted());
  EXPECT_EQ(b.arm_.resets, 1);
  EXPECT_EQ(b.force_.resets, 1);
  EXPECT_TRUE(r.failed);
  EXPECT_EQ(r.text.rfind("arm reset: active; force table reset failed: ", 0), 0U) << r.text;
}

// ---------------------------------------------------------------------------------------------

class HandlerTest : public ::testing::Test {
 protected:
  HandlerTest()
      : dir_(fs::temp_directory_path() / ("contourd-rooms-" + std::to_string(::getpid()))),
        store_((fs::create_directories(dir_), (dir_ / "c.db").string())),
        writer_(store_, ring_, 256, 0.05),
        tracker_(backend_, kin_,
                 std::make_unique<contourd::tracker::Tracker>(kin_, config_.trace.params), ring_,
                 TrackerThread::Options{}),
        link_(io_, tracker_.channel(), {}),
        health_(io_, backend_, "", ""),
        handler_(api::RequestHandler::Parts{config_,
                                            models_,
                                            {"fake", "", ""},
                                            link_,
                                            tracker_,
                                            store_,
                                            writer_,
                                            health_,
                                            lease_,
                                            sessions_,
                                            notifier_,
                                            [] { return false; },
                                            nullptr}) {}
  ~HandlerTest() override {
    writer_.stop();
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  v1::Response call(std::uint64_t session, const v1::Request& req) {
    v1::Response r;
    run(io_, answer(session, req, r));
    return r;
  }
  asio::awaitable<bool> answer(std::uint64_t session, const v1::Request& req, v1::Response& r) {
    co_await handler_.respond(nullptr, session, req, r);
    co_return true;
  }

  fs::path dir_;
  Config config_;
  contourd::tracker::Kinematics kin_{contourd::tracker::default_arm()};
  ArmModels models_{contourd::tracker::default_arm()};
  asio::io_context io_;
  FakeBackend backend_;
  Store store_;
  contourd::rt::SpscRing<StoreRecord> ring_{1024};
  StoreWriter writer_;
  TrackerThread tracker_;
  TrackerLink link_;
  DeviceHealth health_;
  api::Lease lease_;
  api::Sessions sessions_;
  Notifier notifier_;
  api::RequestHandler handler_;
};

TEST_F(HandlerTest, MotionRequestsNeedTheLeaseAndOnlyOneClientGetsIt) {
  v1::Request start;
  start.set_request_id(5);
  start.mutable_start_trace();
  auto r = call(1, start);
  EXPECT_EQ(r.request_id(), 5U);
  ASSERT_TRUE(r.has_error());
  EXPECT_EQ(r.error().code(), v1::Error::NOT_LEASE_HOLDER);
  EXPECT_EQ(r.error().message(), "StartTrace needs the control lease: send AcquireControl first");

  v1::Request acquire;
  acquire.mutable_acquire_control();
  r = call(1, acquire);
  ASSERT_TRUE(r.has_control()) << r.DebugString();
  EXPECT_TRUE(r.control().holder());
  EXPECT_EQ(r.control().session_id(), 1U);
  r = call(2, acquire);
  ASSERT_TRUE(r.has_error());
  EXPECT_EQ(r.error().code(), v1::Error::LEASE_HELD);

  v1::Request status;
  status.mutable_get_status();
  EXPECT_TRUE(call(1, status).status().you_hold_control());
  EXPECT_FALSE(call(2, status).status().you_hold_control());
  EXPECT_TRUE(call(2, status).status().lease_held());

  v1::Request home;
  home.mutable_home();
  r = call(2, home);
  ASSERT_TRUE(r.has_error());
  EXPECT_EQ(r.error().message(),
            "Home needs the control lease, which client 1 holds (TakeControl, contourctl "
            "--take-control, takes it over)");

  v1::Request release;
  release.mutable_release_control();
  EXPECT_FALSE(call(1, release).control().holder());
  EXPECT_FALSE(lease_.held());
}

TEST_F(HandlerTest, AnInvalidStartTraceIsRefusedBeforeTheTrackerIsAsked) {
  lease_ = {};
  bool newly = false;
  ASSERT_TRUE(lease_.acquire(1, newly));
  v1::Request start;
  start.mutable_start_trace()->set_start_x_mm(1.0);
  const auto r = call(1, start);
  ASSERT_TRUE(r.has_error());
  EXPECT_EQ(r.error().code(), v1::Error::INVALID_ARGUMENT);
  EXPECT_EQ(r.error().field(), "start_trace.start_y_mm");
  EXPECT_EQ(link_.outstanding(), 0U);
  EXPECT_EQ(store_.count(), 0U) << "no contour row for a refused request";
}

TEST_F(HandlerTest, UnknownRequestsAndMissingContoursAreAnswered) {
  v1::Request empty;
  empty.set_request_id(9);
  auto r = call(1, empty);
  ASSERT_TRUE(r.has_error());
  EXPECT_EQ(r.error().code(), v1::Error::UNKNOWN_REQUEST);
  EXPECT_EQ(r.error().field(), "body");

  v1::Request get;
  get.mutable_get_contour()->set_id(42);
  r = call(1, get);
  ASSERT_TRUE(r.has_error());
  EXPECT_EQ(r.error().code(), v1::Error::NOT_FOUND);
  EXPECT_EQ(r.error().message(), "no contour 42");

  v1::Request sub;
  sub.mutable_subscribe()->set_rate_hz(1e6);
  r = call(1, sub);
  ASSERT_TRUE(r.has_error());
  EXPECT_EQ(r.error().field(), "subscribe.rate_hz");
}

TEST_F(HandlerTest, SimRequestsAreRefusedOnABackendThatIsNotTheSimulator) {
  // What the daemon wires in for this backend: no sim part control.
  EXPECT_EQ(make_sim_part(backend_), nullptr);
  v1::Request place, move, remove;
  place.mutable_sim_place_part()->set_part_json("{}");
  move.mutable_sim_move_part()->set_dx_mm(1.0);
  remove.mutable_sim_remove_part();
  for (const auto& [req, what] : {std::pair{place, "SimPlacePart"}, std::pair{move, "SimMovePart"},
                                  std::pair{remove, "SimRemovePart"}}) {
    const auto r = call(1, req);
    ASSERT_TRUE(r.has_error()) << r.DebugString();
    EXPECT_EQ(r.error().code(), v1::Error::SIM_ONLY);
    EXPECT_EQ(r.error().message(), std::string(what) +
                                       ": sim requests need contourd --sim (this daemon runs "
                                       "the fake backend)");
  }
  EXPECT_EQ(link_.outstanding(), 0U);
}
