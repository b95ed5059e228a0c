// contour-sim: tools around the simulated cell. Subcommands:
//   score PART.json CONTOUR.csv [--raw] [--json] [--tolerance-mm T] [--closure-mm C]
//   trace PART.json [--mode stepwise|continuous] [--direction cw|ccw] [--seed N]
//         [--start X_MM,Y_MM] [--heading DEG] [--cell FILE.json] [--csv OUT.csv] [--json]
//         [--verbose]
//   budget PART.json --cell FILE.json [--mode stepwise|continuous] [--seed N] [--json]
//   bench [--seconds S] [--parts DIR] [--json]
// main() only dispatches; each subcommand is a function taking its arguments.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <exception>
#include <functional>
#include <numbers>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "contourd/part/contour_csv.hpp"
#include "contourd/part/part.hpp"
#include "contourd/sim/budget.hpp"
#include "contourd/sim/cell.hpp"
#include "contourd/sim/sim.hpp"
#include "contourd/sim/trace_run.hpp"
#include "contourd/textparse/number.hpp"
#include "contourd/tracker/arm_model.hpp"
#include "contourd/tracker/kinematics.hpp"
#include "contourd/tracker/params.hpp"
#include "contourd/tracker/replay.hpp"
#include "contourd/tracker/tracker.hpp"
#include "emulate_main.hpp"

namespace {

using contourd::sim::Part;
using contourd::tracker::Vec2;
using contourd::tracker::Vec3;

/// A usage error: exit code 2 and the usage text.
struct UsageError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

using Args = std::span<const std::string_view>;

double number_arg(Args args, std::size_t& i, std::string_view flag) {
  if (i + 1 >= args.size()) throw UsageError(std::string(flag) + " needs a value");
  const std::string_view v = args[++i];
  if (const auto d = contourd::textparse::finite_number(v)) return *d;
  throw UsageError(std::string(flag) + ": not a number: " + std::string(v));
}

std::string json_string(std::string_view s) {
  std::string out = "\"";
  for (const char c : s) {
    if (c == '"' || c == '\\') out += '\\';
    if (static_cast<unsigned char>(c) < 0x20) {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\u%04x", c);
      out += buf;
      continue;
    }
    out += c;
  }
  return out + "\"";
}

int score(Args args) {
  std::vector<std::string_view> files;
  bool raw = false, json = false;
  contourd::sim::ScoreOptions opt;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string_view a = args[i];
    if (a == "--raw")
      raw = true;
    else if (a == "--json")
      json = true;
    else if (a == "--tolerance-mm")
      opt.coverage_tolerance_m = number_arg(args, i, a) * 1e-3;
    else if (a == "--closure-mm")
      opt.closure_tolerance_m = number_arg(args, i, a) * 1e-3;
    else if (a.starts_with("--"))
      throw UsageError("unknown option " + std::string(a));
    else
      files.push_back(a);
  }
  if (files.size() != 2) throw UsageError("score needs PART.json and CONTOUR.csv");
  const Part part = contourd::sim::load_part(std::string(files[0]));
  const auto points = contourd::sim::load_contour_csv(
      std::string(files[1]), raw ? "raw_x_mm" : "x_mm", raw ? "raw_y_mm" : "y_mm");
  const auto s = contourd::sim::score_contour(part, points, opt);
  for (const auto& w : part.warnings) std::fprintf(stderr, "warning: %s\n", w.c_str());
  if (json) {
    std::printf(
        "{\"part\": %s, \"contour\": %s, \"columns\": %s, \"points\": %zu, \"rms_mm\": %.6f, "
        "\"max_mm\": %.6f, \"mean_signed_mm\": %.6f, \"coverage\": %.6f, "
        "\"coverage_tolerance_mm\": %.6f, "
        "\"closed\": %s, \"closure_gap_mm\": %.6f, \"turns\": %.6f}\n",
        json_string(part.name).c_str(), json_string(files[1]).c_str(),
        raw ? "\"raw\"" : "\"compensated\"", s.points, s.rms_m * 1e3, s.max_m * 1e3,
        s.mean_signed_m * 1e3, s.coverage, opt.coverage_tolerance_m * 1e3,
        s.closed ? "true" : "false", s.closure_gap_m * 1e3, s.turns);
  } else {
    std::printf("part      %s (%s)\n", part.name.c_str(), std::string(files[0]).c_str());
    std::printf("points    %zu (%s)\n", s.points, raw ? "raw_x_mm, raw_y_mm" : "x_mm, y_mm");
    std::printf("rms       %.3f mm\n", s.rms_m * 1e3);
    std::printf("max       %.3f mm\n", s.max_m * 1e3);
    std::printf("mean      %+.3f mm (signed; negative = inside the part: the outline shrank)\n",
                s.mean_signed_m * 1e3);
    std::printf("coverage  %.1f %% of the outline within %.3f mm\n", s.coverage * 100.0,
                opt.coverage_tolerance_m * 1e3);
    std::printf("closed    %s (last point %.2f mm from the first, %.2f turns)\n",
                s.closed ? "yes" : "no", s.closure_gap_m * 1e3, s.turns);
  }
  return 0;
}

