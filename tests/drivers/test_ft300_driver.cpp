// The FT 300 force driver against the emulated sensor (Modbus RTU and the 100 Hz stream over a
// pty, backed by the ODE cell's force table): jamming, identification, streaming, the frame
// mapping, polled mode, stale data, saturation, corrupted bytes, hang-up and reconnect.
#include <gtest/gtest.h>

#include <future>
#include <thread>

#include "contourd/drivers/ft300/force_driver.hpp"
#include "contourd/drivers/ft300/modbus_rtu.hpp"
#include "contourd/drivers/manual_clock.hpp"
#include "emulated_cell.hpp"
#include "pty_peer.hpp"

namespace ft = contourd::drivers::ft300;
using contourd::drivers::DeviceState;
using contourd::drivers::ForceFault;
using contourd::drivers::ForceReading;
using contourd::testing::EmulatedCell;
using contourd::testing::LogLines;
using contourd::testing::wait_until;

namespace {

class Ft300Driver : public ::testing::Test {
 protected:
  void bring_up(ft::ForceConfig c) {
    sensor = std::make_unique<ft::Ft300Sensor>(std::move(c));
    ASSERT_FALSE(sensor->configure()) << sensor->last_error();
    ASSERT_FALSE(sensor->activate()) << sensor->last_error();
    ASSERT_TRUE(wait_until([&] { return sensor->read(r); }, 1.0)) << sensor->last_error();
  }
  void bring_up() { bring_up(cell.force_config(log)); }
  bool faults_with(const std::string& text, double timeout_s = 2.0) {
    return wait_until(
        [&] {
          return sensor->state() == DeviceState::kFault &&
                 sensor->last_error().find(text) != std::string::npos;
        },
        timeout_s);
  }

  EmulatedCell cell;
  LogLines log;
  std::unique_ptr<ft::Ft300Sensor> sensor;
  ForceReading r;
};

}  // namespace

TEST(Ft300Frame, ScalesAndRotatesIntoTheTableFrame) {
  ft::ForceConfig c;
  const std::array<std::int16_t, 6> counts{100, -250, 1000,
                                           100, -50,  7};  // docs/protocols.md §3.3 vector
  auto r = ft::to_table_frame(c, counts);
  EXPECT_DOUBLE_EQ(r.fx_n, 1.0);
  EXPECT_DOUBLE_EQ(r.fy_n, -2.5);
  EXPECT_DOUBLE_EQ(r.fz_n, 10.0);
  EXPECT_DOUBLE_EQ(r.tx_nm, 0.1);
  EXPECT_DOUBLE_EQ(r.ty_nm, -0.05);
  EXPECT_DOUBLE_EQ(r.tz_nm, 0.007);
  // Sensor turned +90° about z on the table: table x = -sensor y, table y = sensor x.
  c.xy_matrix = {0.0, -1.0, 1.0, 0.0};
  r = ft::to_table_frame(c, counts);
  EXPECT_DOUBLE_EQ(r.fx_n, 2.5);
  EXPECT_DOUBLE_EQ(r.fy_n, 1.0);
  EXPECT_DOUBLE_EQ(r.tx_nm, 0.05);
  EXPECT_DOUBLE_EQ(r.ty_nm, 0.1);
  c.xy_matrix = {2.0, 0.0, 0.0, 1.0};
  EXPECT_THROW(ft::validate(c), std::invalid_argument);
}

TEST_F(Ft300Driver, JamsThePowerUpStreamAndReadsTheIdentification) {
  sensor = std::make_unique<ft::Ft300Sensor>(cell.force_config(log));
  ASSERT_FALSE(sensor->configure()) << sensor->last_error();
  EXPECT_EQ(sensor->identity(), "FTS 3.0.1, serial 454D553030333030, year 2026");
  EXPECT_GE(cell.emu->stats().stream_stops, 1u);
  EXPECT_TRUE(log.contains("stream stopped (0xFF bursts)")) << log.all();
}

// The stream's rate and stamps on exact time: Ft300OnManualTime below.
TEST_F(Ft300Driver, StreamsTheTableForce) {
  bring_up();
  const ForceReading a = r;
  ASSERT_TRUE(wait_until([&] { return sensor->read(r) && r.seq > a.seq + 10; }, 2.0));
  const auto st = sensor->stats();
  EXPECT_GT(r.t_s, a.t_s);
  // The part's weight on the table (square-60: -2.38 N) and the x-y bias, as the cell reads them.
  const auto f = cell.emu->table_force_n();
  EXPECT_NEAR(r.fz_n, f.z, 0.25);
  EXPECT_NEAR(r.fz_n, -2.38, 0.3);
  EXPECT_NEAR(r.fx_n, f.x, 0.25);
  EXPECT_EQ(st.crc_errors, 0u);
}

