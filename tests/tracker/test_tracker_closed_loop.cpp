// Closed-loop traces of the sample parts against the analytic cell (compliant arm, spring
// contact, friction, noise, bias): both modes, both directions, different starting sides and a
// search start. Each asserts closure, the error bound of every compensated point, that
// compensation beats the raw points, and the share of force samples inside the band.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <string>

#include "analytic_cell.hpp"
#include "contourd/part/part.hpp"

namespace contourd::tracker {
namespace {

using test::Scenario;
using test::ScenarioResult;

const Kinematics& arm() {
  static const Kinematics k(default_arm());
  return k;
}

// Stated bounds (the analytic model; see the report of tracker_figures for the figures).
constexpr double kMaxErrorM = 1.0e-3;   // every compensated point within 1 mm of the outline
constexpr double kRmsErrorM = 0.25e-3;  // RMS of the compensated points
constexpr double kMinBandShare = 0.90;  // force samples inside the band while tracing
constexpr double kMu = 0.15;            // friction of the closed-loop cases

struct Case {
  std::string shape;
  Mode mode;
  Direction direction;
  Vec2 start_m;
  double heading_rad;
};

std::string case_name(const ::testing::TestParamInfo<Case>& info) {
  std::string s =
      info.param.shape + "_" + (info.param.mode == Mode::kStepwise ? "stepwise" : "continuous") +
      "_" + (info.param.direction == Direction::kCw ? "cw" : "ccw") + "_from_" +
      std::to_string(
          static_cast<int>(std::lround(info.param.heading_rad * 180.0 / std::numbers::pi)));
  for (char& c : s) {
    if (c == '-') c = '_';
  }
  return s;
}

class ClosedLoop : public ::testing::TestWithParam<Case> {};

void check(const ScenarioResult& r, const Scenario& s) {
  SCOPED_TRACE(s.shape);
  for (const auto& m : r.stats.messages) SCOPED_TRACE(m);
  ASSERT_TRUE(r.stats.closed) << (r.stats.messages.empty() ? "" : r.stats.messages.back());
  EXPECT_EQ(r.stats.phase, Phase::kDone);
  EXPECT_FALSE(r.stats.collided);
  EXPECT_LE(r.comp.max_m, kMaxErrorM);
  EXPECT_LE(r.comp.rms_m, kRmsErrorM);
  EXPECT_LT(r.comp.rms_m, 0.4 * r.raw.rms_m);  // compensation clearly helps
  EXPECT_LT(r.raw.mean_signed_m, -0.3e-3);     // uncompensated, the outline shrinks (error 1)
  EXPECT_GE(r.band_share, kMinBandShare);
  EXPECT_LT(r.stats.max_force_n, TrackerParams{}.f_jam_n);
  // It went all the way round: coverage of the outline by the compensated points.
  const test::PartShape shape = test::shape_at(test::load_shape(s.shape), s.part_offset_m);
  const sim::Part part = sim::make_part("p", shape.outline_m, shape.height_m, {}, 0.0);
  const auto pts = test::compensated(r.stats.points);
  sim::ScoreOptions so;
  const sim::ContourScore sc = sim::score_contour(part, pts, so);
  EXPECT_GE(sc.coverage, 0.95);
  EXPECT_TRUE(sc.closed);
}

TEST_P(ClosedLoop, ClosesWithinTheErrorBoundAndHoldsTheBand) {
  const Case& c = GetParam();
  Scenario s;
  s.shape = c.shape;
  s.mode = c.mode;
  s.direction = c.direction;
  s.request.start_m = c.start_m;
  s.request.heading_rad = c.heading_rad;
  s.cell.mu = kMu;
  s.cell.seed = 11;
  const ScenarioResult r = test::run_scenario(arm(), test::scenario_params(s), s);
  check(r, s);
}

std::vector<Case> cases() {
  std::vector<Case> v;
  for (const char* shape : {"square-60", "l-bracket", "disc-40"}) {
    for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
      for (const Direction d : {Direction::kCw, Direction::kCcw}) {
        v.push_back({shape, m, d, {-0.110, 0.0}, 0.0});  // from the left, heading +x
      }
    }
  }
  // Other sides: from the right heading -x, from below heading +y.
  v.push_back({"square-60", Mode::kContinuous, Direction::kCw, {0.110, 0.010}, std::numbers::pi});
  v.push_back(
      {"l-bracket", Mode::kStepwise, Direction::kCcw, {0.0, -0.110}, 0.5 * std::numbers::pi});
  v.push_back(
      {"disc-40", Mode::kContinuous, Direction::kCcw, {0.010, 0.110}, -0.5 * std::numbers::pi});
  v.push_back({"l-bracket", Mode::kContinuous, Direction::kCw, {0.110, 0.020}, std::numbers::pi});
  return v;
}

INSTANTIATE_TEST_SUITE_P(Parts, ClosedLoop, ::testing::ValuesIn(cases()), case_name);

TEST(ClosedLoopSearch, FindsAnOffCentrePartAndTracesIt) {
  for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
    Scenario s;
    s.shape = "disc-40";
    s.mode = m;
    s.part_offset_m = {0.0, -0.060};  // centre at (10, -65) mm: the middle lines miss
    s.request.search = true;
    s.request.heading_rad = 0.0;
    s.request.search_spacing_m = 0.015;
    s.request.search_half_width_m = 0.120;
    s.cell.mu = kMu;
    const ScenarioResult r = test::run_scenario(arm(), test::scenario_params(s), s);
    check(r, s);
  }
}