/// A regular n-gon part of the given radius at the table centre.
Part polygon_part(int n, double radius_m) {
  std::vector<Vec2> v;
  for (int i = 0; i < n; ++i) {
    const double a = 2.0 * std::numbers::pi * i / n;
    v.push_back({radius_m * std::cos(a), radius_m * std::sin(a)});
  }
  return contourd::sim::make_part("bench-" + std::to_string(n) + "-gon", v, 0.025, {}, 0.0,
                                  "bench");
}

using contourd::sim::TraceSetup;

/// The cell of --cell: a file, or "nominal" (also when the flag is absent).
contourd::sim::CellDeviations cell_arg(const std::string& path_or_nominal) {
  return contourd::sim::load_cell(path_or_nominal, contourd::tracker::default_arm().joints.size());
}

const char* mode_name(contourd::tracker::Mode m) {
  return m == contourd::tracker::Mode::kStepwise ? "stepwise" : "continuous";
}

void write_csv(const std::string& path, const std::vector<contourd::tracker::ContourPoint>& pts) {
  FILE* f = std::fopen(path.c_str(), "w");
  if (!f) throw std::runtime_error(path + ": cannot write");
  std::size_t nq = pts.empty() ? 0 : pts.front().q_rad.n;
  std::fprintf(f, "seq,t_s,x_mm,y_mm,raw_x_mm,raw_y_mm,fx_n,fy_n");
  for (std::size_t i = 0; i < nq; ++i) std::fprintf(f, ",q%zu_rad", i + 1);
  std::fprintf(f, "\n");
  for (const auto& p : pts) {
    std::fprintf(f, "%u,%.6f,%.6f,%.6f,%.6f,%.6f,%.6f,%.6f", p.seq, p.t_s, p.p_m.x * 1e3,
                 p.p_m.y * 1e3, p.p_raw_m.x * 1e3, p.p_raw_m.y * 1e3, p.f_table_n.x, p.f_table_n.y);
    for (std::size_t i = 0; i < nq; ++i) std::fprintf(f, ",%.9f", p.q_rad[i]);
    std::fprintf(f, "\n");
  }
  std::fclose(f);
}

/// The flags trace and budget share: --mode, --direction, --seed, --start, --heading, --cell,
/// --param.
/// True when args[i] was one of them (i then points at its last word).
bool trace_flag(Args args, std::size_t& i, TraceSetup& t, std::string& cell) {
  const std::string_view a = args[i];
  auto value = [&]() -> std::string_view {
    if (i + 1 >= args.size()) throw UsageError(std::string(a) + " needs a value");
    return args[++i];
  };
  if (a == "--mode") {
    const auto v = value();
    if (v == "stepwise")
      t.mode = contourd::tracker::Mode::kStepwise;
    else if (v == "continuous")
      t.mode = contourd::tracker::Mode::kContinuous;
    else
      throw UsageError("--mode: stepwise or continuous, not " + std::string(v));
  } else if (a == "--direction") {
    const auto v = value();
    if (v == "cw")
      t.direction = contourd::tracker::Direction::kCw;
    else if (v == "ccw")
      t.direction = contourd::tracker::Direction::kCcw;
    else
      throw UsageError("--direction: cw or ccw, not " + std::string(v));
  } else if (a == "--seed") {
    t.seed = static_cast<std::uint64_t>(number_arg(args, i, a));
  } else if (a == "--start") {
    const std::string v(value());
    const auto comma = v.find(',');
    try {
      if (comma == std::string::npos) throw std::invalid_argument(v);
      t.start_m = Vec2{std::stod(v.substr(0, comma)) * 1e-3, std::stod(v.substr(comma + 1)) * 1e-3};
    } catch (const std::exception&) {
      throw UsageError("--start: expected X_MM,Y_MM, got " + v);
    }
  } else if (a == "--heading") {
    t.heading_rad = number_arg(args, i, a) * std::numbers::pi / 180.0;
  } else if (a == "--cell") {
    cell = std::string(value());
  } else if (a == "--param") {
    const std::string v(value());
    const auto eq = v.find('=');
    std::size_t used = 0;
    double x = 0.0;
    try {
      if (eq == std::string::npos || eq == 0) throw std::invalid_argument(v);
      x = std::stod(v.substr(eq + 1), &used);
    } catch (const std::exception&) {
      throw UsageError("--param: expected NAME=VALUE (a tracker parameter, SI units), got " + v);
    }
    if (used != v.size() - eq - 1 || !std::isfinite(x))
      throw UsageError("--param: expected NAME=VALUE (a tracker parameter, SI units), got " + v);
    t.params.emplace_back(v.substr(0, eq), x);
  } else {
    return false;
  }
  return true;
}