TEST_F(Ft300Driver, MapsAForceOnTheSensorIntoTheTableFrame) {
  auto c = cell.force_config(log);
  c.xy_matrix = {0.0, -1.0, 1.0, 0.0};
  bring_up(c);
  cell.emu->apply_fault("force-offset=5,0,0");
  ASSERT_TRUE(wait_until([&] { return sensor->read(r) && r.fy_n > 4.0; }, 1.0)) << r.fy_n;
  EXPECT_NEAR(r.fy_n, 5.0 + cell.emu->table_force_n().x, 0.3);
}

TEST_F(Ft300Driver, PolledModeReadsTheForceRegisters) {
  auto c = cell.force_config(log);
  c.mode = ft::AcquisitionMode::kPolled;
  bring_up(c);
  // The poll period and round trip on exact time: Ft300OnManualTime below.
  const ForceReading a = r;
  ASSERT_TRUE(wait_until([&] { return sensor->read(r) && r.seq > a.seq + 10; }, 2.0));
  EXPECT_GT(sensor->stats().poll_round_trip_s, 0.0);
  EXPECT_NEAR(r.fz_n, -2.38, 0.3);
  cell.emu->apply_fault("force-silent");
  ASSERT_TRUE(faults_with("timeout: no reply to read of registers 180..185 after 3 tries"))
      << sensor->last_error();
}

TEST_F(Ft300Driver, ReportsAStoppedStreamAsStale) {
  auto c = cell.force_config(log);
  c.stale_periods = 5;
  bring_up(c);
  cell.emu->apply_fault("force-stream-stop");
  ASSERT_TRUE(faults_with("stale: no stream frame for")) << sensor->last_error();
  EXPECT_NE(sensor->last_error().find("(5 periods at 100.00 Hz"), std::string::npos)
      << sensor->last_error();
  EXPECT_FALSE(sensor->read(r));
  cell.emu->apply_fault("force-stream-stop=off");
  ASSERT_FALSE(sensor->reset()) << sensor->last_error();
  EXPECT_TRUE(wait_until([&] { return sensor->read(r); }, 1.0));
}

TEST_F(Ft300Driver, ReportsSaturation) {
  bring_up();
  cell.emu->apply_fault("force-offset=0,0,400");
  ASSERT_TRUE(faults_with("saturated: fz = 327.67 N")) << sensor->last_error();
  EXPECT_NE(sensor->last_error().find("range +-300.00 N"), std::string::npos);
  EXPECT_EQ(sensor->force_fault(), ForceFault::kSaturated);
}

TEST_F(Ft300Driver, CountsCorruptFramesAndKeepsStreaming) {
  bring_up();
  cell.emu->apply_fault("force-corrupt=0.003");
  std::this_thread::sleep_for(std::chrono::milliseconds(700));
  EXPECT_EQ(sensor->state(), DeviceState::kActive) << sensor->last_error();
  EXPECT_GT(sensor->stats().crc_errors + sensor->stats().dropped_bytes, 0u);
  // Every byte dropped: stale.
  cell.emu->apply_fault("force-drop=1");
  ASSERT_TRUE(faults_with("stale: no stream frame")) << sensor->last_error();
}

TEST_F(Ft300Driver, ReconnectsAfterAHangUp) {
  bring_up();
  cell.emu->apply_fault("force-hangup=0.2");
  ASSERT_TRUE(faults_with("serial device hung up", 1.0)) << sensor->last_error();
  ASSERT_TRUE(wait_until([&] { return sensor->state() == DeviceState::kActive; }, 3.0))
      << sensor->last_error();
  EXPECT_EQ(sensor->stats().reconnects, 1u);
  const auto seq = r.seq;
  EXPECT_TRUE(wait_until([&] { return sensor->read(r) && r.seq > seq + 5; }, 1.0));
  EXPECT_TRUE(log.contains("reconnected")) << log.all();
}

