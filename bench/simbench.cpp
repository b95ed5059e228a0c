// contourd-simbench: cost of one simulated millisecond of the ODE cell (the physics step alone,
// advance()) against part vertex count.
//
//   contourd-simbench [--vertices 24,100,400,1600] [--seconds S] [--json]
//
// For each count a circle-ish part (radius 40 mm with a seeded +-0.3 mm radial wobble, so the
// mesh is not a perfectly regular polygon) sits at the table centre. The probe first moves in
// free space for S/2 simulated seconds, then is pressed 0.8 mm into the outline and slid round
// it at 30 mm/s for S/2 (the same protocol as `contour-sim bench`). Only advance() is timed;
// inverse kinematics (the tracker's cost) is not.

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <functional>
#include <numbers>
#include <random>
#include <sstream>
#include <stdexcept>
#include <string>
#include <tuple>
#include <vector>

#include "contourd/part/part.hpp"
#include "contourd/sim/sim.hpp"
#include "contourd/sim/trace_run.hpp"

using contourd::tracker::Vec2;
using contourd::tracker::Vec3;

namespace {

constexpr double kRadiusM = 0.040;

contourd::sim::Part circleish_part(int n) {
  std::mt19937_64 rng(static_cast<std::uint64_t>(n));
  std::uniform_real_distribution<double> wobble(-0.0003, 0.0003);
  std::vector<Vec2> v;
  for (int i = 0; i < n; ++i) {
    const double a = 2.0 * std::numbers::pi * i / n;
    const double r = kRadiusM + wobble(rng);
    v.push_back({r * std::cos(a), r * std::sin(a)});
  }
  return contourd::sim::make_part("circleish-" + std::to_string(n), v, 0.025, {0.0, 0.0}, 0.0,
                                  "simbench");
}

struct Figure {
  int vertices = 0;
  double free_wall_us = 0, free_cpu_us = 0, contact_wall_us = 0, contact_cpu_us = 0,
         contact_share = 0;
};

Figure measure(int n, double seconds) {
  contourd::sim::SimOptions o;
  o.part = circleish_part(n);
  auto sim = contourd::sim::make_sim_backend(o);
  if (!contourd::sim::activate_devices(*sim)) {
    throw std::runtime_error("cannot activate the simulated devices");
  }
  contourd::sim::CartesianDriver driver(*sim, o.arm);
  auto timed = [&](double sim_s, const std::function<Vec3(double)>& target) {
    const int ticks = std::max(1, static_cast<int>(sim_s * 1000.0));
    const auto c = driver.timed_steps(ticks, target);
    return std::tuple{c.wall_s / ticks * 1e6, c.cpu_s / ticks * 1e6,
                      static_cast<double>(c.contact_steps) / ticks};
  };
  Figure f;
  f.vertices = n;
  std::tie(f.free_wall_us, f.free_cpu_us, std::ignore) = timed(seconds / 2, [&](double t) {
    return Vec3{0.09 * std::cos(0.5 * t), 0.09 * std::sin(0.5 * t), 0.060};
  });
  const double rad = kRadiusM + o.arm.tip_radius_m - 0.0008;
  timed(1.0, [&](double t) { return Vec3{rad + 0.005, 0.0, 0.060 - 0.05 * std::min(1.0, t)}; });
  timed(0.5, [&](double t) {
    return Vec3{rad + 0.005 - 0.005 * std::min(1.0, 4 * t), 0.0, 0.010};
  });
  const double w = 0.030 / rad;
  std::tie(f.contact_wall_us, f.contact_cpu_us, f.contact_share) =
      timed(seconds / 2, [&](double t) {
        return Vec3{rad * std::cos(w * t), rad * std::sin(w * t), 0.010};
      });
  return f;
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<int> counts{24, 100, 400, 1600};
  double seconds = 6.0;
  bool json = false;
  try {
    for (int i = 1; i < argc; ++i) {
      const std::string a = argv[i];
      if (a == "--json") {
        json = true;
      } else if (a == "--seconds" && i + 1 < argc) {
        seconds = std::stod(argv[++i]);
      } else if (a == "--vertices" && i + 1 < argc) {
        counts.clear();
        std::stringstream ss(argv[++i]);
        std::string item;
        while (std::getline(ss, item, ',')) counts.push_back(std::stoi(item));
      } else {
        std::fprintf(
            stderr,
            "usage: contourd-simbench [--vertices 24,100,400,1600] [--seconds S] [--json]\n");
        return 2;
      }
    }
    if (seconds <= 0 || counts.empty())
      throw std::invalid_argument("--seconds must be > 0, --vertices non-empty");
    std::vector<Figure> figures;
    for (int n : counts) figures.push_back(measure(n, seconds));
    if (json) {
      std::printf("{\"seconds\": %.3f, \"parts\": [", seconds);
      for (std::size_t i = 0; i < figures.size(); ++i) {
        const auto& f = figures[i];
        std::printf(
            "%s{\"vertices\": %d, \"free_wall_us_per_sim_ms\": %.3f, \"free_cpu_us_per_sim_ms\": "
            "%.3f, "
            "\"contact_wall_us_per_sim_ms\": %.3f, \"contact_cpu_us_per_sim_ms\": %.3f, "
            "\"contact_share\": %.3f}",
            i ? ", " : "", f.vertices, f.free_wall_us, f.free_cpu_us, f.contact_wall_us,
            f.contact_cpu_us, f.contact_share);
      }
      std::printf("]}\n");
    } else {
      std::printf(
          "vertices  free wall/CPU us per sim ms  contact wall/CPU us per sim ms  contact share\n");
      for (const auto& f : figures)
        std::printf("%8d  %10.2f / %-10.2f       %10.2f / %-10.2f          %5.1f %%\n", f.vertices,
                    f.free_wall_us, f.free_cpu_us, f.contact_wall_us, f.contact_cpu_us,
                    f.contact_share * 100);
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "contourd-simbench: %s\n", e.what());
    return 1;
  }
  return 0;
}