/// A trace's pace: from its first to its last point, and its impact reflexes.
struct Pace {
  double tracing_time_s = 0.0;
  double path_m = 0.0;  ///< along the compensated points
  int impacts = 0;
  double speed_m_s() const { return tracing_time_s > 0.0 ? path_m / tracing_time_s : 0.0; }
};

Pace pace_of(const contourd::sim::TraceRun& run) {
  Pace p;
  if (run.points.size() >= 2) p.tracing_time_s = run.points.back().t_s - run.points.front().t_s;
  for (std::size_t i = 1; i < run.points.size(); ++i)
    p.path_m += (run.points[i].p_m - run.points[i - 1].p_m).norm();
  for (const auto& m : run.messages) p.impacts += m.find("impact: ") != std::string::npos;
  return p;
}

int trace(Args args) {
  std::vector<std::string_view> files;
  TraceSetup t;
  std::string cell_path = "nominal";
  bool json = false, verbose = false;
  std::string csv;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string_view a = args[i];
    if (trace_flag(args, i, t, cell_path)) {
    } else if (a == "--csv") {
      if (i + 1 >= args.size()) throw UsageError("--csv needs a value");
      csv = std::string(args[++i]);
    } else if (a == "--json") {
      json = true;
    } else if (a == "--verbose") {
      verbose = true;
    } else if (a.starts_with("--")) {
      throw UsageError("unknown option " + std::string(a));
    } else {
      files.push_back(a);
    }
  }
  if (files.size() != 1) throw UsageError("trace needs PART.json");
  const Part part = contourd::sim::load_part(std::string(files[0]));
  const auto cell = cell_arg(cell_path);
  const auto run = contourd::sim::trace_on_cell(part, cell, t);
  if (!csv.empty()) write_csv(csv, run.points);
  std::vector<Vec2> comp, raw;
  for (const auto& p : run.points) {
    comp.push_back(p.p_m);
    raw.push_back(p.p_raw_m);
  }
  const auto sc = contourd::sim::score_contour(part, comp);
  const auto sr = contourd::sim::score_contour(part, raw);
  const char* mode = mode_name(t.mode);
  const Pace pace = pace_of(run);
  if (json) {
    std::printf(
        "{\"part\": %s, \"mode\": \"%s\", \"points\": %zu, \"closed\": %s, \"end\": \"%s\", "
        "\"fault\": \"%s\", \"rms_mm\": %.6f, \"max_mm\": %.6f, \"mean_signed_mm\": %.6f, "
        "\"coverage\": %.6f, \"raw_rms_mm\": %.6f, \"raw_mean_signed_mm\": %.6f, "
        "\"sim_time_s\": %.3f, \"wall_time_s\": %.4f, \"cell\": %s, \"tracing_time_s\": %.3f, "
        "\"path_mm\": %.2f, \"speed_mm_s\": %.2f, \"max_force_n\": %.3f, \"impacts\": %d}\n",
        json_string(part.name).c_str(), mode, run.points.size(), sc.closed ? "true" : "false",
        contourd::tracker::to_string(run.phase), contourd::tracker::to_string(run.fault),
        sc.rms_m * 1e3, sc.max_m * 1e3, sc.mean_signed_m * 1e3, sc.coverage, sr.rms_m * 1e3,
        sr.mean_signed_m * 1e3, run.sim_time_s, run.wall_time_s, json_string(cell.name).c_str(),
        pace.tracing_time_s, pace.path_m * 1e3, pace.speed_m_s() * 1e3, run.max_force_n,
        pace.impacts);
  } else {
    std::printf("trace     %s, %s, seed %llu: %zu points, ended %s%s%s\n", part.name.c_str(), mode,
                static_cast<unsigned long long>(t.seed), run.points.size(),
                contourd::tracker::to_string(run.phase),
                run.fault != contourd::tracker::FaultCode::kNone ? " fault " : "",
                run.fault != contourd::tracker::FaultCode::kNone
                    ? contourd::tracker::to_string(run.fault)
                    : "");
    std::printf("cell         %s (%s)\n", cell.name.c_str(), cell_path.c_str());
    std::printf("compensated  rms %.3f  max %.3f  mean %+.3f mm  coverage %.1f %%  closed %s\n",
                sc.rms_m * 1e3, sc.max_m * 1e3, sc.mean_signed_m * 1e3, sc.coverage * 100.0,
                sc.closed ? "yes" : "no");
    std::printf("raw          rms %.3f  max %.3f  mean %+.3f mm\n", sr.rms_m * 1e3, sr.max_m * 1e3,
                sr.mean_signed_m * 1e3);
    std::printf("time         %.1f s simulated in %.2f s wall (%.0fx real time)\n", run.sim_time_s,
                run.wall_time_s, run.sim_time_s / run.wall_time_s);
    std::printf(
        "tracing      %.2f s first to last point, %.1f mm, %.1f mm/s; max |F| %.2f N, "
        "%d impact reflexes\n",
        pace.tracing_time_s, pace.path_m * 1e3, pace.speed_m_s() * 1e3, run.max_force_n,
        pace.impacts);
    if (verbose)
      for (const auto& m : run.messages) std::printf("  %s\n", m.c_str());
  }
  return 0;
}