TEST_F(Ft300Driver, StopsTheStreamOnDeactivate) {
  bring_up();
  const auto stops = cell.emu->stats().stream_stops;
  ASSERT_FALSE(sensor->deactivate());
  EXPECT_EQ(sensor->state(), DeviceState::kInactive);
  EXPECT_EQ(cell.emu->stats().stream_stops, stops + 1);
  const auto frames = cell.emu->stats().stream_frames;
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  EXPECT_EQ(cell.emu->stats().stream_frames, frames);
  ASSERT_FALSE(sensor->activate()) << sensor->last_error();
  EXPECT_TRUE(wait_until([&] { return cell.emu->stats().stream_frames > frames + 3; }, 1.0));
}

TEST(Ft300PacedLink, StreamKeepsItsRateAndPollingIsLimitedByTheWireAt19200) {
  EmulatedCell cell(true, 0, 19200);
  LogLines log;
  {
    ft::Ft300Sensor s(cell.force_config(log));
    ASSERT_FALSE(s.configure()) << s.last_error();
    ASSERT_FALSE(s.activate()) << s.last_error();
    std::this_thread::sleep_for(std::chrono::milliseconds(1300));
    std::printf("ft300 stream on a pty paced at 19200 baud: %.1f samples/s\n", s.stats().rate_hz);
    // 16 bytes = 8.3 ms of the 10 ms period: the line carries it (a loaded machine loses some).
    EXPECT_LT(s.stats().rate_hz,
              106.0);  // a late tick sends its frame and the next one close together
    EXPECT_GT(s.stats().rate_hz, 60.0);
    EXPECT_EQ(s.state(), DeviceState::kActive) << s.last_error();
  }
  auto c = cell.force_config(log);
  c.mode = ft::AcquisitionMode::kPolled;
  ft::Ft300Sensor s(c);
  ASSERT_FALSE(s.configure()) << s.last_error();
  ASSERT_FALSE(s.activate()) << s.last_error();
  std::this_thread::sleep_for(std::chrono::milliseconds(1300));
  const auto st = s.stats();
  std::printf(
      "ft300 polled on a pty paced at 19200 baud: %.1f samples/s, round trip %.2f ms (computed "
      "13.0 ms, 77 Hz)\n",
      st.rate_hz, st.poll_round_trip_s * 1e3);
  // 8 request + 17 reply bytes = 250 bits = 13.0 ms per poll: at most 77 Hz.
  EXPECT_LT(st.rate_hz, 79.0);
  EXPECT_GT(st.rate_hz, 30.0);
  EXPECT_GT(st.poll_round_trip_s, 0.0125);
}

// ---- On manual time: the sensor played by the test ------------------------------------------
// The driver runs on a ManualClock; the test plays the sensor on a pty in lock-step (Modbus RTU
// slave 9: registers 500..502 "FTS" + version, 510..513 serial, 514 year, 180..185 the force;
// 410 = 0x0200 starts the 16-byte stream) and moves the clock only while the driver waits, so
// the bring-up waits, the stream's stamps and rate, the poll period, the round trip, the
// Modbus timeouts and the stale fault come at exact times.

namespace {

using contourd::drivers::from_seconds;
using contourd::drivers::ManualClock;
using contourd::drivers::to_seconds;
using contourd::testing::driver_waits;
using contourd::testing::eventually;
using contourd::testing::PtyPeer;
using std::chrono::milliseconds;
using std::chrono::nanoseconds;
namespace modbus = contourd::drivers::modbus;
using Clock = contourd::drivers::Clock;

class Ft300OnManualTime : public ::testing::Test {
 protected:
  ft::ForceConfig config() {
    ft::ForceConfig c;
    c.serial.path = pty.path();
    c.clock = &clock;
    c.log = log.sink();
    return c;
  }

