#pragma once
/// @file
/// What a cell's deviations do to a learnt outline: one lock-step trace of a part on a cell,
/// scored against the true outline, and the error budget (the part traced once nominal, once per
/// deviation group with all others nominal, once with all together). The tracker compensates
/// with the nominal arm every time; only the simulated cell deviates. sim/README.md ("Error
/// budget").

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "contourd/part/part.hpp"
#include "contourd/sim/cell.hpp"
#include "contourd/sim/trace_run.hpp"
#include "contourd/tracker/params.hpp"
#include "contourd/tracker/tracker.hpp"

namespace contourd::sim {

/// How a trace is started.
struct TraceSetup {
  tracker::Mode mode = tracker::Mode::kStepwise;
  tracker::Direction direction = tracker::Direction::kCw;
  std::uint64_t seed = 1;
  /// Approach start, table frame; none: the tracker searches the reachable area for the part
  /// (TraceRequest's default raster), as the daemon does. It is never told where the part is.
  std::optional<Vec2> start_m;
  double heading_rad = 0.0;
  /// Tracker parameters set by name (TrackerParams' field names, SI units), applied in order
  /// over the defaults; trace_params() refuses a name that is not a parameter.
  std::vector<std::pair<std::string, double>> params;
};

/// The tracker's parameters and start request for `setup`, as trace_on_cell() starts it.
/// @throws std::invalid_argument for a parameter name that is not one (the tracker validates
/// the values when it is made).
tracker::TrackerParams trace_params(const TraceSetup& setup);
tracker::TraceRequest trace_request(const TraceSetup& setup);

/// One lock-step trace of `part` by a tracker with the nominal arm (SimOptions' default) on a
/// cell that deviates by `cell`; `on_tick` as run_lockstep()'s.
/// @throws std::runtime_error if the devices do not come up or the tracker refuses to start;
/// std::invalid_argument from make_sim_backend() for a cell it refuses.
TraceRun trace_on_cell(const Part& part, const CellDeviations& cell, const TraceSetup& setup,
                       const TickHook& on_tick = {});

/// A compensated contour scored against the true outline, with where its largest error is.
struct ScoredTrace {
  ContourScore score;  ///< of the compensated points (ContourPoint::p_m)
  /// The outline point nearest the contour point of the largest error, table frame.
  Vec2 worst_on_outline_m;
  /// Its arc position: share of the perimeter from outline vertex 0, counter-clockwise, 0..1.
  double worst_arc_share = 0.0;
  tracker::Phase phase = tracker::Phase::kIdle;  ///< where the trace ended
  tracker::FaultCode fault = tracker::FaultCode::kNone;
  bool closed = false;  ///< the tracker's own closure
  double sim_time_s = 0.0;
};

ScoredTrace score_trace(const Part& truth, const TraceRun& run);

/// One row of the budget.
struct BudgetRow {
  std::string label;  ///< "nominal", group_name(), "all together"
  ScoredTrace trace;
  /// The RMS this row adds to nominal in quadrature, sqrt(max(0, rms^2 - nominal rms^2)).
  double excess_rms_m = 0.0;
};

struct ErrorBudget {
  BudgetRow nominal;
  std::array<BudgetRow, kDeviationGroups.size()> groups;  ///< in kDeviationGroups order
  BudgetRow total;                                        ///< every deviation at once
  /// Root-sum-square of the groups: nominal's RMS once plus each group's excess in quadrature,
  /// sqrt(nominal^2 + sum excess^2). Nominal is counted once: every group's trace contains it.
  double rss_m = 0.0;
};

/// Traces `part` 7 times (nominal, each group of `cell` alone, all together) with `setup`.
ErrorBudget error_budget(const Part& part, const CellDeviations& cell, const TraceSetup& setup);

}  // namespace contourd::sim
