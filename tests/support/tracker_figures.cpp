// Prints the tracker's figures against the analytic contact model: per shape, mode and
// direction the points, RMS and max error of the raw and compensated contact points, the share
// of force samples inside the band, the simulated approach and trace times and the mean
// tangential speed. Usage: tracker_figures [shape ...] [--mu=0.3] [--verbose]
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "analytic_cell.hpp"

using namespace contourd;

int main(int argc, char** argv) {
  std::vector<std::string> shapes;
  double mu = 0.0;
  bool verbose = false;
  double servo_hz = 0.0, settle = -1.0;
  double v_mm_s = 0.0, kp = 0.0, ki = -1.0, turn = 0.0;
  const char* dump = nullptr;
  std::vector<tracker::Mode> modes{tracker::Mode::kStepwise, tracker::Mode::kContinuous};
  for (int i = 1; i < argc; ++i) {
    if (std::strncmp(argv[i], "--mu=", 5) == 0)
      mu = std::atof(argv[i] + 5);
    else if (std::strcmp(argv[i], "--verbose") == 0)
      verbose = true;
    else if (std::strncmp(argv[i], "--dump=", 7) == 0)
      dump = argv[i] + 7;
    else if (std::strncmp(argv[i], "--servo-hz=", 11) == 0)
      servo_hz = std::atof(argv[i] + 11);
    else if (std::strncmp(argv[i], "--settle=", 9) == 0)
      settle = std::atof(argv[i] + 9);
    else if (std::strncmp(argv[i], "--v=", 4) == 0)
      v_mm_s = std::atof(argv[i] + 4);
    else if (std::strncmp(argv[i], "--kp=", 5) == 0)
      kp = std::atof(argv[i] + 5);
    else if (std::strncmp(argv[i], "--ki=", 5) == 0)
      ki = std::atof(argv[i] + 5);
    else if (std::strncmp(argv[i], "--turn=", 7) == 0)
      turn = std::atof(argv[i] + 7);
    else if (std::strcmp(argv[i], "--continuous") == 0)
      modes = {tracker::Mode::kContinuous};
    else if (std::strcmp(argv[i], "--stepwise") == 0)
      modes = {tracker::Mode::kStepwise};
    else
      shapes.emplace_back(argv[i]);
  }
  if (shapes.empty()) shapes = {"square-60", "l-bracket", "disc-40"};
  const tracker::Kinematics arm(tracker::default_arm());
  std::printf("%-10s %-10s %-3s %5s %8s %8s %8s %8s %6s %8s %8s %8s %-12s\n", "shape", "mode",
              "dir", "pts", "rawRMS", "rawMax", "compRMS", "compMax", "band", "approach", "trace",
              "v_mm/s", "end");
  for (const auto& shape : shapes) {
    for (auto mode : modes) {
      for (auto dir : {tracker::Direction::kCw, tracker::Direction::kCcw}) {
        test::Scenario s;
        s.shape = shape;
        s.mode = mode;
        s.direction = dir;
        s.request.start_m = {-0.110, 0.0};
        s.request.heading_rad = 0.0;
        s.cell.mu = mu;
        s.cell.servo_natural_hz = servo_hz;
        auto p = test::scenario_params(s);
        if (v_mm_s > 0.0) p.tangential_speed_m_s = v_mm_s * 1e-3;
        if (kp > 0.0) p.force_gain_m_per_s_n = kp;
        if (ki >= 0.0) p.force_integral_gain_m_per_s2_n = ki;
        if (turn > 0.0) p.corner_turn_rate_rad_s = turn;
        if (settle >= 0.0) p.settle_time_s = settle;
        const auto r = test::run_scenario(arm, p, s);
        std::printf(
            "%-10s %-10s %-3s %5zu %8.3f %8.3f %8.3f %8.3f %5.1f%% %7.1fs %7.1fs %8.1f %s%s\n",
            shape.c_str(), test::mode_name(mode), test::direction_name(dir), r.stats.points.size(),
            r.raw.rms_m * 1e3, r.raw.max_m * 1e3, r.comp.rms_m * 1e3, r.comp.max_m * 1e3,
            r.band_share * 100.0, r.stats.approach_time_s, r.stats.tracing_time_s,
            r.mean_speed_m_s * 1e3, tracker::to_string(r.stats.phase),
            r.stats.closed ? " closed" : "");
        if (dump != nullptr) {
          const std::string fn = std::string(dump) + "-" + shape + "-" + test::mode_name(mode) +
                                 "-" + test::direction_name(dir) + ".csv";
          if (FILE* f = std::fopen(fn.c_str(), "w")) {
            std::fprintf(f, "seq,t_s,x_mm,y_mm,raw_x_mm,raw_y_mm,fx_n,fy_n,nx,ny\n");
            for (const auto& pt : r.stats.points) {
              std::fprintf(f, "%u,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f\n", pt.seq, pt.t_s,
                           pt.p_m.x * 1e3, pt.p_m.y * 1e3, pt.p_raw_m.x * 1e3, pt.p_raw_m.y * 1e3,
                           pt.f_table_n.x, pt.f_table_n.y, pt.n_in.x, pt.n_in.y);
            }
            std::fclose(f);
          }
        }
        if (verbose) {
          for (const auto& m : r.stats.messages) std::printf("    %s\n", m.c_str());
          std::printf("    mu estimate %.3f, max |F| %.2f N\n", r.stats.mu_estimate,
                      r.stats.max_force_n);
        }
      }
    }
  }
  return 0;
}