  /// The next Modbus request the driver wrote (fails the test after 2 s of wall time).
  modbus::Request request() {
    frame = pty.read(7);
    if (frame.size() == 7) {
      const auto n = modbus::request_size(frame);
      if (n > 7) {
        const auto rest = pty.read(n - 7);
        frame.insert(frame.end(), rest.begin(), rest.end());
      }
    }
    modbus::Request r;
    EXPECT_EQ(modbus::decode_request(frame, r), modbus::ReplyStatus::kOk)
        << "no request: " << frame.size() << " bytes";
    return r;
  }
  /// Answers the next request, an FC03 read of `address`, with `values`.
  void answer_read(std::uint16_t address, std::vector<std::uint16_t> values) {
    const auto r = request();
    ASSERT_EQ(r.function, modbus::kReadHoldingRegisters);
    ASSERT_EQ(r.address, address);
    ASSERT_EQ(r.count, values.size());
    std::array<std::uint8_t, 64> out{};
    pty.write(std::span(out.data(), modbus::build_read_reply(ft::kSlaveId, values, out)));
  }
  /// configure() or reset(): a quiet line for quiet_s, the settle wait, the identification.
  void bring_up_waits(const ft::ForceConfig& c) {
    ASSERT_TRUE(driver_waits(clock));
    clock.advance(from_seconds(c.quiet_s));
    ASSERT_TRUE(driver_waits(clock));
    clock.advance(from_seconds(c.settle_s));
    answer_read(ft::kRegFirmware, {0x4654, 0x5303, 0x0001});  // "FTS" 3.0.1
    answer_read(ft::kRegSerialNumber, {0x454D, 0x5530, 0x3033, 0x3030});
    answer_read(ft::kRegProductionYear, {2026});
  }
  /// Answers the stream start: the FC16 echo of register 410.
  void answer_stream_start() {
    const auto r = request();
    ASSERT_EQ(r.function, modbus::kWriteMultipleRegisters);
    ASSERT_EQ(r.address, ft::kRegStreamControl);
    ASSERT_EQ(r.count, 1);
    ASSERT_EQ(r.values[0] << 8 | r.values[1], ft::kStreamStartValue);
    std::array<std::uint8_t, 8> out{};
    pty.write(std::span(out.data(), modbus::build_write_echo(ft::kSlaveId, 410, 1, out)));
  }
  void configure(ft::Ft300Sensor& s, const ft::ForceConfig& c) {
    auto done = std::async(std::launch::async, [&] { return s.configure(); });
    bring_up_waits(c);
    ASSERT_FALSE(done.get()) << s.last_error();
  }
  void activate_stream(ft::Ft300Sensor& s) {
    auto done = std::async(std::launch::async, [&] { return s.activate(); });
    answer_stream_start();
    ASSERT_FALSE(done.get()) << s.last_error();
    ASSERT_TRUE(driver_waits(clock));
  }
  /// One stream frame: fz = -2.38 N, mz = 0.007 N*m, fx = `fx_counts` / 100 N.
  void send_frame(ft::Ft300Sensor& s, std::int16_t fx_counts) {
    const auto before = s.stats().samples;
    ft::StreamFrame f;
    f.counts = {fx_counts, 0, -238, 0, 0, 7};
    std::array<std::uint8_t, ft::kFrameBytes> out{};
    pty.write(std::span(out.data(), ft::build_stream_frame(f, out)));
    ASSERT_TRUE(eventually([&] { return s.stats().samples > before; }));
  }
  /// Moves the clock on by `d` and waits for the driver's next wait (or its fault).
  void step(ft::Ft300Sensor& s, Clock::Duration d) {
    clock.advance(d);
    ASSERT_TRUE(driver_waits(clock, [&] { return s.state() == DeviceState::kFault; }));
  }

  ManualClock clock;
  PtyPeer pty;
  LogLines log;
  std::vector<std::uint8_t> frame;
};

}  // namespace

TEST_F(Ft300OnManualTime, StreamsAtOneHundredHertzAndFaultsStaleAtExactlyTheAge) {
  const auto c = config();
  ft::Ft300Sensor s(c);
  configure(s, c);
  EXPECT_EQ(s.identity(), "FTS 3.0.1, serial 454D553030333030, year 2026");
  EXPECT_EQ(clock.now(), from_seconds(c.quiet_s + c.settle_s)) << "the bring-up's two waits";
  activate_stream(s);
  const auto t0 = clock.now();
  constexpr auto kHalf = milliseconds(5);  // the driver checks the stream every half period
  ForceReading r;
  for (int k = 0; k <= 100; ++k) {
    send_frame(s, static_cast<std::int16_t>(k));
    ASSERT_TRUE(s.read(r));
    ASSERT_DOUBLE_EQ(r.t_s, to_seconds(t0 + k * milliseconds(10))) << "frame " << k;
    ASSERT_DOUBLE_EQ(r.fx_n, k / 100.0);
    step(s, kHalf);
    step(s, kHalf);
  }
  EXPECT_DOUBLE_EQ(r.fz_n, -2.38);
  EXPECT_DOUBLE_EQ(r.tz_nm, 0.007);
  const auto st = s.stats();
  EXPECT_EQ(st.samples, 101U);
  // The meter's window from activation to the frame 1 s later holds 101 frames.
  EXPECT_DOUBLE_EQ(st.rate_hz, 101.0);
  EXPECT_EQ(st.crc_errors, 0U);
  EXPECT_EQ(pty.drain().size(), 0U) << "the driver wrote nothing while streaming";
  // The stream stops after the frame at t0 + 1 s. stale_periods 5: 50 ms is not yet stale...
  const auto last = t0 + milliseconds(1000);
  while (clock.now() < last + milliseconds(50)) step(s, kHalf);
  EXPECT_EQ(s.state(), DeviceState::kActive) << s.last_error();
  EXPECT_TRUE(s.read(r));
  // ...the check half a period later is.
  step(s, kHalf);
  EXPECT_EQ(s.state(), DeviceState::kFault);
  EXPECT_EQ(s.last_error(),
            "stale: no stream frame for 55 ms (5 periods at 100.00 Hz; 0 CRC errors, 0 bytes "
            "dropped)");
  EXPECT_FALSE(s.read(r));
  // reset(): jam (a quiet line), identify, start the stream again.
  auto reset = std::async(std::launch::async, [&] { return s.reset(); });
  bring_up_waits(c);
  answer_stream_start();
  ASSERT_FALSE(reset.get()) << s.last_error();
  EXPECT_EQ(s.state(), DeviceState::kActive);
  ASSERT_TRUE(driver_waits(clock));
  send_frame(s, 5);
  EXPECT_TRUE(s.read(r));
  EXPECT_DOUBLE_EQ(r.t_s, to_seconds(clock.now()));
}

