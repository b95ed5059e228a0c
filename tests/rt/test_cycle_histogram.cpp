// CycleHistogram: the loop statistics of the tracker thread.
#include <gtest/gtest.h>

#include "contourd/rt/cycle_histogram.hpp"

using contourd::rt::CycleHistogram;

namespace {

TEST(CycleHistogram, PercentilesBracketTheSamples) {
  CycleHistogram h;
  for (int i = 1; i <= 1000; ++i) h.add(i * 0.01);  // 0.01 .. 10 us
  EXPECT_NEAR(h.quantile_us(0.5), 5.0, 0.11);
  EXPECT_NEAR(h.quantile_us(0.99), 9.9, 0.11);
  EXPECT_DOUBLE_EQ(h.max_us(), 10.0);
  h.add(5000.0);
  EXPECT_DOUBLE_EQ(h.max_us(), 5000.0);
  EXPECT_NEAR(h.quantile_us(1.0), 5000.0, 10.0);
}

TEST(CycleHistogram, ReportsZeroWithoutSamples) {
  const CycleHistogram h;
  EXPECT_EQ(h.count(), 0U);
  EXPECT_EQ(h.quantile_us(0.5), 0.0);
}

TEST(CycleHistogram, PutsNegativeAndHugeTimesInTheEndBins) {
  EXPECT_EQ(CycleHistogram::bin_of(-1.0), 0);
  EXPECT_EQ(CycleHistogram::bin_of(1e9), CycleHistogram::kBins - 1);
}

}  // namespace
