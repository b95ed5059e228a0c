#include "contourd/sim/budget.hpp"

#include <cmath>
#include <span>
#include <stdexcept>
#include <string_view>
#include <type_traits>

#include "contourd/tracker/kinematics.hpp"
#include "contourd/tracker/params_visit.hpp"
#include "contourd/tracker/tracker.hpp"

namespace contourd::sim {

tracker::TrackerParams trace_params(const TraceSetup& setup) {
  tracker::TrackerParams p;
  p.mode = setup.mode;
  p.direction = setup.direction;
  for (const auto& param : setup.params) {
    // Plain names, not a structured binding: clang 14 cannot capture one in a lambda.
    const std::string& name = param.first;
    const double value = param.second;
    bool found = false;
    tracker::visit_params(p, [&](std::string_view field, auto& v) {
      if (field != name) return;
      found = true;
      using T = std::remove_reference_t<decltype(v)>;
      if constexpr (std::is_same_v<T, bool>) {
        v = value != 0.0;
      } else if constexpr (std::is_same_v<T, int>) {
        if (value != std::floor(value))
          throw std::invalid_argument("tracker parameter " + name + " takes a whole number, not " +
                                      std::to_string(value));
        v = static_cast<int>(value);
      } else {
        v = value;
      }
    });
    if (!found) throw std::invalid_argument("no tracker parameter is called " + name);
  }
  return p;
}

tracker::TraceRequest trace_request(const TraceSetup& setup) {
  tracker::TraceRequest req;
  req.heading_rad = setup.heading_rad;
  if (setup.start_m)
    req.start_m = *setup.start_m;
  else
    req.search = true;
  return req;
}

TraceRun trace_on_cell(const Part& part, const CellDeviations& cell, const TraceSetup& setup,
                       const TickHook& on_tick) {
  SimOptions o;
  o.part = part;
  o.cell = cell;
  o.seed = setup.seed;
  auto sim = make_sim_backend(o);
  if (!activate_devices(*sim)) throw std::runtime_error("cannot activate the simulated devices");
  // The tracker's model is the nominal arm: the cell's deviations are what nobody measured.
  const tracker::Kinematics kin(o.arm);
  const tracker::TrackerParams p = trace_params(setup);
  tracker::Tracker tr(kin, p);
  if (!tr.start(trace_request(setup))) throw std::runtime_error("the tracker refused to start");
  return run_lockstep(*sim, tr, p.max_duration_s + 60.0, 0.001, on_tick);
}

ScoredTrace score_trace(const Part& truth, const TraceRun& run) {
  ScoredTrace s;
  s.phase = run.phase;
  s.fault = run.fault;
  s.closed = run.closed;
  s.sim_time_s = run.sim_time_s;
  std::vector<Vec2> points;
  points.reserve(run.points.size());
  for (const auto& p : run.points) points.push_back(p.p_m);
  s.score = score_contour(truth, points);
  const std::span<const Vec2> outline(truth.outline_m);
  if (points.empty() || outline.size() < 3) return s;
  double worst_m = -1.0;
  OutlinePoint at;
  for (const Vec2& p : points) {
    const OutlinePoint c = closest_point_on_outline(outline, p);
    if (c.distance_m > worst_m) {
      worst_m = c.distance_m;
      at = c;
    }
  }
  s.worst_on_outline_m = at.p_m;
  double before_m = 0.0;
  for (std::size_t i = 0; i < at.edge; ++i)
    before_m += (outline[(i + 1) % outline.size()] - outline[i]).norm();
  const double seg_m = (outline[(at.edge + 1) % outline.size()] - outline[at.edge]).norm();
  s.worst_arc_share = (before_m + at.edge_t * seg_m) / perimeter(outline);
  return s;
}

ErrorBudget error_budget(const Part& part, const CellDeviations& cell, const TraceSetup& setup) {
  ErrorBudget b;
  // Scored against the part as placed: a clamped part does not move, and an unclamped one that
  // slid leaves an outline that no longer matches where it was put, which is the error.
  auto row = [&](std::string label, const CellDeviations& c) {
    BudgetRow r;
    r.label = std::move(label);
    r.trace = score_trace(part, trace_on_cell(part, c, setup));
    return r;
  };
  b.nominal = row("nominal", CellDeviations{});
  const double nominal_rms_m = b.nominal.trace.score.rms_m;
  auto excess = [&](BudgetRow& r) {
    const double d2 = r.trace.score.rms_m * r.trace.score.rms_m - nominal_rms_m * nominal_rms_m;
    r.excess_rms_m = d2 > 0.0 ? std::sqrt(d2) : 0.0;
  };
  double sum2 = nominal_rms_m * nominal_rms_m;
  for (std::size_t i = 0; i < kDeviationGroups.size(); ++i) {
    const DeviationGroup g = kDeviationGroups[i];
    b.groups[i] = row(std::string(group_name(g)), only_group(cell, g));
    excess(b.groups[i]);
    sum2 += b.groups[i].excess_rms_m * b.groups[i].excess_rms_m;
  }
  b.total = row("all together", cell);
  excess(b.total);
  b.rss_m = std::sqrt(sum2);
  return b;
}

}  // namespace contourd::sim
