// RateMeter (per-second rates of the drivers' stats) and RoundTripWindow (latest round trips).
#include "contourd/drivers/meters.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>

namespace {

using contourd::drivers::RateMeter;
using contourd::drivers::RoundTripWindow;
using std::chrono::milliseconds;

TEST(RateMeterTest, PublishesNothingBeforeAWindowOfOneSecondHasPassed) {
  RateMeter m;
  const auto t0 = std::chrono::steady_clock::time_point{} + std::chrono::hours(1);
  m.restart(t0);
  for (int i = 1; i < 100; ++i) m.tick(t0 + milliseconds(i * 10 - 5));
  EXPECT_EQ(m.rate_hz(), 0.0);
}

TEST(RateMeterTest, PublishesEventsPerSecondOnceTheWindowSpansASecond) {
  RateMeter m;
  const auto t0 = std::chrono::steady_clock::time_point{} + std::chrono::hours(1);
  m.restart(t0);
  for (int i = 1; i <= 100; ++i) m.tick(t0 + milliseconds(i * 10));
  EXPECT_DOUBLE_EQ(m.rate_hz(), 100.0);
}

TEST(RateMeterTest, StartsANewWindowAfterPublishingAndKeepsTheLastRateMeanwhile) {
  RateMeter m;
  const auto t0 = std::chrono::steady_clock::time_point{} + std::chrono::hours(1);
  m.restart(t0);
  for (int i = 1; i <= 100; ++i) m.tick(t0 + milliseconds(i * 10));
  const auto t1 = t0 + milliseconds(1000);
  for (int i = 1; i < 50; ++i) m.tick(t1 + milliseconds(i * 20));
  EXPECT_DOUBLE_EQ(m.rate_hz(), 100.0);
  m.tick(t1 + milliseconds(1000));
  EXPECT_DOUBLE_EQ(m.rate_hz(), 50.0);
}

TEST(RateMeterTest, RestartDropsTheEventsCountedSoFar) {
  RateMeter m;
  const auto t0 = std::chrono::steady_clock::time_point{} + std::chrono::hours(1);
  m.restart(t0);
  for (int i = 1; i <= 50; ++i) m.tick(t0 + milliseconds(i));
  m.restart(t0 + milliseconds(100));
  m.tick(t0 + milliseconds(1100));
  EXPECT_DOUBLE_EQ(m.rate_hz(), 1.0);
}

TEST(RoundTripWindowTest, KeepsEverySampleUntilFull) {
  RoundTripWindow w(3);
  w.add(0.1);
  w.add(0.2);
  EXPECT_EQ(w.snapshot(), (std::vector<double>{0.1, 0.2}));
}

TEST(RoundTripWindowTest, OverwritesTheOldestSampleOnceFull) {
  RoundTripWindow w(3);
  for (double v : {0.1, 0.2, 0.3, 0.4, 0.5}) w.add(v);
  auto s = w.snapshot();
  std::sort(s.begin(), s.end());
  EXPECT_EQ(s, (std::vector<double>{0.3, 0.4, 0.5}));
}

}  // namespace