std::string outcome(const contourd::sim::ScoredTrace& t) {
  std::string s = contourd::tracker::to_string(t.phase);
  if (t.fault != contourd::tracker::FaultCode::kNone)
    s += std::string(" ") + contourd::tracker::to_string(t.fault);
  s += t.closed ? ", closed" : ", not closed";
  return s;
}

constexpr const char* kBudgetNote =
    "errors do not add: the groups interact (a stiffness error scales with the contact force, "
    "which a force sensor error changes; a stall ends a trace early), so the root-sum-square is "
    "an estimate beside the measured total, not its sum";

int budget(Args args) {
  std::vector<std::string_view> files;
  TraceSetup t;
  std::string cell_path = "nominal";
  bool json = false;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string_view a = args[i];
    if (trace_flag(args, i, t, cell_path)) {
    } else if (a == "--json") {
      json = true;
    } else if (a.starts_with("--")) {
      throw UsageError("unknown option " + std::string(a));
    } else {
      files.push_back(a);
    }
  }
  if (files.size() != 1) throw UsageError("budget needs PART.json");
  const Part part = contourd::sim::load_part(std::string(files[0]));
  const auto cell = cell_arg(cell_path);
  const auto b = contourd::sim::error_budget(part, cell, t);
  std::vector<const contourd::sim::BudgetRow*> rows{&b.nominal};
  for (const auto& g : b.groups) rows.push_back(&g);
  rows.push_back(&b.total);
  const double total_rms_m = b.total.trace.score.rms_m;
  const double ratio = total_rms_m > 0.0 ? b.rss_m / total_rms_m : 0.0;
  if (json) {
    std::printf(
        "{\"part\": %s, \"cell\": %s, \"cell_file\": %s, \"mode\": \"%s\", \"seed\": %llu, "
        "\"rows\": [",
        json_string(part.name).c_str(), json_string(cell.name).c_str(),
        json_string(cell_path).c_str(), mode_name(t.mode), static_cast<unsigned long long>(t.seed));
    for (std::size_t i = 0; i < rows.size(); ++i) {
      const auto& r = *rows[i];
      const auto& sc = r.trace.score;
      std::printf(
          "%s{\"group\": %s, \"rms_mm\": %.6f, \"max_mm\": %.6f, \"mean_signed_mm\": %.6f, "
          "\"excess_rms_mm\": %.6f, \"worst_x_mm\": %.3f, \"worst_y_mm\": %.3f, "
          "\"worst_arc_percent\": %.2f, \"points\": %zu, \"coverage\": %.6f, \"end\": \"%s\", "
          "\"fault\": \"%s\", \"closed\": %s}",
          i ? ", " : "", json_string(r.label).c_str(), sc.rms_m * 1e3, sc.max_m * 1e3,
          sc.mean_signed_m * 1e3, r.excess_rms_m * 1e3, r.trace.worst_on_outline_m.x * 1e3,
          r.trace.worst_on_outline_m.y * 1e3, r.trace.worst_arc_share * 100.0, sc.points,
          sc.coverage, contourd::tracker::to_string(r.trace.phase),
          contourd::tracker::to_string(r.trace.fault), r.trace.closed ? "true" : "false");
    }
    std::printf(
        "], \"rss_rms_mm\": %.6f, \"total_rms_mm\": %.6f, \"rss_over_total\": %.4f, "
        "\"note\": %s}\n",
        b.rss_m * 1e3, total_rms_m * 1e3, ratio, json_string(kBudgetNote).c_str());
    return 0;
  }
  std::printf("error budget  %s on cell %s (%s), %s, seed %llu\n", part.name.c_str(),
              cell.name.c_str(), cell_path.c_str(), mode_name(t.mode),
              static_cast<unsigned long long>(t.seed));
  std::printf("compensated contour against the true outline; each group alone, the rest nominal\n");
  std::printf("%-13s %7s %7s %8s %7s  %-18s %6s  %s\n", "group", "rms mm", "max mm", "mean mm",
              "+rms mm", "worst at x,y mm", "arc %", "trace");
  for (const auto* r : rows) {
    const auto& sc = r->trace.score;
    char at[40];
    std::snprintf(at, sizeof at, "%.1f,%.1f", r->trace.worst_on_outline_m.x * 1e3,
                  r->trace.worst_on_outline_m.y * 1e3);
    char excess[16];
    if (r == &b.nominal)
      std::snprintf(excess, sizeof excess, "%s", "-");
    else
      std::snprintf(excess, sizeof excess, "%.3f", r->excess_rms_m * 1e3);
    std::printf("%-13s %7.3f %7.3f %+8.3f %7s  %-18s %6.1f  %s, %zu points\n", r->label.c_str(),
                sc.rms_m * 1e3, sc.max_m * 1e3, sc.mean_signed_m * 1e3, excess, at,
                r->trace.worst_arc_share * 100.0, outcome(r->trace).c_str(), sc.points);
  }
  std::printf("root-sum-square of the groups %.3f mm beside %.3f mm all together (ratio %.2f)\n",
              b.rss_m * 1e3, total_rms_m * 1e3, ratio);
  std::printf(
      "  (+rms: what a group adds to nominal in quadrature; the root-sum-square counts\n"
      "  nominal once and adds each group's +rms in quadrature)\n");
  // The note wrapped at 96 columns.
  std::string line;
  std::string_view rest = kBudgetNote;
  while (!rest.empty()) {
    const auto space = rest.find(' ');
    const std::string_view word = rest.substr(0, space);
    if (!line.empty() && line.size() + 1 + word.size() > 94) {
      std::printf("  %s\n", line.c_str());
      line.clear();
    }
    line += (line.empty() ? "" : " ") + std::string(word);
    rest = space == std::string_view::npos ? std::string_view() : rest.substr(space + 1);
  }
  if (!line.empty()) std::printf("  %s\n", line.c_str());
  return 0;
}

