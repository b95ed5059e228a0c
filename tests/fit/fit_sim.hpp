#pragma once
// A geometric stand-in for the guarded touch: a disc tip moved along a line against an outline
// placed at a pose only the test knows.

#include <cmath>
#include <numbers>
#include <random>
#include <vector>

#include "contourd/fit/locate_plan.hpp"
#include "contourd/fit/outline.hpp"

namespace contourd::fit::testing {

inline std::vector<Vec2> rectangle(double w_m, double h_m, Vec2 c = {}) {
  return {{c.x - w_m / 2, c.y - h_m / 2},
          {c.x + w_m / 2, c.y - h_m / 2},
          {c.x + w_m / 2, c.y + h_m / 2},
          {c.x - w_m / 2, c.y + h_m / 2}};
}

// An L bracket 60 x 50 mm with 20 mm wide arms, clockwise.
inline std::vector<Vec2> l_bracket() {
  return {{0.0, 0.0}, {0.0, 0.050}, {0.020, 0.050}, {0.020, 0.020}, {0.060, 0.020}, {0.060, 0.0}};
}

inline std::vector<Vec2> disc(double r_m, int n, Vec2 c = {}) {
  std::vector<Vec2> p;
  for (int i = 0; i < n; ++i) {
    const double a = 2.0 * std::numbers::pi * i / n;
    p.push_back({c.x + r_m * std::cos(a), c.y + r_m * std::sin(a)});
  }
  return p;
}

// No symmetry: a pentagon with unequal sides and one bevelled corner.
inline std::vector<Vec2> asymmetric() {
  return {{-0.030, -0.020}, {0.035, -0.020}, {0.035, 0.005}, {0.015, 0.025}, {-0.025, 0.015}};
}

struct TouchSim {
  Outline truth;
  double tip_radius_m = 0.002;
  double noise_m = 0.0;
  std::mt19937 rng{1};

  // Sphere-tracing of the tip centre: the unsigned distance to the outline is a safe step.
  bool touch(const PlannedTouch& t, Vec2* contact) {
    std::normal_distribution<double> noise(0.0, noise_m);
    double s = 0.0;
    for (int i = 0; i < 10000 && s <= t.travel_max_m; ++i) {
      const Vec2 c = t.start_m + t.direction * s;
      const Outline::Closest cl = truth.closest(c);
      const double gap = std::abs(cl.distance_m) - tip_radius_m;
      if (cl.distance_m < 0.0) return false;  // started inside: the test plans wrongly
      if (gap < 1e-9) {
        *contact = cl.point_m + cl.normal_out * (noise_m > 0.0 ? noise(rng) : 0.0);
        return true;
      }
      s += gap;
    }
    return false;
  }
};

struct LocateRun {
  LocateResult result;
  int touches = 0;
  bool started_inside = false;
};

inline LocateRun run_locate(const Outline& reference, const Pose2& truth_pose,
                            const LocateOptions& options, double noise_m, unsigned seed) {
  TouchSim sim{reference.transformed(truth_pose), options.tip_radius_m, noise_m,
               std::mt19937(seed)};
  LocatePlanner planner(reference, options);
  LocateRun run;
  while (auto t = planner.next()) {
    if (sim.truth.contains(t->start_m)) run.started_inside = true;
    Vec2 c;
    const bool found = sim.touch(*t, &c);
    ++run.touches;
    planner.add(found, c);
    if (run.touches > 50) break;
  }
  run.result = planner.result();
  return run;
}

inline double deg(double rad) { return rad * 180.0 / std::numbers::pi; }
inline double rad(double deg) { return deg * std::numbers::pi / 180.0; }

}  // namespace contourd::fit::testing
