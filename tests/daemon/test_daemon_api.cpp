// The built contourd driven through its API: requests, the lease, every error path of the
// framing, and many clients at once while a trace runs.
#include <gtest/gtest.h>
#include <sys/stat.h>

#include <algorithm>
#include <atomic>
#include <map>
#include <random>

#include "harness.hpp"

using namespace contourd::test;

namespace {

v1::Request start_trace_request(const std::map<std::string, double>& params = {},
                                const std::string& name = "t") {
  v1::Request r;
  auto* st = r.mutable_start_trace();
  st->set_name(name);
  for (const auto& [k, v] : params) (*st->mutable_params())[k] = v;
  return r;
}

void expect_error(const v1::Response& r, v1::Error::Code code, const std::string& field) {
  ASSERT_TRUE(r.has_error()) << r.DebugString();
  EXPECT_EQ(r.error().code(), code) << r.DebugString();
  EXPECT_EQ(r.error().field(), field) << r.DebugString();
  EXPECT_FALSE(r.error().message().empty());
}

class DaemonApi : public ::testing::Test {
 protected:
  void SetUp() override { daemon_ = std::make_unique<Daemon>(make_temp_dir("api")); }
  void TearDown() override {
    if (HasFailure())
      std::fprintf(stderr, "--- contourd log ---\n%s\n", daemon_->log_text().c_str());
  }
  std::unique_ptr<Daemon> daemon_;
};

}  // namespace

TEST_F(DaemonApi, AnswersGetStatusWithTheSimBackendIdle) {
  Client c(daemon_->socket_path());
  const auto s = c.status();
  EXPECT_EQ(s.backend(), "sim");
  EXPECT_EQ(s.activity(), v1::ACTIVITY_IDLE);
  EXPECT_EQ(s.joint_q_rad_size(), 5);
  EXPECT_EQ(s.connected_clients(), 1U);
  EXPECT_GT(s.loop().cycles(), 0U);
  EXPECT_EQ(s.loop().period_s(), 0.001);
  EXPECT_FALSE(s.lease_held());
}

TEST_F(DaemonApi, GetConfigReportsTheEffectiveConfiguration) {
  Client c(daemon_->socket_path());
  v1::Request r;
  r.mutable_get_config();
  const auto resp = c.call(r);
  ASSERT_TRUE(resp.has_config()) << resp.DebugString();
  EXPECT_EQ(resp.config().backend(), "sim");
  EXPECT_EQ(resp.config().max_frame_bytes(), 1U << 20);
  EXPECT_EQ(resp.config().db_path(), daemon_->db_path());
  ASSERT_EQ(resp.config().listen_size(), 1);
  EXPECT_EQ(resp.config().listen(0), "unix:" + daemon_->socket_path());
  EXPECT_NE(resp.config().toml().find("[tracker.params]"), std::string::npos);
  EXPECT_EQ(resp.config().default_params().at("step_m"), 0.001);
  EXPECT_EQ(resp.config().joint_count(), 5U);
}

TEST_F(DaemonApi, CreatesTheUnixSocketWithMode0660) {
  struct stat st {};
  ASSERT_EQ(::stat(daemon_->socket_path().c_str(), &st), 0);
  EXPECT_TRUE(S_ISSOCK(st.st_mode));
  EXPECT_EQ(st.st_mode & 0777, 0660U);
}