int bench(Args args) {
  double seconds = 10.0;
  bool json = false;
  std::string parts_dir = CONTOURD_PARTS_DIR;
  for (std::size_t i = 0; i < args.size(); ++i) {
    if (args[i] == "--seconds")
      seconds = number_arg(args, i, args[i]);
    else if (args[i] == "--json")
      json = true;
    else if (args[i] == "--parts" && i + 1 < args.size())
      parts_dir = std::string(args[++i]);
    else
      throw UsageError("unknown option " + std::string(args[i]));
  }
  contourd::sim::SimOptions o;
  o.part = polygon_part(100, 0.040);
  auto sim = contourd::sim::make_sim_backend(o);
  (void)contourd::sim::activate_devices(*sim);
  contourd::sim::CartesianDriver driver(*sim, o.arm);
  // Phase 1: free-space moves; phase 2: pressed 0.8 mm into the 100-gon, sliding round it at
  // 30 mm/s. Only advance() is timed (IK is the tracker's cost, not the cell's).
  const double r = o.arm.tip_radius_m;
  auto timed = [&](double sim_s, const std::function<Vec3(double)>& target) {
    const int ticks = static_cast<int>(sim_s * 1000.0);
    const auto c = driver.timed_steps(ticks, target);
    return std::tuple{c.wall_s / ticks, c.cpu_s / ticks, static_cast<long>(c.contact_steps)};
  };
  const auto [free_s, free_cpu_s, free_contacts] = timed(seconds / 2, [&](double t) {
    return Vec3{0.09 * std::cos(0.5 * t), 0.09 * std::sin(0.5 * t), 0.060};
  });
  (void)free_contacts;
  // Get to the start point above, then down beside the part.
  const double rad = 0.040 + r - 0.0008;
  timed(1.0, [&](double t) { return Vec3{rad + 0.005, 0.0, 0.060 - 0.05 * std::min(1.0, t)}; });
  timed(0.5, [&](double t) {
    return Vec3{rad + 0.005 - 0.005 * std::min(1.0, 4 * t), 0.0, 0.010};
  });
  const double w = 0.030 / rad;
  const auto [contact_s, contact_cpu_s, contact_ms] = timed(seconds / 2, [&](double t) {
    return Vec3{rad * std::cos(w * t), rad * std::sin(w * t), 0.010};
  });
  const double contact_share = contact_ms / (seconds / 2 * 1000.0);
  // Lock-step traces of the sample parts, both modes.
  struct TraceFigure {
    std::string part;
    const char* mode;
    contourd::sim::TraceRun run;
  };
  std::vector<TraceFigure> traces;
  for (const char* name : {"square-60", "l-bracket", "disc-40"}) {
    const Part part = contourd::sim::load_part(parts_dir + "/" + name + ".json");
    for (const auto mode :
         {contourd::tracker::Mode::kStepwise, contourd::tracker::Mode::kContinuous}) {
      TraceSetup t;
      t.mode = mode;
      traces.push_back({name,
                        mode == contourd::tracker::Mode::kStepwise ? "stepwise" : "continuous",
                        contourd::sim::trace_on_cell(part, {}, t)});
    }
  }
  if (json) {
    std::printf(
        "{\"part_vertices\": 100, \"free_us_per_sim_ms\": %.3f, \"free_cpu_us_per_sim_ms\": %.3f, "
        "\"contact_us_per_sim_ms\": %.3f, \"contact_cpu_us_per_sim_ms\": %.3f, "
        "\"contact_share\": %.3f, \"realtime_factor_contact\": %.1f, \"traces\": [",
        free_s * 1e6, free_cpu_s * 1e6, contact_s * 1e6, contact_cpu_s * 1e6, contact_share,
        1e-3 / contact_s);
    for (std::size_t i = 0; i < traces.size(); ++i) {
      const auto& t = traces[i];
      std::printf(
          "%s{\"part\": \"%s\", \"mode\": \"%s\", \"points\": %zu, \"closed\": %s, "
          "\"sim_time_s\": %.3f, \"wall_time_s\": %.4f, \"cpu_time_s\": %.4f}",
          i ? ", " : "", t.part.c_str(), t.mode, t.run.points.size(),
          t.run.closed ? "true" : "false", t.run.sim_time_s, t.run.wall_time_s, t.run.cpu_time_s);
    }
    std::printf("]}\n");
  } else {
    std::printf("simulated cell, default arm, 100-vertex part, 1 ms physics step\n");
    std::printf("  free space     %.2f us wall (%.2f us CPU) per simulated ms\n", free_s * 1e6,
                free_cpu_s * 1e6);
    std::printf(
        "  in contact     %.2f us wall (%.2f us CPU) per simulated ms (contact in %.0f %% of the "
        "steps)\n",
        contact_s * 1e6, contact_cpu_s * 1e6, contact_share * 100.0);
    std::printf("  lock-step      %.0fx faster than real time in contact (%.0fx on an idle core)\n",
                1e-3 / contact_s, 1e-3 / contact_cpu_s);
    std::printf("lock-step traces (tracker + cell, 1 kHz ticks)\n");
    for (const auto& t : traces)
      std::printf(
          "  %-10s %-10s %4zu points %-6s %6.1f s simulated in %5.2f s wall, %5.2f s CPU "
          "(%3.0fx)\n",
          t.part.c_str(), t.mode, t.run.points.size(), t.run.closed ? "closed" : "open",
          t.run.sim_time_s, t.run.wall_time_s, t.run.cpu_time_s,
          t.run.sim_time_s / t.run.wall_time_s);
  }
  return 0;
}