TEST(ClosedLoopFriction, EstimatingTheFrictionTiltReducesTheError) {
  for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
    Scenario s;
    s.shape = "disc-40";
    s.mode = m;
    s.request.start_m = {-0.110, 0.0};
    s.cell.mu = 0.3;
    TrackerParams on = test::scenario_params(s);
    TrackerParams off = on;
    off.estimate_friction = false;
    const ScenarioResult r_on = test::run_scenario(arm(), on, s);
    const ScenarioResult r_off = test::run_scenario(arm(), off, s);
    ASSERT_TRUE(r_on.stats.closed);
    ASSERT_TRUE(r_off.stats.closed);
    EXPECT_NEAR(r_on.stats.mu_estimate, 0.3, 0.05);
    EXPECT_LT(r_on.comp.rms_m, 0.7 * r_off.comp.rms_m)
        << "on " << r_on.comp.rms_m << " off " << r_off.comp.rms_m;
    EXPECT_LE(r_on.comp.max_m,
              r_off.comp.max_m);  // equal when the worst point precedes the estimate
  }
}

TEST(ClosedLoopSpeed, ContinuousIsAtLeastTenTimesFasterThanStepwiseAtEqualAccuracy) {
  Scenario s;
  s.shape = "square-60";
  s.request.start_m = {-0.110, 0.0};
  s.cell.mu = kMu;
  s.mode = Mode::kStepwise;
  const ScenarioResult step = test::run_scenario(arm(), test::scenario_params(s), s);
  s.mode = Mode::kContinuous;
  const ScenarioResult cont = test::run_scenario(arm(), test::scenario_params(s), s);
  ASSERT_TRUE(step.stats.closed);
  ASSERT_TRUE(cont.stats.closed);
  EXPECT_GE(cont.mean_speed_m_s, 0.025);
  EXPECT_GE(cont.mean_speed_m_s, 10.0 * step.mean_speed_m_s)
      << "continuous " << cont.mean_speed_m_s * 1e3 << " mm/s, stepwise "
      << step.mean_speed_m_s * 1e3;
  EXPECT_LE(cont.comp.rms_m, step.comp.rms_m * 1.5 + 0.01e-3);
}

}  // namespace
}  // namespace contourd::tracker
