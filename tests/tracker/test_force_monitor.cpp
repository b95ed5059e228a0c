// The force monitor on synthetic samples: freshness, the stale and range guards (only while
// sensing), frozen readings (only in contact, moving), jam and replay force (only with the bias
// known), and the bias and noise estimate.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "force_monitor.hpp"

namespace contourd::tracker::detail {
namespace {

using Kind = ForceVerdict::Kind;

ForceSample sample(double fx, double fy, std::uint64_t seq, bool valid = true) {
  ForceSample s;
  s.f_n = Vec2{fx, fy};
  s.seq = seq;
  s.valid = valid;
  return s;
}

constexpr ForceGuards kSensing{true, true, false, 0.0, false, {}};

TEST(ForceMonitor, ASampleIsFreshOnlyWhenItsSequenceNumberIsNew) {
  ForceMonitor m;
  TrackerParams p;
  m.restart(0.0);
  EXPECT_EQ(m.update(sample(1.0, 0.0, 7), 0.001, p, kSensing).kind, Kind::kOk);
  EXPECT_TRUE(m.fresh());
  EXPECT_EQ(m.update(sample(1.0, 0.0, 7), 0.002, p, kSensing).kind, Kind::kOk);
  EXPECT_FALSE(m.fresh());
  EXPECT_EQ(m.update(sample(2.0, 0.0, 8), 0.003, p, kSensing).kind, Kind::kOk);
  EXPECT_TRUE(m.fresh());
  EXPECT_DOUBLE_EQ(m.raw_n().x, 2.0);
  EXPECT_EQ(m.last_seq(), 8u);
}

TEST(ForceMonitor, NoNewSampleForLongerThanTheStaleTimeIsStaleWhileSensing) {
  ForceMonitor m;
  TrackerParams p;
  m.restart(0.0);
  (void)m.update(sample(0.0, 0.0, 1), 0.001, p, kSensing);
  double t_s = 0.001;
  ForceVerdict v;
  while (v.kind == Kind::kOk && t_s < 1.0) {
    t_s += 0.001;
    v = m.update(sample(0.0, 0.0, 1), t_s, p, kSensing);
  }
  EXPECT_EQ(v.kind, Kind::kStale);
  EXPECT_NEAR(v.value, p.sensor_stale_s, 0.0015);
  EXPECT_TRUE(v.sample_valid);
  EXPECT_FALSE(v.device_fault);
  // The same gap while not sensing (free-space moves) is no fault.
  ForceMonitor quiet;
  quiet.restart(0.0);
  EXPECT_EQ(quiet.update(sample(0.0, 0.0, 1, false), 0.5, p, ForceGuards{}).kind, Kind::kOk);
  // An invalid sample does not count as new, and the verdict says so.
  const ForceVerdict invalid = quiet.update(sample(0.0, 0.0, 2, false), 0.5, p, kSensing);
  EXPECT_EQ(invalid.kind, Kind::kStale);
  EXPECT_FALSE(invalid.sample_valid);
}

TEST(ForceMonitor, ASensorDeviceInFaultIsStaleAtOnceWhileSensing) {
  ForceMonitor m;
  TrackerParams p;
  m.restart(0.0);
  (void)m.update(sample(1.0, 0.0, 1), 0.001, p, kSensing);
  EXPECT_EQ(m.update(sample(1.0, 0.0, 1), 0.002, p, kSensing).kind, Kind::kOk);
  // The last sample still looks valid, 2 ms old: the device's fault alone decides.
  ForceSample s = sample(1.0, 0.0, 1);
  s.device_ok = false;
  const ForceVerdict v = m.update(s, 0.003, p, kSensing);
  EXPECT_EQ(v.kind, Kind::kStale);
  EXPECT_TRUE(v.device_fault);
  EXPECT_TRUE(v.sample_valid);
  EXPECT_NEAR(v.value, 0.002, 1e-12);  // the age of the last fresh sample
  // A new sample from a device in fault is not taken either.
  ForceSample next = sample(2.0, 0.0, 2);
  next.device_ok = false;
  EXPECT_EQ(m.update(next, 0.004, p, kSensing).kind, Kind::kStale);
  EXPECT_FALSE(m.fresh());
  EXPECT_DOUBLE_EQ(m.raw_n().x, 1.0);
  // Not sensing (free-space moves, a retreat) it is no fault: nothing is walked on.
  ForceMonitor quiet;
  quiet.restart(0.0);
  EXPECT_EQ(quiet.update(s, 0.001, p, ForceGuards{}).kind, Kind::kOk);
}

TEST(ForceMonitor, AReadingBeyondTheRangeOrNotFiniteIsARangeFaultOnlyWhileSensing) {
  ForceMonitor m;
  TrackerParams p;
  m.restart(0.0);
  const ForceVerdict v = m.update(sample(150.0, 0.0, 1), 0.001, p, kSensing);
  EXPECT_EQ(v.kind, Kind::kRange);
  EXPECT_DOUBLE_EQ(v.reading_n.x, 150.0);
  EXPECT_EQ(
      m.update(sample(std::numeric_limits<double>::quiet_NaN(), 0.0, 2), 0.002, p, kSensing).kind,
      Kind::kRange);
  EXPECT_EQ(m.update(sample(150.0, 0.0, 3), 0.003, p, ForceGuards{}).kind, Kind::kOk);
  EXPECT_FALSE(m.fresh());
}

TEST(ForceMonitor, TheBiasIsTheMeanAndTheNoiseThePerAxisSigmaOfTheSamplesStandingStill) {
  ForceMonitor m;
  TrackerParams p;
  m.restart(0.0);
  m.begin_bias();
  // Alternating +-0.1 N on both axes around (0.3, -0.2) N: per-axis sigma 0.1 N.
  bool known = false;
  for (int i = 0; i < 200 && !known; ++i) {
    const double d = (i % 2 == 0 ? 0.1 : -0.1);
    (void)m.update(sample(0.3 + d, -0.2 + d, i + 1), 0.001 * (i + 1), p, kSensing);
    known = m.collect_bias(200);
  }
  ASSERT_TRUE(known);
  EXPECT_TRUE(m.bias_known());
  EXPECT_NEAR(m.bias_n().x, 0.3, 1e-12);
  EXPECT_NEAR(m.bias_n().y, -0.2, 1e-12);
  EXPECT_NEAR(m.noise_sigma_n(), 0.1 * std::sqrt(200.0 / 199.0), 1e-9);
  EXPECT_NEAR(m.corrected_n().x, -0.1, 1e-12);  // the last sample, bias removed
}

TEST(ForceMonitor, AboveTheJamForceWithTheBiasKnownIsAJam) {
  ForceMonitor m;
  TrackerParams p;
  m.restart(0.0);
  m.begin_bias();
  for (int i = 0; i < 10; ++i) {
    (void)m.update(sample(1.0, 0.0, i + 1), 0.001 * (i + 1), p, kSensing);
    (void)m.collect_bias(10);
  }
  ASSERT_TRUE(m.bias_known());
  // 10.5 N raw is 9.5 N corrected: below f_jam 10 N.
  EXPECT_EQ(m.update(sample(10.5, 0.0, 20), 0.02, p, kSensing).kind, Kind::kOk);
  const ForceVerdict v = m.update(sample(11.5, 0.0, 21), 0.021, p, kSensing);
  EXPECT_EQ(v.kind, Kind::kJam);
  EXPECT_NEAR(v.value, 10.5, 1e-12);
  // Without the jam guard (not tracing) the same force passes.
  EXPECT_EQ(
      m.update(sample(11.5, 0.0, 22), 0.022, p, ForceGuards{true, false, false, 0.0, false, {}})
          .kind,
      Kind::kOk);
}

TEST(ForceMonitor, AboveTheReplayLimitWhileReplayingIsAReplayForceFault) {
  ForceMonitor m;
  TrackerParams p;
  m.restart(0.0);
  m.begin_bias();
  (void)m.update(sample(0.0, 0.0, 1), 0.001, p, kSensing);
  ASSERT_TRUE(m.collect_bias(1));
  const ForceGuards replay{true, false, true, 2.0, false, {}};
  EXPECT_EQ(m.update(sample(1.9, 0.0, 2), 0.002, p, replay).kind, Kind::kOk);
  const ForceVerdict v = m.update(sample(0.0, 2.5, 3), 0.003, p, replay);
  EXPECT_EQ(v.kind, Kind::kReplayForce);
  EXPECT_NEAR(v.value, 2.5, 1e-12);
}

/// A monitor with the bias known (0, 0) and `n` ticks of 1 ms fed `f` at 500 Hz while the tip
/// moves `v_m_s` along x under `g`; the first verdict that is not kOk, or kOk.
ForceVerdict feed_unchanged(ForceMonitor& m, const TrackerParams& p, ForceGuards g, Vec2 f,
                            double v_m_s, int n, double* t_at_s = nullptr) {
  m.restart(0.0);
  m.begin_bias();
  (void)m.update(sample(0.0, 0.0, 1), 0.001, p, g);
  EXPECT_TRUE(m.collect_bias(1));
  std::uint64_t seq = 1;
  for (int i = 2; i < n; ++i) {
    const double t_s = 0.001 * i;
    g.tip_m = Vec2{v_m_s * t_s, 0.0};
    if (i % 2 == 0) ++seq;
    const ForceVerdict v = m.update(sample(f.x, f.y, seq), t_s, p, g);
    if (v.kind != Kind::kOk) {
      if (t_at_s != nullptr) *t_at_s = t_s;
      return v;
    }
  }
  return ForceVerdict{};
}

TEST(ForceMonitor, AContactReadingRepeatedToTheLastBitWhileTheTipMovesIsFrozen) {
  TrackerParams p;
  ForceGuards contact = kSensing;
  contact.frozen = true;
  ForceMonitor m;
  double t_s = 0.0;
  // 3 N in contact, the tip walking at 10 mm/s: frozen once sensor_frozen_s is over.
  const ForceVerdict v = feed_unchanged(m, p, contact, Vec2{3.0, 0.0}, 0.010, 1000, &t_s);
  ASSERT_EQ(v.kind, Kind::kFrozen);
  EXPECT_GT(v.value, p.sensor_frozen_s);
  EXPECT_LT(v.value, p.sensor_frozen_s + 0.003);
  EXPECT_GT(v.travel_m, p.sensor_frozen_travel_m);
  EXPECT_NEAR(v.reading_n.x, 3.0, 1e-12);
  // Walking slowly (0.5 mm/s) the travel decides: 0.5 mm takes 1 s.
  const ForceVerdict slow = feed_unchanged(m, p, contact, Vec2{3.0, 0.0}, 0.0005, 3000, &t_s);
  ASSERT_EQ(slow.kind, Kind::kFrozen);
  EXPECT_NEAR(slow.value, p.sensor_frozen_travel_m / 0.0005, 0.005);
  // Standing still, out of contact, or where contact is not expected: never.
  EXPECT_EQ(feed_unchanged(m, p, contact, Vec2{3.0, 0.0}, 0.0, 3000).kind, Kind::kOk);
  EXPECT_EQ(feed_unchanged(m, p, contact, Vec2{0.3, 0.0}, 0.010, 3000).kind, Kind::kOk);
  EXPECT_EQ(feed_unchanged(m, p, kSensing, Vec2{3.0, 0.0}, 0.010, 3000).kind, Kind::kOk);
}

TEST(ForceMonitor, AReadingThatChangesByOneBitIsNotFrozen) {
  TrackerParams p;
  ForceGuards g = kSensing;
  g.frozen = true;
  ForceMonitor m;
  m.restart(0.0);
  m.begin_bias();
  (void)m.update(sample(0.0, 0.0, 1), 0.001, p, g);
  ASSERT_TRUE(m.collect_bias(1));
  const double f = 3.0;
  for (int i = 2; i < 3000; ++i) {
    g.tip_m = Vec2{0.010 * 0.001 * i, 0.0};
    // Every 100th sample one bit off, and back: a quantised, noise-free sensor sliding on.
    const double fx = i % 100 == 0 ? std::nextafter(f, 4.0) : f;
    ASSERT_EQ(m.update(sample(fx, 0.0, static_cast<std::uint64_t>(i)), 0.001 * i, p, g).kind,
              Kind::kOk)
        << i;
    EXPECT_LT(m.unchanged_s(), 0.101);  // never more than the 100 samples between the changes
  }
}

}  // namespace
}  // namespace contourd::tracker::detail
