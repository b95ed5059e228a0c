// The FT 300 force driver against the emulated sensor (Modbus RTU and the 100 Hz stream over a
// pty, backed by the ODE cell's force table): jamming, identification, streaming, the frame
// mapping, polled mode, stale data, saturation, corrupted bytes, hang-up and reconnect.
#include <gtest/gtest.h>

#include <thread>

#include "contourd/drivers/ft300/force_driver.hpp"
#include "emulated_cell.hpp"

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

TEST_F(Ft300Driver, StreamsTheTableForceAtOneHundredHertz) {
  bring_up();
  std::this_thread::sleep_for(std::chrono::milliseconds(1300));
  const auto st = sensor->stats();
  std::printf("ft300 stream over pty: %.1f samples/s\n", st.rate_hz);
  EXPECT_NEAR(st.rate_hz, 100.0, 8.0);
  const ForceReading a = r;
  ASSERT_TRUE(sensor->read(r));
  EXPECT_GT(r.seq, a.seq);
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
  std::this_thread::sleep_for(std::chrono::milliseconds(1200));
  const auto st = sensor->stats();
  // 100 Hz nominal; late wake-ups on a loaded machine lose polls (70-100 Hz seen), never add any.
  EXPECT_LT(st.rate_hz, 103.0);
  EXPECT_GT(st.rate_hz, 50.0);
  EXPECT_GT(st.poll_round_trip_s, 0.0);
  std::printf("ft300 polled over pty: %.1f samples/s, round trip %.3f ms\n", st.rate_hz,
              st.poll_round_trip_s * 1e3);
  ASSERT_TRUE(sensor->read(r));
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
