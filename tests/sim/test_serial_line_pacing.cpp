// The emulated serial line's pacing (sim/src/pty_line.hpp) on given times, no clock: what the
// wall-clock serial figures (tests/cell/serial_link_figures.cpp, run by scripts/bench) can only
// bound on a loaded machine holds here exactly. A Dynamixel cycle (Sync Write, Sync Read request,
// five status packets) takes the wire time drivers/.../dynamixel/timing.hpp computes, so no cycle
// beats the wire and the cycle rate is at most its limit; a request that arrives while the line
// still carries replies waits for it (half duplex).
#include <gtest/gtest.h>

#include <random>
#include <vector>

#include "contourd/drivers/dynamixel/timing.hpp"
#include "pty_line.hpp"

namespace contourd::sim::detail {
namespace {

namespace timing = drivers::dynamixel::timing;

constexpr std::size_t kServos = 5, kWriteLen = 4, kReadLen = 10;

SerialLine paced_line(std::uint32_t baud) {
  SerialLine line;
  line.what = "test line";
  line.byte_s = 10.0 / baud;  // 8N1: 10 bits a byte
  return line;
}

/// When the statuses of one cycle that starts at `t0_s` are all on the wire.
double one_cycle(SerialLine& line, double t0_s, double return_delay_s) {
  std::mt19937_64 rng(1);
  line.occupy(t0_s, timing::sync_write_bytes(kServos, kWriteLen));
  line.occupy(t0_s, timing::sync_read_request_bytes(kServos));
  for (std::size_t k = 0; k < kServos; ++k) {
    line.out.assign(timing::status_bytes(kReadLen), 0x55);
    line.send(t0_s, return_delay_s, rng);
  }
  return line.queued.back().first;
}

TEST(SerialLinePacing, ADynamixelCycleTakesExactlyTheWireTimeAtEachBaud) {
  for (const std::uint32_t baud : {1'000'000U, 57'600U}) {
    for (const double delay_s : {0.0, 20e-6}) {
      SerialLine line = paced_line(baud);
      const auto wire = timing::sync_cycle(kServos, kWriteLen, kReadLen, baud, delay_s);
      const double done_s = one_cycle(line, 0.0, delay_s);
      EXPECT_NEAR(done_s, wire.time_s, 1e-12) << baud << " bps, delay " << delay_s;
      EXPECT_EQ(line.queued.size(), kServos);
      // Back-to-back cycles (each starts when the last status has arrived, the driver at its
      // fastest) run at the wire's rate limit exactly, never above it.
      double t_s = done_s;
      for (int k = 0; k < 99; ++k) t_s = one_cycle(line, t_s, delay_s);
      EXPECT_NEAR(100.0 / t_s, wire.max_rate_hz(), 1e-9 * wire.max_rate_hz()) << baud;
    }
  }
}

TEST(SerialLinePacing, ARequestDuringTheRepliesWaitsForTheLine) {
  SerialLine line = paced_line(57'600);
  const double done_s = one_cycle(line, 0.0, 0.0);
  // The next Sync Write arrives half-way through the replies: it goes on the wire after them,
  // and its cycle's statuses follow its own bytes.
  const double early_s = 0.5 * done_s;
  const double next_done_s = one_cycle(line, early_s, 0.0);
  EXPECT_NEAR(next_done_s, 2.0 * done_s, 1e-12);
  // An unpaced line (byte_s 0) does not queue: it is the pty's memory speed.
  SerialLine fast;
  fast.occupy(0.0, 100);
  EXPECT_EQ(fast.line_free_s, 0.0);
}

}  // namespace
}  // namespace contourd::sim::detail