TEST_F(DaemonApi, LeaseRulesHold) {
  Client a(daemon_->socket_path()), b(daemon_->socket_path());
  // Nobody holds it: control requests are refused.
  expect_error(b.call(start_trace_request()), v1::Error::NOT_LEASE_HOLDER, "");
  {
    v1::Request r;
    r.mutable_home();
    expect_error(b.call(r), v1::Error::NOT_LEASE_HOLDER, "");
  }
  auto ra = a.acquire();
  ASSERT_TRUE(ra.has_control()) << ra.DebugString();
  EXPECT_TRUE(ra.control().holder());
  EXPECT_TRUE(a.status().you_hold_control());
  EXPECT_TRUE(b.status().lease_held());
  EXPECT_FALSE(b.status().you_hold_control());
  expect_error(b.acquire(), v1::Error::LEASE_HELD, "");
  for (auto kind : {0, 1, 2, 3}) {
    v1::Request r;
    if (kind == 0) r.mutable_abort();
    if (kind == 1) r.mutable_reset_fault();
    if (kind == 2) r.mutable_start_replay()->set_contour_id(1);
    if (kind == 3) *r.mutable_start_trace() = v1::StartTrace();
    expect_error(b.call(r), v1::Error::NOT_LEASE_HOLDER, "");
  }
  // Reading is open to everyone.
  {
    v1::Request r;
    r.mutable_list_contours();
    EXPECT_TRUE(b.call(r).has_contours());
  }
  // EStop is accepted from every client.
  {
    v1::Request r;
    r.mutable_estop();
    const auto resp = b.call(r);
    ASSERT_TRUE(resp.has_ack()) << resp.DebugString();
    bool ok = false;
    const auto s = wait_status(
        a, [](const v1::Status& s) { return s.activity() == v1::ACTIVITY_FAULT; }, 5.0, &ok);
    EXPECT_TRUE(ok) << s.DebugString();
    EXPECT_EQ(s.fault(), v1::FAULT_ESTOP);
  }
  // Only the holder may reset.
  {
    v1::Request r;
    r.mutable_reset_fault();
    expect_error(b.call(r), v1::Error::NOT_LEASE_HOLDER, "");
    bool ok = false;
    const auto deadline = Clock::now() + std::chrono::seconds(10);
    while (!ok && Clock::now() < deadline) {
      ok = a.call(r).has_ack();
      if (!ok) std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    EXPECT_TRUE(ok);
    EXPECT_NE(a.status().activity(), v1::ACTIVITY_FAULT);
  }
  // Release hands it on; a disconnect ends it.
  {
    v1::Request r;
    r.mutable_release_control();
    const auto resp = a.call(r);
    ASSERT_TRUE(resp.has_control());
    EXPECT_FALSE(resp.control().holder());
  }
  EXPECT_TRUE(b.acquire().control().holder());
  expect_error(a.acquire(), v1::Error::LEASE_HELD, "");
  b.close();
  bool freed = false;
  const auto deadline = Clock::now() + std::chrono::seconds(5);
  while (!freed && Clock::now() < deadline) {
    freed = a.acquire().has_control();
    if (!freed) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  EXPECT_TRUE(freed);
}

TEST_F(DaemonApi, BadParametersGetATypedErrorNamingTheField) {
  Client c(daemon_->socket_path());
  ASSERT_TRUE(c.acquire().has_control());
  expect_error(c.call(start_trace_request({{"step_mm", 1.0}})), v1::Error::INVALID_ARGUMENT,
               "start_trace.params.step_mm");
  expect_error(c.call(start_trace_request({{"bias_samples", 2.5}})), v1::Error::INVALID_ARGUMENT,
               "start_trace.params.bias_samples");
  expect_error(c.call(start_trace_request({{"estimate_friction", 3}})), v1::Error::INVALID_ARGUMENT,
               "start_trace.params.estimate_friction");
  // Consistent-looking values that validate() refuses: the band above the jam force.
  {
    const auto r = c.call(start_trace_request({{"f_band_max_n", 20.0}, {"f_jam_n", 10.0}}));
    ASSERT_TRUE(r.has_error()) << r.DebugString();
    EXPECT_EQ(r.error().code(), v1::Error::INVALID_ARGUMENT);
    EXPECT_EQ(r.error().field().rfind("start_trace.params.", 0), 0U) << r.error().field();
  }
  {
    v1::Request r;
    r.mutable_start_trace()->set_start_x_mm(-100);
    expect_error(c.call(r), v1::Error::INVALID_ARGUMENT, "start_trace.start_y_mm");
  }
  {
    v1::Request r;
    r.mutable_start_trace()->set_start_x_mm(900);
    r.mutable_start_trace()->set_start_y_mm(0);
    expect_error(c.call(r), v1::Error::INVALID_ARGUMENT, "start_trace.start_x_mm");
  }
  {
    v1::Request r;
    r.mutable_start_trace()->set_mode(static_cast<v1::TraceMode>(42));
    expect_error(c.call(r), v1::Error::INVALID_ARGUMENT, "start_trace.mode");
  }
  {
    v1::Request r;
    r.mutable_subscribe()->set_rate_hz(0);
    expect_error(c.call(r), v1::Error::INVALID_ARGUMENT, "subscribe.rate_hz");
    r.mutable_subscribe()->set_rate_hz(5000);
    expect_error(c.call(r), v1::Error::INVALID_ARGUMENT, "subscribe.rate_hz");
  }
  {
    v1::Request r;
    r.mutable_get_contour()->set_id(999);
    expect_error(c.call(r), v1::Error::NOT_FOUND, "get_contour.id");
    r.mutable_get_contour()->set_limit(100000);
    expect_error(c.call(r), v1::Error::INVALID_ARGUMENT, "get_contour.limit");
  }
  {
    v1::Request r;
    r.mutable_list_contours()->set_limit(5000);
    expect_error(c.call(r), v1::Error::INVALID_ARGUMENT, "list_contours.limit");
  }
  {
    v1::Request r;
    r.mutable_delete_contour()->set_id(999);
    expect_error(c.call(r), v1::Error::NOT_FOUND, "delete_contour.id");
  }
  {
    v1::Request r;
    r.mutable_start_replay()->set_contour_id(999);
    expect_error(c.call(r), v1::Error::NOT_FOUND, "start_replay.contour_id");
    r.mutable_start_replay()->set_speed_scale(2.0);
    expect_error(c.call(r), v1::Error::INVALID_ARGUMENT, "start_replay.speed_scale");
    r.mutable_start_replay()->set_speed_scale(0.5);
    r.mutable_start_replay()->set_normal_offset_mm(-1);
    expect_error(c.call(r), v1::Error::INVALID_ARGUMENT, "start_replay.normal_offset_mm");
  }
  // After all that the connection and the tracker are fine.
  EXPECT_EQ(c.status().activity(), v1::ACTIVITY_IDLE);
}

TEST_F(DaemonApi, NamesWithControlCharactersOrTooLongAreRefusedNamingTheField) {
  Client c(daemon_->socket_path());
  ASSERT_TRUE(c.acquire().has_control());
  const auto refused = [&](v1::Request r, const std::string& field, const std::string& says) {
    const auto resp = c.call(std::move(r));
    expect_error(resp, v1::Error::INVALID_ARGUMENT, field);
    EXPECT_NE(resp.error().message().find(says), std::string::npos) << resp.DebugString();
  };
  const std::string long_name(257, 'n');
  refused(start_trace_request({}, "left\nside"), "start_trace.name",
          "start_trace.name has a control character at position 4");
  refused(start_trace_request({}, long_name), "start_trace.name",
          "start_trace.name is 257 bytes long, at most 256");
  {
    v1::Request r;
    r.mutable_calibrate()->set_artefact_name("plate\x1b[2J.json");
    refused(r, "calibrate.artefact_name", "control character at position 5");
    r.mutable_calibrate()->set_artefact_name(long_name);
    refused(r, "calibrate.artefact_name", "257 bytes long");
  }
  const std::string part =
      R"({"name": "sq\u0007", "units": "mm", "outline": [[-30,-30],[30,-30],[30,30],[-30,30]],)"
      R"( "height_mm": 25, "pose": {"x_mm": 60, "y_mm": 0, "theta_deg": 0}})";
  {
    v1::Request r;
    r.mutable_sim_place_part()->set_part_json(part);
    r.mutable_sim_place_part()->set_source("sq\xc2\x85.json");  // U+0085, a C1 control
    refused(r, "sim_place_part.source", "control character at position 2");
    r.mutable_sim_place_part()->set_source("sq.json");
    refused(r, "sim_place_part.part_json",
            "sq.json: the part file's \"name\" has a control character at position 2");
  }
  {
    v1::Request r;
    r.mutable_take_control()->set_reason("shift\rchange");
    refused(r, "take_control.reason", "control character at position 5");
    r.mutable_take_control()->set_reason(std::string(256, 'r'));  // the longest taken
    EXPECT_TRUE(c.call(r).has_control());
  }
  // Nothing was stored or started, and the part on the table is not the refused one.
  v1::Request list;
  list.mutable_list_contours();
  EXPECT_EQ(c.call(list).contours().contours_size(), 0);
  v1::Request cfg;
  cfg.mutable_get_config();
  EXPECT_NE(c.call(cfg).config().object(), "sq.json");
  EXPECT_EQ(c.status().activity(), v1::ACTIVITY_IDLE);
}

TEST_F(DaemonApi, UnknownRequestTypeGetsUnknownRequestWithItsId) {
  Client c(daemon_->socket_path());
  // request_id = 7 (field 1), then field 99 (length-delimited, empty): a body from the future.
  const std::string body = std::string("\x08\x07", 2) + std::string("\x9a\x06\x00", 3);
  c.send_raw(varint(static_cast<std::uint32_t>(body.size())) + body);
  auto m = c.recv();
  ASSERT_TRUE(m && m->has_response());
  EXPECT_EQ(m->response().request_id(), 7U);
  expect_error(m->response(), v1::Error::UNKNOWN_REQUEST, "body");
  // A request with no body at all.
  v1::Request empty;
  expect_error(c.call(empty), v1::Error::UNKNOWN_REQUEST, "body");
  EXPECT_EQ(c.status().connected_clients(), 1U);
}

TEST_F(DaemonApi, GarbageFrameGetsMalformedFrameAndTheConnectionStaysUsable) {
  Client c(daemon_->socket_path());
  const std::string garbage = "\xff\xff\xff\xff\xff\xff\xff";  // invalid tag, truncated varint
  c.send_raw(varint(static_cast<std::uint32_t>(garbage.size())) + garbage);
  auto m = c.recv();
  ASSERT_TRUE(m && m->has_response());
  expect_error(m->response(), v1::Error::MALFORMED_FRAME, "");
  EXPECT_EQ(c.status().backend(), "sim");
}

TEST_F(DaemonApi, RandomGarbageNeverCrashesTheDaemon) {
  std::mt19937 rng(7);
  for (int round = 0; round < 20; ++round) {
    Client c(daemon_->socket_path());
    std::string junk(std::uniform_int_distribution<int>(1, 3000)(rng), '\0');
    for (auto& ch : junk) ch = static_cast<char>(rng());
    try {
      c.send_raw(junk);
    } catch (const std::exception&) {
      // the daemon may already have closed on a bad prefix
    }
    while (c.recv(0.2)) {
    }
  }
  Client fresh(daemon_->socket_path());
  EXPECT_EQ(fresh.status().backend(), "sim");
  EXPECT_TRUE(daemon_->running());
}

TEST_F(DaemonApi, InvalidLengthPrefixGetsAnErrorAndAClose) {
  Client c(daemon_->socket_path());
  c.send_raw(std::string(6, '\xff'));
  auto m = c.recv();
  ASSERT_TRUE(m && m->has_response());
  expect_error(m->response(), v1::Error::MALFORMED_FRAME, "");
  EXPECT_FALSE(c.recv(5.0));
  EXPECT_TRUE(c.eof());
}

TEST_F(DaemonApi, OversizedFrameGetsFrameTooLargeThenAClose) {
  Client c(daemon_->socket_path());
  Client bystander(daemon_->socket_path());
  c.send_raw(varint(2U << 20) + std::string(100000, 'x'));
  auto m = c.recv();
  ASSERT_TRUE(m && m->has_response());
  expect_error(m->response(), v1::Error::FRAME_TOO_LARGE, "");
  EXPECT_NE(m->response().error().message().find("1048576"), std::string::npos);
  EXPECT_FALSE(c.recv(5.0));
  EXPECT_TRUE(c.eof());
  EXPECT_EQ(bystander.status().backend(), "sim");
  EXPECT_NE(daemon_->log_text().find("exceeds the limit"), std::string::npos);
}

TEST_F(DaemonApi, TruncatedFrameIsDroppedAndLogged) {
  {
    Client c(daemon_->socket_path());
    c.send_raw(varint(100) + std::string(10, 'x'));
  }
  Client c(daemon_->socket_path());
  EXPECT_EQ(c.status().backend(), "sim");
  bool logged = false;
  for (int i = 0; i < 100 && !logged; ++i) {
    logged = daemon_->log_text().find("truncated frame") != std::string::npos;
    if (!logged) std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_TRUE(logged) << daemon_->log_text();
}

TEST_F(DaemonApi, AClientThatNeverReadsDoesNotStallOthers) {
  Client hog(daemon_->socket_path());
  v1::Request sub;
  sub.mutable_subscribe()->set_rate_hz(200);
  hog.send(sub);
  // Flood requests without reading a byte.
  v1::Request gs;
  gs.mutable_get_status();
  const std::string f = frame(gs);
  std::string burst;
  for (int i = 0; i < 2000; ++i) burst += f;
  ::fcntl(hog.fd(), F_SETFL, O_NONBLOCK);
  (void)::send(hog.fd(), burst.data(), burst.size(), MSG_NOSIGNAL);
  Client other(daemon_->socket_path());
  const auto t0 = Clock::now();
  for (int i = 0; i < 50; ++i) (void)other.status();
  EXPECT_LT(std::chrono::duration<double>(Clock::now() - t0).count(), 5.0);
}

// ---------------------------------------------------------------------------------------------

TEST_F(DaemonApi, ThirtyTwoClientsAndSubscribersWhileTracing) {
  // Real time here: the trace must outlast the test, and the tracker thread runs at 1 kHz as on
  // a real cell.
  Daemon::Options o;
  o.sim_speed = "1";
  daemon_ = std::make_unique<Daemon>(make_temp_dir("rtt"), o);
  Client ctl(daemon_->socket_path());
  ASSERT_TRUE(ctl.acquire().has_control());
  // A slow trace, started close to the part, so it is walking round the part during the
  // whole measurement.
  auto req = start_trace_request({{"tangential_speed_m_s", 0.01}});
  req.mutable_start_trace()->set_start_x_mm(-45.0);
  req.mutable_start_trace()->set_start_y_mm(0.0);
  auto resp = ctl.call(req);
  ASSERT_TRUE(resp.has_trace_started()) << resp.DebugString();
  bool tracing = false;
  const auto st = wait_status(
      ctl, [](const v1::Status& s) { return s.phase() == v1::PHASE_TRACE; }, 30.0, &tracing);
  ASSERT_TRUE(tracing) << st.DebugString();

  // One client alone first.
  std::vector<double> solo;
  {
    Client c(daemon_->socket_path());
    for (int i = 0; i < 300; ++i) {
      const auto t0 = Clock::now();
      (void)c.status();
      solo.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
    }
  }
  constexpr int kClients = 32;
  constexpr int kCalls = 150;
  std::vector<std::vector<double>> rtt(kClients);
  std::atomic<int> failures{0};
  std::atomic<int> status_pushes{0};
  std::vector<std::thread> threads;
  for (int k = 0; k < kClients; ++k) {
    threads.emplace_back([&, k] {
      try {
        Client c(daemon_->socket_path());
        if (k % 2 == 0) {
          v1::Request sub;
          sub.mutable_subscribe()->set_rate_hz(50);
          sub.mutable_subscribe()->set_events(true);
          if (!c.call(sub).has_subscribed()) ++failures;
        }
        for (int i = 0; i < kCalls; ++i) {
          const auto t0 = Clock::now();
          const auto s = c.status();
          rtt[k].push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
          if (s.backend() != "sim") ++failures;
        }
        for (const auto& m : c.pushes())
          if (m.has_status_update()) ++status_pushes;
      } catch (const std::exception& e) {
        std::fprintf(stderr, "client %d: %s\n", k, e.what());
        ++failures;
      }
    });
  }
  for (auto& t : threads) t.join();
  EXPECT_EQ(failures.load(), 0);
  EXPECT_GT(status_pushes.load(), kClients / 2);
  std::vector<double> all;
  for (const auto& v : rtt) all.insert(all.end(), v.begin(), v.end());
  ASSERT_EQ(all.size(), static_cast<std::size_t>(kClients * kCalls));
  auto pct = [](std::vector<double> v, double q) {
    std::sort(v.begin(), v.end());
    return v[static_cast<std::size_t>(q * static_cast<double>(v.size() - 1))];
  };
  const auto s = ctl.status();
  std::printf(
      "GetStatus round trip while tracing (phase %s): 1 client p50 %.0f us p99 %.0f us; "
      "%d clients p50 %.0f us p99 %.0f us\n",
      s.phase_name().c_str(), pct(solo, 0.5), pct(solo, 0.99), kClients, pct(all, 0.5),
      pct(all, 0.99));
  RecordProperty("rtt_1_p50_us", static_cast<int>(pct(solo, 0.5)));
  RecordProperty("rtt_1_p99_us", static_cast<int>(pct(solo, 0.99)));
  RecordProperty("rtt_32_p50_us", static_cast<int>(pct(all, 0.5)));
  RecordProperty("rtt_32_p99_us", static_cast<int>(pct(all, 0.99)));
  EXPECT_EQ(s.phase(), v1::PHASE_TRACE) << "the trace should still run: " << s.DebugString();
  std::printf(
      "tracker loop at 1 kHz during the test: %lu cycles, %lu overruns, cycle p50 %.1f us, p99 "
      "%.1f us, "
      "max %.0f us, wake-up lateness max %.0f us\n",
      static_cast<unsigned long>(s.loop().cycles()),
      static_cast<unsigned long>(s.loop().overruns()), s.loop().cycle_p50_us(),
      s.loop().cycle_p99_us(), s.loop().cycle_max_us(), s.loop().jitter_max_us());
  EXPECT_LT(pct(all, 0.99), 200000.0);
  v1::Request abort;
  abort.mutable_abort();
  EXPECT_TRUE(ctl.call(abort).has_ack());
}