/// replay: a trace, then path replays of its points with each shaper, on one cell.
int replay(Args args) {
  std::vector<std::string_view> files;
  TraceSetup t;
  t.mode = contourd::tracker::Mode::kContinuous;
  std::string cell_path = "nominal";
  std::vector<contourd::tracker::ShaperKind> shapers{contourd::tracker::ShaperKind::kNone,
                                                     contourd::tracker::ShaperKind::kZvd};
  bool json = false, feed_forward = true;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string_view a = args[i];
    if (trace_flag(args, i, t, cell_path)) {
    } else if (a == "--shapers") {
      if (i + 1 >= args.size()) throw UsageError("--shapers needs a value");
      shapers.clear();
      std::string_view v = args[++i];
      while (!v.empty()) {
        const std::string_view w = v.substr(0, v.find(','));
        if (w == "none")
          shapers.push_back(contourd::tracker::ShaperKind::kNone);
        else if (w == "zv")
          shapers.push_back(contourd::tracker::ShaperKind::kZv);
        else if (w == "zvd")
          shapers.push_back(contourd::tracker::ShaperKind::kZvd);
        else
          throw UsageError("--shapers: a comma-separated list of none, zv, zvd, not " +
                           std::string(w));
        v = w.size() < v.size() ? v.substr(w.size() + 1) : std::string_view{};
      }
    } else if (a == "--no-feed-forward") {
      feed_forward = false;
    } else if (a == "--json") {
      json = true;
    } else if (a.starts_with("--")) {
      throw UsageError("unknown option " + std::string(a));
    } else {
      files.push_back(a);
    }
  }
  if (files.size() != 1) throw UsageError("replay needs PART.json");
  namespace tk = contourd::tracker;
  contourd::sim::SimOptions o;
  o.part = contourd::sim::load_part(std::string(files[0]));
  o.cell = cell_arg(cell_path);
  o.seed = t.seed;
  auto sim = contourd::sim::make_sim_backend(o);
  if (!contourd::sim::activate_devices(*sim))
    throw std::runtime_error("cannot activate the simulated devices");
  const tk::Kinematics kin(o.arm);  // the nominal arm: the cell's deviations are unmeasured
  const tk::TrackerParams p = contourd::sim::trace_params(t);
  tk::Tracker tr(kin, p);
  if (!tr.start(contourd::sim::trace_request(t)))
    throw std::runtime_error("the tracker refused to start");
  double tracing_s = 0.0;
  const auto trace = contourd::sim::run_lockstep(
      *sim, tr, p.max_duration_s + 60.0, 0.001, [&](const tk::TrackerOutput& out, double) {
        tracing_s = std::max(tracing_s, out.tracing_time_s);
      });
  if (!trace.closed) throw std::runtime_error("the trace did not close: nothing to replay");
  if (json) {
    std::printf("{\"part\": %s, \"cell\": %s, \"mode\": \"%s\", \"trace_s\": %.3f, \"replays\": [",
                json_string(o.part.name).c_str(), json_string(cell_path).c_str(), mode_name(t.mode),
                tracing_s);
  } else {
    std::printf("%s on %s: traced (%s) in %.2f s, first to last point\n", o.part.name.c_str(),
                cell_path.c_str(), mode_name(t.mode), tracing_s);
  }
  // The first replay starts where the trace ended; the next ones where a replay ended (as a
  // user's hundredth does): each shaper's replay follows a first one with the first shaper.
  shapers.insert(shapers.begin(), shapers.front());
  for (std::size_t n = 0; n < shapers.size(); ++n) {
    tk::ReplayOptions ro = tk::replay_options_for(p, o.arm.tip_radius_m, tk::ReplayMode::kPath);
    ro.shaping.kind = shapers[n];
    ro.shaping.deflection_feed_forward = feed_forward;
    const tk::ReplayPlan plan = tk::plan_replay(trace.points, kin, ro, 0.001);
    if (!tr.start_replay(&plan)) throw std::runtime_error("the tracker refused the replay");
    double t_first = -1.0, t_last = -1.0, t_follow = -1.0, f_max_n = 0.0, off_m = 0.0;
    // The true tip's least gap to the part's side (tip radius off) while below its top: before
    // the path (the descent beside its first sample and the blend onto it), and along it.
    double gap_descent_m = 1e9, gap_follow_m = 1e9;
    bool completed = false;
    const auto on_tick = [&](const tk::TrackerOutput& out, double t_s) {
      if (out.phase != tk::Phase::kReplay) return;
      if (t_first < 0.0) t_first = t_s;
      t_last = t_s;
      f_max_n = std::max(f_max_n, out.f_corrected_n.norm());
      completed = out.replay_progress >= 0.999;
      double& least = out.replay_progress > 0.0 ? gap_follow_m : gap_descent_m;
      least = std::min(
          least, contourd::sim::side_gap_m(o.part, sim->true_tip_position_m(), o.arm.tip_radius_m));
      if (!(out.replay_progress > 0.0) || out.replay_progress >= 1.0) return;
      if (t_follow < 0.0) t_follow = t_s;
      // Across the path: the nearest planned sample within 50 ms of the one sent.
      const std::size_t count = plan.p_tip_m.size();
      const auto k = static_cast<std::size_t>(out.replay_progress * static_cast<double>(count - 1));
      const Vec2 tip = sim->true_tip_position_m().xy();
      double d = 1e9;
      for (std::size_t i = k > 50 ? k - 50 : 0; i < std::min(count, k + 50); ++i)
        d = std::min(d, (tip - plan.p_tip_m[i]).norm());
      off_m = std::max(off_m, d);
    };
    const auto run = contourd::sim::run_lockstep(*sim, tr, 600.0, 0.001, on_tick);
    const double replay_s = t_last - t_first + 0.001, follow_s = t_last - t_follow + 0.001;
    const char* shaper = shapers[n] == tk::ShaperKind::kNone ? "none"
                         : shapers[n] == tk::ShaperKind::kZv ? "zv"
                                                             : "zvd";
    if (json) {
      std::printf(
          "%s{\"first\": %s, \"shaper\": \"%s\", \"feed_forward\": %s, \"completed\": %s, "
          "\"fault\": \"%s\", "
          "\"replay_s\": %.3f, \"follow_s\": %.3f, \"plan_s\": %.3f, \"ratio\": %.4f, "
          "\"f_max_n\": %.3f, \"off_path_mm\": %.4f, \"descent_gap_mm\": %.4f, "
          "\"follow_gap_mm\": %.4f}",
          n ? ", " : "", n == 0 ? "true" : "false", shaper, feed_forward ? "true" : "false",
          completed ? "true" : "false", tk::to_string(run.fault), replay_s, follow_s,
          plan.duration_s, replay_s / tracing_s, f_max_n, off_m * 1e3, gap_descent_m * 1e3,
          gap_follow_m * 1e3);
    } else {
      std::printf(
          "  %s replay (path, shaper %s%s): %.2f s (follow %.2f s), replay / trace %.3f, max |F| "
          "%.2f N, off the path by up to %.3f mm, least gap to the part %.3f mm descending, "
          "%.3f mm along the path, %s\n",
          n == 0 ? "first" : "next ", shaper, feed_forward ? "" : ", no feed-forward", replay_s,
          follow_s, replay_s / tracing_s, f_max_n, off_m * 1e3, gap_descent_m * 1e3,
          gap_follow_m * 1e3, completed ? "completed" : tk::to_string(run.fault));
    }
  }
  if (json) std::printf("]}\n");
  return 0;
}