TEST_F(Ft300OnManualTime, PollsOncePerPeriodAndTimesOutAfterExactlyThreeTries) {
  auto c = config();
  c.mode = ft::AcquisitionMode::kPolled;
  ft::Ft300Sensor s(c);
  configure(s, c);
  ASSERT_FALSE(s.activate()) << s.last_error();
  const auto t0 = clock.now();
  const auto period = from_seconds(c.poll_period_s);
  constexpr auto kReply = milliseconds(2);  // the sensor's answer, request to reply
  ForceReading r;
  for (int k = 0; k < 100; ++k) {
    // The poll of period k is written at t0 + k periods, not a tick before.
    ASSERT_EQ(clock.now(), t0 + k * period);
    const auto before = s.stats().samples;
    const auto req = request();
    ASSERT_EQ(req.address, ft::kRegForceX);
    ASSERT_EQ(req.count, 6);
    clock.advance(kReply);
    std::array<std::uint8_t, 32> out{};
    const std::vector<std::uint16_t> regs{static_cast<std::uint16_t>(k), 0, 0xFF12, 0, 0, 0};
    pty.write(std::span(out.data(), modbus::build_read_reply(ft::kSlaveId, regs, out)));
    ASSERT_TRUE(eventually([&] { return s.stats().samples > before; }));
    ASSERT_TRUE(s.read(r));
    ASSERT_DOUBLE_EQ(r.t_s, to_seconds(t0 + k * period + kReply));
    ASSERT_DOUBLE_EQ(r.fx_n, k / 100.0);
    ASSERT_DOUBLE_EQ(r.fz_n, -2.38);  // 0xFF12 = -238
    ASSERT_TRUE(driver_waits(clock));
    EXPECT_TRUE(pty.drain().empty()) << "a request before the period was over";
    clock.advance(period - kReply);
  }
  const auto st = s.stats();
  EXPECT_EQ(st.samples, 100U);
  EXPECT_DOUBLE_EQ(st.poll_round_trip_s, to_seconds(kReply));
  EXPECT_EQ(st.modbus_retries, 0U);
  // The sensor falls silent: each try waits transaction_timeout_s, then the next goes out.
  const auto timeout = from_seconds(c.transaction_timeout_s);
  for (int attempt = 1; attempt <= c.retries + 1; ++attempt) {
    const auto req = request();
    ASSERT_EQ(req.address, ft::kRegForceX) << "attempt " << attempt;
    ASSERT_TRUE(driver_waits(clock));
    clock.advance(timeout - nanoseconds(1));
    EXPECT_TRUE(pty.drain().empty()) << "attempt " << attempt << " retried early";
    EXPECT_EQ(s.state(), DeviceState::kActive);
    clock.advance(nanoseconds(1));
  }
  ASSERT_TRUE(eventually([&] { return s.state() == DeviceState::kFault; }));
  EXPECT_EQ(s.last_error(), "timeout: no reply to read of registers 180..185 after 3 tries");
  EXPECT_EQ(s.stats().modbus_retries, 2U);
  EXPECT_FALSE(s.read(r));
}
