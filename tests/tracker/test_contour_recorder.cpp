// The contour recorder on synthetic contacts: the compensated point, the vertex skip, the
// closure circle and the point and path limits.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "contour_recorder.hpp"

namespace contourd::tracker::detail {
namespace {

constexpr double kTipRadiusM = 0.002;
const JointVector kQ{};

RecordInput contact(Vec2 tip_m, Vec2 f_table_n, double compliance_m_per_n = 0.0) {
  RecordInput in;
  in.f_table_n = f_table_n;
  in.tip_xy_m = tip_m;
  in.deflection_m = -f_table_n * compliance_m_per_n;
  in.q_rad = &kQ;
  return in;
}

TEST(ContourRecorder, RecordsTheCompensatedTipCentrePlusTheTipRadiusAlongTheNormal) {
  TrackerParams p;
  p.estimate_friction = false;
  ContourRecorder rec;
  // The part below: 2 N on it along -y; the probe is pushed +y by 0.1 mm/N.
  const RecordResult r =
      rec.record(contact(Vec2{0.01, 0.02}, Vec2{0.0, -2.0}, 1e-4), p, kTipRadiusM);
  EXPECT_EQ(r.outcome, RecordOutcome::kRecorded);
  ASSERT_TRUE(rec.point_recorded());
  const ContourPoint& pt = rec.point();
  EXPECT_NEAR(pt.p_raw_m.x, 0.01, 1e-15);
  EXPECT_NEAR(pt.p_raw_m.y, 0.02 - kTipRadiusM, 1e-15);
  EXPECT_NEAR(pt.p_m.y, 0.02 + 2e-4 - kTipRadiusM, 1e-15);
  EXPECT_NEAR(r.n_in.y, -1.0, 1e-15);
  EXPECT_EQ(rec.points(), 1u);
  rec.clear_recorded();
  EXPECT_FALSE(rec.point_recorded());
}

TEST(ContourRecorder, SkipsAPointWhereTheNormalSwungPastTheVertexTurn) {
  TrackerParams p;
  p.estimate_friction = false;
  ContourRecorder rec;
  (void)rec.record(contact(Vec2{0.0, 0.0}, Vec2{0.0, -2.0}), p, kTipRadiusM);
  const Vec2 swung = Vec2{0.0, -2.0}.rotated(kVertexTurnRad + 0.05);
  const RecordResult r = rec.record(contact(Vec2{0.001, 0.0}, swung), p, kTipRadiusM);
  EXPECT_EQ(r.outcome, RecordOutcome::kSkipped);
  EXPECT_EQ(rec.points(), 1u);
  EXPECT_NEAR(rec.last_centre_m().x, 0.001, 1e-15);  // the next candidate is measured from here
  // A small turn after it is recorded again.
  const Vec2 next = swung.rotated(0.05);
  EXPECT_EQ(rec.record(contact(Vec2{0.002, 0.0}, next), p, kTipRadiusM).outcome,
            RecordOutcome::kRecorded);
  EXPECT_EQ(rec.points(), 2u);
}

TEST(ContourRecorder, ClosesWhenTheWalkReentersTheStopCircleAfterLeavingIt) {
  TrackerParams p;
  p.estimate_friction = false;
  ContourRecorder rec;
  // Round a disc of 20 mm radius, tip radius 2 mm: tip centres on 22 mm, 1 mm apart.
  const double r_m = 0.022;
  const int per_turn = static_cast<int>(2.0 * std::numbers::pi * r_m / 0.001);
  RecordOutcome last = RecordOutcome::kRecorded;
  int i = 0;
  for (; i < 2 * per_turn && last == RecordOutcome::kRecorded; ++i) {
    const double a = -2.0 * std::numbers::pi * i / per_turn;  // clockwise
    const Vec2 c{r_m * std::cos(a), r_m * std::sin(a)};
    last = rec.record(contact(c, c.normalized() * -3.0), p, kTipRadiusM).outcome;
  }
  EXPECT_EQ(last, RecordOutcome::kClosed);
  EXPECT_TRUE(rec.closed());
  EXPECT_LT(rec.distance_to_start_m(), p.stop_radius_m);
  EXPECT_GE(i, per_turn - 4);
  EXPECT_LE(i, per_turn + 1);
  EXPECT_NEAR(rec.path_length_m(), 2.0 * std::numbers::pi * 0.020, 0.004);
}

TEST(ContourRecorder, EndsAtThePointLimitAndAtThePathLimit) {
  TrackerParams p;
  p.estimate_friction = false;
  p.max_points = 5;
  ContourRecorder rec;
  RecordOutcome last = RecordOutcome::kRecorded;
  for (int i = 0; i < 5; ++i) {
    last = rec.record(contact(Vec2{0.001 * i, 0.0}, Vec2{0.0, -2.0}), p, kTipRadiusM).outcome;
  }
  EXPECT_EQ(last, RecordOutcome::kPointLimit);

  p.max_points = 50000;
  p.max_path_length_m = 0.0035;
  rec.reset();
  EXPECT_EQ(rec.points(), 0u);
  int i = 0;
  do {
    last = rec.record(contact(Vec2{0.001 * i, 0.0}, Vec2{0.0, -2.0}), p, kTipRadiusM).outcome;
    ++i;
  } while (last == RecordOutcome::kRecorded && i < 100);
  EXPECT_EQ(last, RecordOutcome::kPathLimit);
  EXPECT_EQ(i, 5);  // 4 mm of path after the fifth point
}

}  // namespace
}  // namespace contourd::tracker::detail
