// Closed-loop traces: the tracker against the ODE cell in lock-step (write -> advance(1 ms) ->
// read), the three sample parts in both modes, default options (noise, bias, friction on).
// Asserts closure, the compensated error bounds and the raw shrink the issue asks for.
#include <gtest/gtest.h>

#include <cstdio>
#include <numbers>
#include <string>
#include <tuple>
#include <vector>

#include "contourd/sim/budget.hpp"
#include "contourd/sim/trace_run.hpp"
#include "contourd/tracker/params.hpp"
#include "contourd/tracker/tracker.hpp"
#include "sim_fixture.hpp"

namespace contourd::sim {
namespace {

using namespace contourd::sim::testing;
using tracker::Mode;

struct TraceCase {
  std::string part;
  Mode mode;
  /// Bound on the largest compensated error. The aim is 1 mm; where a case does worse
  /// the measured figure and the reason are stated at its instantiation below.
  double max_error_m = 0.001;
  /// Least mean shrink of the raw (uncompensated) outline. The issue asks 0.6 mm of square-60
  /// at 3 N; in a trace the force wanders inside the band (1.75..4.5 N), so the others are held
  /// to 0.5 mm (measured: l-bracket 0.58, disc-40 0.53..0.66 mm).
  double raw_shrink_min_m = 0.0005;
};

std::string case_name(const ::testing::TestParamInfo<TraceCase>& info) {
  std::string n =
      info.param.part + (info.param.mode == Mode::kStepwise ? "_stepwise" : "_continuous");
  for (char& c : n)
    if (c == '-') c = '_';
  return n;
}

class SimTrace : public ::testing::TestWithParam<TraceCase> {};

TEST_P(SimTrace, ClosesWithinTheErrorBoundsAndTheRawOutlineShrinks) {
  const TraceCase& tc = GetParam();
  SimOptions o;
  o.part = sample_part(tc.part);
  o.seed = 11;
  auto sim = make_sim_backend(o);
  activate(*sim);
  const tracker::Kinematics kin(o.arm);
  tracker::TrackerParams p;
  p.mode = tc.mode;
  tracker::Tracker tr(kin, p);
  tracker::TraceRequest req;
  const Vec2 c = centroid(o.part.outline_m);
  req.start_m = {-0.110, c.y};
  req.heading_rad = 0.0;
  ASSERT_TRUE(tr.start(req));
  const TraceRun run = run_lockstep(*sim, tr, 240.0);

  std::vector<Vec2> comp, raw;
  for (const auto& pt : run.points) {
    comp.push_back(pt.p_m);
    raw.push_back(pt.p_raw_m);
  }
  const Part truth = sim->true_part();
  const ContourScore sc = score_contour(truth, comp);
  const ContourScore sr = score_contour(truth, raw);
  std::printf(
      "%-10s %-10s points %4zu  comp rms %.3f max %.3f mean %+.3f cov %.1f%%  raw rms %.3f "
      "mean %+.3f  closed %d  sim %.1f s wall %.2f s (%.0fx)  max|F| %.2f N  end %s\n",
      tc.part.c_str(), tc.mode == Mode::kStepwise ? "stepwise" : "continuous", run.points.size(),
      sc.rms_m * 1e3, sc.max_m * 1e3, sc.mean_signed_m * 1e3, sc.coverage * 100, sr.rms_m * 1e3,
      sr.mean_signed_m * 1e3, run.closed, run.sim_time_s, run.wall_time_s,
      run.sim_time_s / run.wall_time_s, run.max_force_n, tracker::to_string(run.phase));
  for (const auto& m : run.messages) std::printf("    %s\n", m.c_str());

  EXPECT_TRUE(run.closed);
  EXPECT_EQ(run.fault, tracker::FaultCode::kNone);
  EXPECT_TRUE(sc.closed) << "gap " << sc.closure_gap_m << " turns " << sc.turns;
  EXPECT_LE(sc.rms_m, 0.00025);
  EXPECT_LE(sc.max_m, tc.max_error_m);
  EXPECT_GE(sc.coverage, 0.9);
  // Without compliance compensation the outline shrinks (issue item 4).
  EXPECT_LE(sr.mean_signed_m, -tc.raw_shrink_min_m);
}

// The aims, RMS <= 0.25 mm and max <= 1 mm, hold for every case. Measured figures (seed
// 11; they move with the tracker's tuning) are in sim/README.md.
INSTANTIATE_TEST_SUITE_P(SampleParts, SimTrace,
                         ::testing::Values(TraceCase{"square-60", Mode::kStepwise, 0.001, 0.0006},
                                           TraceCase{"square-60", Mode::kContinuous, 0.001, 0.0006},
                                           TraceCase{"l-bracket", Mode::kStepwise},
                                           TraceCase{"l-bracket", Mode::kContinuous},
                                           TraceCase{"disc-40", Mode::kStepwise},
                                           TraceCase{"disc-40", Mode::kContinuous}),
                         case_name);

// The trace's first vertex met 4 mm after the acquire, before the speed has built up: the tip
// rolls round it slowly, so the normal's turn rate stays under the corner bound while it turns
// 1/tip_radius per metre, and a point recorded there (the force still nearly the old edge's)
// landed 0.65 mm outside the outline. The curvature bound skips it; elsewhere this trace's
// points are within 0.2 mm.
TEST(SimTraceStart, NoPointWhileTheTipRollsSlowlyRoundAVertexAtTheStart) {
  const Part part = make_part("square-60", sample_part("square-60").local_outline_m, 0.025,
                              {-0.060, -0.055}, -35.0 * std::numbers::pi / 180.0);
  TraceSetup setup;
  setup.mode = Mode::kContinuous;
  setup.start_m = Vec2{-0.110, -0.015};
  const TraceRun run = trace_on_cell(part, CellDeviations{}, setup);
  std::vector<Vec2> comp;
  for (const auto& pt : run.points) comp.push_back(pt.p_m);
  const ContourScore sc = score_contour(part, comp);
  std::printf("points %zu  rms %.3f max %.3f mm  closed %d\n", run.points.size(), sc.rms_m * 1e3,
              sc.max_m * 1e3, run.closed);
  ASSERT_TRUE(run.closed);
  EXPECT_EQ(run.fault, tracker::FaultCode::kNone);
  EXPECT_LE(sc.max_m, 0.00035);
}

}  // namespace
}  // namespace contourd::sim
