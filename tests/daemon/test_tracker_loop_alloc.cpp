// The daemon's tracker thread never allocates in its loop: a counting operator new counts every
// allocation made on the thread named "contourd-rt" while the loop runs traces (both modes), a
// replay, homing, an abort, an emergency stop and a fault reset on the lock-step simulated cell,
// exactly as contourd --sim runs them (the simulator steps inside the loop).
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <memory>
#include <thread>
#include <vector>

#include "contourd/daemon/store.hpp"
#include "contourd/daemon/tracker_thread.hpp"
#include "contourd/part/part.hpp"
#include "contourd/rt/spsc_ring.hpp"
#include "contourd/sim/sim.hpp"
#include "contourd/tracker/kinematics.hpp"
#include "contourd/tracker/replay.hpp"
#include "contourd/tracker/tracker.hpp"
#include "limit_malloc.hpp"
#include "sim_cell.hpp"

namespace contourd::daemon {
namespace {

using tracker::Phase;

// Only the tracker thread's allocations count (TrackerThread names its thread so).
constexpr const char* kTrackerThreadName = "contourd-rt";

/// Drains the store ring on a thread of its own (what StoreWriter does, without SQLite), keeping
/// the points of the contour in progress and the end records.
class Drain {
 public:
  explicit Drain(rt::SpscRing<StoreRecord>& ring) : ring_(ring), thread_([this] { run(); }) {}
  ~Drain() {
    stop_ = true;
    thread_.join();
  }
  [[nodiscard]] int ends() const { return ends_.load(); }
  [[nodiscard]] StoreRecord last_end() const {
    std::lock_guard lock(mutex_);
    return last_end_;
  }
  [[nodiscard]] std::vector<tracker::ContourPoint> points() const {
    std::lock_guard lock(mutex_);
    return points_;
  }