/// emulate: argument errors are usage errors.
int emulate(Args args) {
  try {
    return contourd::sim::emulate_main(args);
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
}

const char* const kUsage =
    "usage: contour-sim COMMAND [ARGS]\n"
    "  score PART.json CONTOUR.csv [--raw] [--json] [--tolerance-mm T] [--closure-mm C]\n"
    "        distances of the contour's points to the part's true outline: RMS, max, mean\n"
    "        signed (mm), share of the outline within T mm (default 1), closed or not\n"
    "        (--raw scores raw_x_mm,raw_y_mm instead of x_mm,y_mm)\n"
    "  trace PART.json [--mode stepwise|continuous] [--direction cw|ccw] [--seed N]\n"
    "        [--start X_MM,Y_MM] [--heading DEG] [--cell FILE.json|nominal] [--csv OUT.csv]\n"
    "        [--param NAME=VALUE]... [--json] [--verbose]\n"
    "        one lock-step trace by the tracker on the simulated cell, scored (no --start:\n"
    "        the tracker searches the table for the part, lines 15 mm apart); --cell: the\n"
    "        true cell's deviations from the arm the tracker compensates with (default nominal);\n"
    "        --param: a tracker parameter by name, SI units (tangential_speed_m_s=0.08); the\n"
    "        figures include the tracing speed (first to last point), max |F| and impacts\n"
    "  budget PART.json --cell FILE.json [--mode stepwise|continuous] [--seed N] [--json]\n"
    "        [--direction cw|ccw] [--start X_MM,Y_MM] [--heading DEG] [--param NAME=VALUE]...\n"
    "        error budget: the part traced nominal, with each deviation group of the cell\n"
    "        alone (stiffness, kinematics, backlash, force sensor, torque limit), then all\n"
    "        together; RMS, max, mean signed error, where the largest is, root-sum-square\n"
    "  replay PART.json [--cell FILE.json|nominal] [--shapers none,zv,zvd] [--no-feed-forward]\n"
    "        [--mode stepwise|continuous] [--seed N] [--start X_MM,Y_MM] [--param NAME=VALUE]...\n"
    "        [--json]\n"
    "        a lock-step trace (continuous unless told), then a path replay of its points\n"
    "        with each shaper (default none,zvd), after a first one from where the trace\n"
    "        ended: replay time (rise to the end of the\n"
    "        follow) over the tracing time (first to last point), peak |F|, the true tip's\n"
    "        largest distance across the planned path\n"
    "  bench [--seconds S] [--parts DIR] [--json]\n"
    "        cost of one simulated millisecond (default arm, 100-vertex part) and the wall\n"
    "        time of lock-step traces of the sample parts\n"
    "  emulate --part PART.json [--arm dynamixel:PATH | canopen:unix:PATH]\n"
    "        [--force ft300:PATH | ati-can] [--can-nodes 1..n] [--ati-base 0x010] [--seed N]\n"
    "        [--fault SWITCH]... [--control FIFO] [--no-noise] [--no-power-up-stream]\n"
    "        [--cell FILE.json|nominal]\n"
    "        Dynamixel servos and an FT 300 on pseudo-terminals linked at PATH, or CiA 402\n"
    "        drives and an ATI Net F/T box on a CAN bus emulated over a Unix socket, backed\n"
    "        by the cell in real time, until SIGTERM (options, switches: sim/README.md)\n";

struct Command {
  std::string_view name;
  std::function<int(Args)> run;
};

}  // namespace

int main(int argc, char** argv) {
  const std::vector<std::string_view> all(argv + 1, argv + argc);
  const std::vector<Command> commands{{"score", score},   {"trace", trace}, {"budget", budget},
                                      {"replay", replay}, {"bench", bench}, {"emulate", emulate}};
  if (all.empty() || all[0] == "-h" || all[0] == "--help") {
    std::fputs(kUsage, all.empty() ? stderr : stdout);
    return all.empty() ? 2 : 0;
  }
  for (const Command& c : commands) {
    if (c.name != all[0]) continue;
    try {
      return c.run(Args(all).subspan(1));
    } catch (const UsageError& e) {
      std::fprintf(stderr, "contour-sim %s: %s\n%s", std::string(c.name).c_str(), e.what(), kUsage);
      return 2;
    } catch (const std::exception& e) {
      std::fprintf(stderr, "contour-sim %s: %s\n", std::string(c.name).c_str(), e.what());
      return 1;
    }
  }
  std::fprintf(stderr, "contour-sim: unknown command \"%s\"\n%s", std::string(all[0]).c_str(),
               kUsage);
  return 2;
}
