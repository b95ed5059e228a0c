// The force drift of a trace, taken out of its points in the store: Store::correct_drift against
// the contract of a recorded point (FK(q) + C(q) F_probe + r n, the normal along the force), and
// a trace on the lock-step simulated cell whose force table drifts linearly (the cell's own
// bias_drift), stored through the tracker thread and the store thread as contourd runs them: it
// ends with the drift recorded and its points as near the part's outline (the simulator's truth)
// as those of the same trace without drift.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "contourd/daemon/store.hpp"
#include "contourd/daemon/tracker_thread.hpp"
#include "contourd/part/part.hpp"
#include "contourd/rt/spsc_ring.hpp"
#include "contourd/sim/sim.hpp"
#include "contourd/tracker/kinematics.hpp"
#include "contourd/tracker/tracker.hpp"

namespace contourd::daemon {
namespace {

namespace fs = std::filesystem;
using tracker::ContourPoint;
using tracker::Vec2;

fs::path fresh_dir(const std::string& name) {
  const fs::path d =
      fs::temp_directory_path() / ("contourd-drift-" + name + "-" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

/// A point as the tracker records it: tip centre FK(q) - C(q) F_table, plus r along the force.
ContourPoint recorded(const tracker::Kinematics& kin, const tracker::JointVector& q, Vec2 f_n,
                      std::uint32_t seq, double t_s) {
  ContourPoint p;
  p.seq = seq;
  p.t_s = t_s;
  p.q_rad = q;
  p.f_table_n = f_n;
  p.n_in = f_n.normalized();
  const Vec2 fk = kin.tip_position(q).xy();
  const double r = kin.spec().tip_radius_m;
  p.p_raw_m = fk + p.n_in * r;
  p.p_m = fk + kin.compliance_xy(q) * (-f_n) + p.n_in * r;
  return p;
}

TEST(StoreDrift, CorrectsEachPointForTheDriftAtItsTime) {
  const tracker::Kinematics kin(tracker::default_arm());
  const auto dir = fresh_dir("unit");
  Store s((dir / "c.db").string());
  ContourMeta m;
  m.name = "drifting";
  m.joint_count = static_cast<std::uint32_t>(kin.joint_count());
  const auto id = s.create_contour(m);
  // Points at several poses; the force each records carries the bias drift at its time.
  const ForceDrift d{{0.30, -0.12}, 1.0, 11.0};
  std::vector<ContourPoint> truth, stored;
  const tracker::JointVector home = kin.spec().home_rad;
  for (std::uint32_t i = 0; i <= 10; ++i) {
    tracker::JointVector q = home;
    q.v[0] += 0.05 * i;
    q.v[1] -= 0.02 * i;
    const double t_s = 0.5 + 1.1 * i;  // from before t0 to after t1
    const Vec2 f_true = Vec2{2.0, 0.0}.rotated(0.4 * i);
    const double share = std::clamp((t_s - d.t0_s) / (d.t1_s - d.t0_s), 0.0, 1.0);
    truth.push_back(recorded(kin, q, f_true, i, t_s));
    stored.push_back(recorded(kin, q, f_true + d.drift_n * share, i, t_s));
  }
  s.append_points(id, stored);
  s.correct_drift(id, d, kin);
  s.finish_contour(id, false, false, 0, "", 12.0);
  const auto got = s.points(id, 0, 100);
  ASSERT_EQ(got.size(), truth.size());
  double moved_max_m = 0.0;
  for (std::size_t i = 0; i < got.size(); ++i) {
    EXPECT_NEAR(got[i].f_table_n.x, truth[i].f_table_n.x, 1e-12) << i;
    EXPECT_NEAR(got[i].f_table_n.y, truth[i].f_table_n.y, 1e-12) << i;
    EXPECT_LT((got[i].p_m - truth[i].p_m).norm(), 1e-9) << i;
    EXPECT_LT((got[i].p_raw_m - truth[i].p_raw_m).norm(), 1e-9) << i;
    EXPECT_LT((got[i].n_in - truth[i].n_in).norm(), 1e-9) << i;
    EXPECT_EQ(got[i].q_rad.n, truth[i].q_rad.n);
    moved_max_m = std::max(moved_max_m, (got[i].p_m - stored[i].p_m).norm());
  }
  EXPECT_GT(moved_max_m, 5e-5);  // the drift mattered: C(q) 0.3 N is about 0.1 mm
  const auto meta = s.get(id);
  ASSERT_TRUE(meta);
  EXPECT_DOUBLE_EQ(meta->force_drift_n.x, 0.30);
  EXPECT_DOUBLE_EQ(meta->force_drift_n.y, -0.12);
  fs::remove_all(dir);
}

/// Signed distance of `p` from a closed polygon (+ outside).
double distance_to_outline_m(const std::vector<Vec2>& o, Vec2 p) {
  double best = 1e9;
  bool inside = false;
  for (std::size_t i = 0, j = o.size() - 1; i < o.size(); j = i++) {
    const Vec2 a = o[j], b = o[i], ab = b - a;
    const double s = std::clamp((p - a).dot(ab) / ab.dot(ab), 0.0, 1.0);
    best = std::min(best, (a + ab * s - p).norm());
    if ((a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x) {
      inside = !inside;
    }
  }
  return inside ? -best : best;
}

struct Trace {
  ContourMeta meta;
  std::vector<ContourPoint> points;
  double rms_m = 0.0;  ///< of the stored (corrected) points from the outline
};

double rms_of(const std::vector<Vec2>& outline, const std::vector<ContourPoint>& pts) {
  double sum = 0.0;
  for (const auto& p : pts) sum += std::pow(distance_to_outline_m(outline, p.p_m), 2);
  return std::sqrt(sum / static_cast<double>(std::max<std::size_t>(1, pts.size())));
}

/// One trace of square-60 from the left on the lock-step simulated cell, its force table
/// drifting by `drift_n_per_s`, stored through the tracker and store threads.
Trace trace_with_drift(Vec2 drift_n_per_s, const std::string& tag) {
  Trace out;
  sim::SimOptions o;
  o.part = sim::load_part(std::string(CONTOURD_PARTS_DIR) + "/square-60.json");
  o.arm = tracker::default_arm();
  o.cell.force.bias_drift_n_per_s = {drift_n_per_s.x, drift_n_per_s.y, 0.0};
  auto backend = sim::make_sim_backend(o);
  for (drivers::Device* dv : {static_cast<drivers::Device*>(&backend->arm()),
                              static_cast<drivers::Device*>(&backend->force_sensor())}) {
    EXPECT_FALSE(dv->configure());
    EXPECT_FALSE(dv->activate());
  }
  const tracker::Kinematics kin(tracker::default_arm());
  const auto dir = fresh_dir(tag);
  Store store((dir / "c.db").string());
  rt::SpscRing<StoreRecord> ring{16384};
  StoreWriter writer(store, ring, 64, 0.02);
  TrackerThread::Options opt;
  opt.realtime = false;
  opt.sim_speed = 0.0;
  TrackerThread tt(*backend, kin, std::make_unique<tracker::Tracker>(kin, tracker::TrackerParams{}),
                   ring, opt);
  ContourMeta m;
  m.name = tag;
  m.joint_count = static_cast<std::uint32_t>(kin.joint_count());
  const auto id = store.create_contour(m);
  TrackerCommand c;
  c.id = 1;
  command::StartTrace st;
  st.fresh = std::make_unique<tracker::Tracker>(kin, tracker::TrackerParams{});
  st.request.start_m = {-0.110, 0.0};
  st.request.heading_rad = 0.0;
  st.contour_id = id;
  c.body = std::move(st);
  // Queued before the thread starts, so the trace begins on the lock-step cell's first cycle:
  // started later, it would begin at a simulated time that depends on the machine's load, and
  // the drifting and the still trace would not be the same trace but for the drift.
  EXPECT_TRUE(tt.send(std::move(c)));
  (void)tt.start();
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(300);
  TrackerEvent e;
  CommandReply r;
  while (writer.ended() < 1 && std::chrono::steady_clock::now() < end) {
    while (tt.poll_event(e)) {
    }
    while (tt.poll_reply(r)) r.disposal = {};
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  tt.stop();
  writer.stop();
  EXPECT_EQ(writer.ended(), 1u) << "the trace did not end";
  EXPECT_EQ(writer.last_error(), "");
  out.meta = store.get(id).value_or(ContourMeta{});
  out.points = store.points(id, 0, 100000);
  const auto& outline = o.part.outline_m;
  out.rms_m = rms_of(outline, out.points);
  fs::remove_all(dir);
  return out;
}

TEST(StoreDrift, ATraceOnADriftingCellIsStoredWithItsDriftAndCorrectedPoints) {
  // 0.06 N/s along x, -0.03 N/s along y (3.6 and -1.8 N/min): a warming sensor, much worse than
  // a settled one, so the drift in contact is several tenths of a newton (the approach's is
  // followed by the bias in free space: the drift recorded starts at the contact).
  const Vec2 rate{0.06, -0.03};
  const Trace drifting = trace_with_drift(rate, "on");
  const Trace still = trace_with_drift({}, "off");
  ASSERT_TRUE(drifting.meta.closed);
  ASSERT_TRUE(still.meta.closed);
  ASSERT_GT(drifting.points.size(), 20u);
  // The drift recorded: the rate over the span from the bias to the lift-off, which lies
  // between the span of the points and the whole trace.
  const double points_s = drifting.points.back().t_s - drifting.points.front().t_s;
  const Vec2 d = drifting.meta.force_drift_n;
  std::printf("drift (%.4f, %.4f) N; rate x points span (%.4f, %.4f), x duration (%.4f, %.4f)\n",
              d.x, d.y, rate.x * points_s, rate.y * points_s, rate.x * drifting.meta.duration_s,
              rate.y * drifting.meta.duration_s);
  EXPECT_GT(d.x, rate.x * points_s - 0.02);
  EXPECT_LT(d.x, rate.x * drifting.meta.duration_s + 0.02);
  EXPECT_LT(d.y, rate.y * points_s + 0.02);
  EXPECT_GT(d.y, rate.y * drifting.meta.duration_s - 0.02);
  EXPECT_LT(still.meta.force_drift_n.norm(), 0.02);
  // Put the drift back into the stored points to see what it did (over the points' span, near
  // enough the one it was taken out over).
  const tracker::Kinematics kin(tracker::default_arm());
  const double t0 = drifting.points.front().t_s, t1 = drifting.points.back().t_s;
  std::vector<ContourPoint> uncorrected;
  for (const auto& p : drifting.points) {
    const double share = std::clamp((p.t_s - t0) / (t1 - t0), 0.0, 1.0);
    uncorrected.push_back(drift_corrected(p, d * (-share), kin));
  }
  const auto outline =
      sim::load_part(std::string(CONTOURD_PARTS_DIR) + "/square-60.json").outline_m;
  const double raw_rms_m = rms_of(outline, uncorrected);
  std::printf("RMS from the outline: corrected %.4f mm, uncorrected %.4f mm, no drift %.4f mm\n",
              drifting.rms_m * 1e3, raw_rms_m * 1e3, still.rms_m * 1e3);
  EXPECT_LT(drifting.rms_m, raw_rms_m);
  EXPECT_LT(drifting.rms_m, still.rms_m + 0.01e-3);
}

}  // namespace
}  // namespace contourd::daemon
