// contourd-store-sync-bench: what synchronous=FULL costs a point batch. Commits batches of
// points (the store's points table and insert, WAL) at synchronous=NORMAL and at FULL,
// alternating, and times each commit; then the daemon's own Store: append_points (NORMAL) and
// finish_contour (FULL).
//
//   contourd-store-sync-bench DIR [--batches N] [--points P] [--json]
//
// DIR should be on the file system the daemon's database lives on: the figure is its fsync.

#include <sqlite3.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <vector>

#include "contourd/daemon/store.hpp"

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

double median_ms(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

void exec(sqlite3* db, const char* sql) {
  char* err = nullptr;
  if (sqlite3_exec(db, sql, nullptr, nullptr, &err) != SQLITE_OK) {
    const std::string msg = err ? err : "?";
    sqlite3_free(err);
    throw std::runtime_error(msg);
  }
}

contourd::tracker::ContourPoint point(std::uint32_t seq) {
  contourd::tracker::ContourPoint p;
  p.seq = seq;
  p.t_s = 0.001 * seq;
  p.p_m = {0.03, 0.001 * seq};
  p.p_raw_m = p.p_m;
  p.f_table_n = {3.0, 0.1};
  p.n_in = {-1.0, 0.0};
  p.q_rad.n = 4;
  for (std::size_t j = 0; j < 4; ++j) p.q_rad[j] = 0.1 * static_cast<double>(j + seq % 7);
  return p;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr,
                 "usage: contourd-store-sync-bench DIR [--batches N] [--points P] [--json]\n");
    return 2;
  }
  const fs::path dir = argv[1];
  int batches = 200, points = 256;
  bool json = false;
  for (int i = 2; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--json")
      json = true;
    else if (a == "--batches" && i + 1 < argc)
      batches = std::stoi(argv[++i]);
    else if (a == "--points" && i + 1 < argc)
      points = std::stoi(argv[++i]);
    else {
      std::fprintf(stderr, "contourd-store-sync-bench: unknown option %s\n", a.c_str());
      return 2;
    }
  }
  if (batches < 1 || points < 1) {
    std::fprintf(stderr, "contourd-store-sync-bench: --batches and --points must be >= 1\n");
    return 2;
  }
  try {
    fs::create_directories(dir);
    const fs::path raw_path = dir / "sync-raw.db";
    for (const char* s : {"", "-wal", "-shm"}) fs::remove(raw_path.string() + s);
    sqlite3* db = nullptr;
    if (sqlite3_open(raw_path.c_str(), &db) != SQLITE_OK) throw std::runtime_error("open");
    exec(db, "PRAGMA journal_mode=WAL");
    exec(db,
         "CREATE TABLE points (contour_id INTEGER NOT NULL, seq INTEGER NOT NULL, t_s REAL, "
         "x_m REAL, y_m REAL, raw_x_m REAL, raw_y_m REAL, fx_n REAL, fy_n REAL, normal_x REAL, "
         "normal_y REAL, q_rad BLOB, PRIMARY KEY (contour_id, seq)) WITHOUT ROWID");
    sqlite3_stmt* ins = nullptr;
    sqlite3_prepare_v2(db, "INSERT INTO points VALUES (1,?,?,?,?,?,?,?,?,?,?,?)", -1, &ins,
                       nullptr);
    std::vector<double> normal_ms, full_ms;
    std::uint32_t seq = 0;
    for (int b = 0; b < 2 * batches; ++b) {
      const bool full = b % 2 == 1;  // alternate, so that load changes hit both alike
      exec(db, full ? "PRAGMA synchronous=FULL" : "PRAGMA synchronous=NORMAL");
      const auto t0 = Clock::now();
      exec(db, "BEGIN IMMEDIATE");
      for (int k = 0; k < points; ++k) {
        const auto p = point(seq++);
        sqlite3_reset(ins);
        sqlite3_bind_int64(ins, 1, p.seq);
        const double v[] = {p.t_s,         p.p_m.x,       p.p_m.y,  p.p_raw_m.x, p.p_raw_m.y,
                            p.f_table_n.x, p.f_table_n.y, p.n_in.x, p.n_in.y};
        for (int c = 0; c < 9; ++c) sqlite3_bind_double(ins, c + 2, v[c]);
        sqlite3_bind_blob(ins, 11, p.q_rad.v.data(), static_cast<int>(p.q_rad.n * sizeof(double)),
                          SQLITE_TRANSIENT);
        sqlite3_step(ins);
      }
      exec(db, "COMMIT");
      (full ? full_ms : normal_ms)
          .push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
    }
    sqlite3_finalize(ins);
    sqlite3_close(db);

    // The daemon's Store: batches at NORMAL, each contour's end at FULL.
    const fs::path store_path = dir / "sync-store.db";
    for (const char* s : {"", "-wal", "-shm"}) fs::remove(store_path.string() + s);
    std::vector<double> append_ms, finish_ms;
    {
      contourd::daemon::Store store(store_path.string());
      std::vector<contourd::tracker::ContourPoint> batch;
      for (int c = 0; c < std::max(1, batches / 10); ++c) {
        contourd::daemon::ContourMeta meta;
        meta.name = "bench-" + std::to_string(c);
        meta.joint_count = 4;
        const auto id = store.create_contour(meta);
        for (int b = 0; b < 10; ++b) {
          batch.clear();
          for (int k = 0; k < points; ++k)
            batch.push_back(point(static_cast<std::uint32_t>(b * points + k)));
          const auto t0 = Clock::now();
          store.append_points(id, batch);
          append_ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
        }
        const auto t0 = Clock::now();
        store.finish_contour(id, true, true, 0, "", 1.0);
        finish_ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
      }
    }
    const double n = median_ms(normal_ms), f = median_ms(full_ms);
    if (json) {
      std::printf(
          "{\"dir\": \"%s\", \"batches\": %d, \"points_per_batch\": %d, "
          "\"batch_commit_normal_ms_median\": %.3f, \"batch_commit_full_ms_median\": %.3f, "
          "\"store_append_points_ms_median\": %.3f, \"store_finish_contour_ms_median\": %.3f}\n",
          dir.c_str(), batches, points, n, f, median_ms(append_ms), median_ms(finish_ms));
    } else {
      std::printf(
          "%d batches of %d points in %s: commit median NORMAL %.3f ms, FULL %.3f ms (x%.1f); "
          "Store::append_points %.3f ms, Store::finish_contour (FULL) %.3f ms\n",
          batches, points, dir.c_str(), n, f, n > 0 ? f / n : 0.0, median_ms(append_ms),
          median_ms(finish_ms));
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "contourd-store-sync-bench: %s\n", e.what());
    return 1;
  }
  return 0;
}
