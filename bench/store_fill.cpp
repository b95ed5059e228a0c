// contourd-store-fill: fills a contour store (the daemon's own Store class, the code path the
// daemon writes with) with synthetic closed contours, so the daemon's memory and the store's
// size can be measured with many contours without tracing each one.
//
//   contourd-store-fill DB [--contours N] [--points P] [--joints J] [--json]
//
// Each contour is a circle of radius 30..50 mm sampled at P points (1 kHz time stamps, forces
// near 3 N, J joint positions), written in batches of 256 points as the store thread does.
// Prints the time taken, the database size (with its WAL) and the size per 1000 points.

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <numbers>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "contourd/daemon/store.hpp"

namespace fs = std::filesystem;

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(
        stderr,
        "usage: contourd-store-fill DB [--contours N] [--points P] [--joints J] [--json]\n");
    return 2;
  }
  const std::string db = argv[1];
  int contours = 1000, points = 300, joints = 4;
  bool json = false;
  for (int i = 2; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--json")
      json = true;
    else if (a == "--contours" && i + 1 < argc)
      contours = std::stoi(argv[++i]);
    else if (a == "--points" && i + 1 < argc)
      points = std::stoi(argv[++i]);
    else if (a == "--joints" && i + 1 < argc)
      joints = std::stoi(argv[++i]);
    else {
      std::fprintf(stderr, "contourd-store-fill: unknown option %s\n", a.c_str());
      return 2;
    }
  }
  if (contours < 0 || points < 1 || joints < 1 ||
      joints > static_cast<int>(contourd::tracker::kMaxJoints)) {
    std::fprintf(stderr, "contourd-store-fill: bad --contours/--points/--joints\n");
    return 2;
  }
  try {
    const auto t0 = std::chrono::steady_clock::now();
    std::mt19937_64 rng(7);
    std::normal_distribution<double> noise(0.0, 0.05);
    std::uniform_real_distribution<double> radius(0.030, 0.050);
    std::uint64_t total_points = 0;
    {
      contourd::daemon::Store store(db);
      std::vector<contourd::tracker::ContourPoint> batch;
      for (int c = 0; c < contours; ++c) {
        contourd::daemon::ContourMeta meta;
        meta.name = "synthetic-" + std::to_string(c);
        meta.created_unix_ms = 1'800'000'000'000 + c;
        meta.backend = "sim";
        meta.object = "synthetic";
        meta.start_x_m = -0.110;
        meta.joint_count = static_cast<std::uint32_t>(joints);
        const auto id = store.create_contour(meta);
        const double r = radius(rng);
        batch.clear();
        for (int k = 0; k < points; ++k) {
          const double a = 2.0 * std::numbers::pi * k / points;
          contourd::tracker::ContourPoint p;
          p.seq = static_cast<std::uint32_t>(k);
          p.t_s = 0.5 + 0.02 * k;
          p.n_in = {-std::cos(a), -std::sin(a)};
          p.p_m = {r * std::cos(a), r * std::sin(a)};
          p.p_raw_m = {(r - 0.0006) * std::cos(a), (r - 0.0006) * std::sin(a)};
          p.f_table_n = {-3.0 * p.n_in.x + noise(rng), -3.0 * p.n_in.y + noise(rng)};
          p.q_rad.n = static_cast<std::size_t>(joints);
          for (int j = 0; j < joints; ++j) p.q_rad[j] = 0.1 * j + 0.3 * std::sin(a + j);
          batch.push_back(p);
          if (batch.size() == 256) {
            store.append_points(id, batch);
            batch.clear();
          }
        }
        if (!batch.empty()) store.append_points(id, batch);
        store.finish_contour(id, true, true, 0, "", 0.5 + 0.02 * points);
        total_points += static_cast<std::uint64_t>(points);
      }
    }
    const double elapsed_s =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    std::uintmax_t bytes = 0;
    for (const char* suffix : {"", "-wal", "-shm"}) {
      std::error_code ec;
      const auto n = fs::file_size(db + suffix, ec);
      if (!ec && std::string(suffix) != "-shm") bytes += n;
    }
    const double per_1000 = total_points ? bytes * 1000.0 / static_cast<double>(total_points) : 0.0;
    if (json) {
      std::printf(
          "{\"db\": \"%s\", \"contours\": %d, \"points_per_contour\": %d, \"joints\": %d, "
          "\"total_points\": %llu, \"seconds\": %.3f, \"db_bytes\": %llu, "
          "\"bytes_per_1000_points\": %.0f}\n",
          db.c_str(), contours, points, joints, static_cast<unsigned long long>(total_points),
          elapsed_s, static_cast<unsigned long long>(bytes), per_1000);
    } else {
      std::printf(
          "%d contours x %d points (%d joints) in %.2f s: %s is %.2f MB, %.1f kB per 1000 points\n",
          contours, points, joints, elapsed_s, db.c_str(), bytes / 1e6, per_1000 / 1e3);
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "contourd-store-fill: %s\n", e.what());
    return 1;
  }
  return 0;
}