 private:
  void run() {
    StoreRecord r;
    while (!stop_) {
      bool any = false;
      while (ring_.try_pop(r)) {
        any = true;
        std::lock_guard lock(mutex_);
        if (r.kind == StoreRecord::Kind::kPoint) {
          if (r.contour_id != current_) points_.clear();
          current_ = r.contour_id;
          points_.push_back(r.point);
        } else {
          last_end_ = r;
          ends_.fetch_add(1);
        }
      }
      if (!any) std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
  }
  rt::SpscRing<StoreRecord>& ring_;
  mutable std::mutex mutex_;
  std::vector<tracker::ContourPoint> points_;
  std::int64_t current_ = 0;
  StoreRecord last_end_;
  std::atomic<int> ends_{0};
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

struct Rig {
  Rig() {
    backend = test::active_sim_cell("square-60.json");
    const TrackerThread::Options opt = test::lockstep_options();
    tt = std::make_unique<TrackerThread>(
        *backend, kin, std::make_unique<tracker::Tracker>(kin, params), ring, opt);
  }
  ~Rig() {
    if (tt) tt->stop();
  }

  /// Sends a command and waits for its reply; what the reply hands back is destroyed here.
  bool command(CommandBody body) {
    TrackerCommand c;
    c.id = ++next_id;
    c.body = std::move(body);
    const std::uint64_t id = c.id;
    if (!tt->send(std::move(c))) return false;
    const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    CommandReply r;
    while (std::chrono::steady_clock::now() < end) {
      while (tt->poll_reply(r)) {
        r.disposal = {};
        if (r.id == id) return r.ok;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
    ADD_FAILURE() << "no reply to command " << id;
    return false;
  }
  bool start_trace(tracker::Mode mode, std::int64_t contour_id) {
    tracker::TrackerParams p = params;
    p.mode = mode;
    command::StartTrace c;
    c.fresh = std::make_unique<tracker::Tracker>(kin, p);
    c.contour_id = contour_id;
    return command(std::move(c));
  }
  bool simple(CommandBody body) { return command(std::move(body)); }
  /// Waits until the status satisfies `pred` (the loop publishes every cycle), draining events.
  template <class Pred>
  bool wait_status(Pred pred, double timeout_s = 60.0) {
    const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
    TrackerEvent e;
    while (std::chrono::steady_clock::now() < end) {
      while (tt->poll_event(e)) {
      }
      if (pred(tt->status())) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
    return false;
  }
  /// Idle in a status published after every command sent so far was handled.
  bool wait_idle() {
    return wait_status([&](const StatusSnapshot& s) {
      return s.commands_done >= next_id && s.activity == Activity::kIdle;
    });
  }
  bool wait_ends(int n, double timeout_s = 60.0) {
    return wait_status([&](const StatusSnapshot&) { return drain.ends() >= n; }, timeout_s);
  }

  tracker::Kinematics kin{tracker::default_arm()};
  tracker::TrackerParams params;
  std::unique_ptr<sim::SimBackend> backend;
  rt::SpscRing<StoreRecord> ring{16384};
  Drain drain{ring};
  std::unique_ptr<TrackerThread> tt;
  std::uint64_t next_id = 0;
};

TEST(TrackerLoop, NeverAllocatesWhileTracingReplayingAndHandlingCommands) {
  Rig rig;
  (void)rig.tt->start();
  test::allocations::count_only_on_threads_named(kTrackerThreadName);
  test::allocations::arm();

  // A continuous trace that closes.
  ASSERT_TRUE(rig.start_trace(tracker::Mode::kContinuous, 1));
  ASSERT_TRUE(rig.wait_ends(1));
  EXPECT_TRUE(rig.drain.last_end().closed) << word(rig.drain.last_end().note);
  const std::vector<tracker::ContourPoint> points = rig.drain.points();
  ASSERT_GT(points.size(), 100U);

  // A replay of it (the plan is built off the loop, as the daemon's I/O thread does).
  test::allocations::disarm();
  command::StartReplay replay;
  replay.plan = std::make_unique<const tracker::ReplayPlan>(
      tracker::plan_replay(points, rig.kin, {}, rig.tt->options().period_s));
  test::allocations::arm();
  ASSERT_TRUE(rig.wait_idle());
  ASSERT_TRUE(rig.command(std::move(replay)));
  ASSERT_TRUE(rig.wait_idle());
  EXPECT_GT(rig.tt->status().replay_progress, 0.99);

  // A stepwise trace aborted by a client mid-way, then homing.
  ASSERT_TRUE(rig.start_trace(tracker::Mode::kStepwise, 2));
  ASSERT_TRUE(rig.wait_status(
      [](const StatusSnapshot& s) { return s.phase == Phase::kTrace && s.points > 20; }));
  ASSERT_TRUE(rig.simple(command::Abort{}));
  ASSERT_TRUE(rig.wait_ends(2));
  ASSERT_TRUE(rig.wait_idle());
  ASSERT_TRUE(rig.simple(command::Home{}));
  ASSERT_TRUE(rig.wait_idle());

  // An emergency stop mid-trace, then the fault reset.
  ASSERT_TRUE(rig.start_trace(tracker::Mode::kContinuous, 3));
  ASSERT_TRUE(rig.wait_status(
      [](const StatusSnapshot& s) { return s.phase == Phase::kTrace && s.points > 20; }));
  ASSERT_TRUE(rig.simple(command::EStop{}));
  ASSERT_TRUE(rig.wait_status([](const StatusSnapshot& s) { return s.phase == Phase::kFault; }));
  ASSERT_TRUE(rig.wait_status(
      [&](const StatusSnapshot&) { return rig.simple(command::ResetFault{}); }, 20.0));

  const std::uint64_t cycles = rig.tt->status().cycles;
  test::allocations::disarm();
  rig.tt->stop();
  EXPECT_GT(cycles, 50000U);  // the loop really ran the traces (simulated ms)
  EXPECT_EQ(test::allocations::counted(), 0) << "the tracker thread allocated in its loop";
}

// The counter sees allocations on the tracker thread (it is not blind): a thread named like it
// that allocates is counted.
TEST(TrackerLoop, TheCounterSeesAnAllocationOnAThreadNamedLikeTheTrackerThread) {
  test::allocations::count_only_on_threads_named(kTrackerThreadName);
  const long before = test::allocations::counted();
  test::allocations::arm();
  std::thread t([] {
    pthread_setname_np(pthread_self(), "contourd-rt");
    std::vector<int>* volatile v = new std::vector<int>(100);  // volatile: not elided
    delete v;
  });
  t.join();
  test::allocations::disarm();
  EXPECT_GE(test::allocations::counted() - before, 1);
  test::allocations::reset(before);
}

}  // namespace
}  // namespace contourd::daemon
