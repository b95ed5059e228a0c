#pragma once
/// @file
/// The tracker thread: runs contourd::tracker::Tracker at a fixed period against a Backend.
/// Commands arrive through an SPSC queue, replies and events leave through SPSC queues, status
/// through a latest-value mailbox, recorded points through an SPSC ring to the store thread.
/// The loop never allocates, blocks on I/O, takes a lock or logs.

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "contourd/daemon/store.hpp"
#include "contourd/drivers/device.hpp"
#include "contourd/rt/cycle_histogram.hpp"
#include "contourd/rt/seqlock_mailbox.hpp"
#include "contourd/rt/spsc_ring.hpp"
#include "contourd/tracker/tracker.hpp"

namespace contourd::daemon {

enum class Activity : std::uint8_t { kIdle = 1, kTracing, kReplaying, kHoming, kFault };

struct TrackerCommand {
  enum class Kind : std::uint8_t { kStartTrace, kStartReplay, kAbort, kEStop, kResetFault, kHome, kShutdown };
  Kind kind = Kind::kAbort;
  std::uint64_t id = 0;
  /// kStartTrace: a fresh tracker built (with the trace's parameters) by the sender; the thread
  /// swaps it in and hands the old one back in the reply for deletion off the RT thread.
  tracker::Tracker* fresh = nullptr;
  tracker::TraceRequest request;
  std::int64_t contour_id = 0;
  const tracker::ReplayPlan* plan = nullptr;  ///< kStartReplay; must outlive the replay
};

struct CommandReply {
  std::uint64_t id = 0;
  bool ok = false;
  tracker::Tracker* dispose = nullptr;  ///< delete this (off the RT thread)
  char message[160] = {};
};

struct TrackerEvent {
  double t_s = 0.0;
  tracker::Phase phase = tracker::Phase::kIdle;
  tracker::FaultCode fault = tracker::FaultCode::kNone;
  std::int64_t contour_id = 0;
  char message[192] = {};
};

/// What the tracker thread publishes. Plain data.
struct StatusSnapshot {
  std::uint64_t seq = 0;
  double t_s = 0.0;                    ///< tracker (backend) time
  Activity activity = Activity::kIdle;
  tracker::Phase phase = tracker::Phase::kIdle;
  tracker::FaultCode fault = tracker::FaultCode::kNone;
  tracker::Mode mode = tracker::Mode::kContinuous;
  tracker::Vec2 f_corrected_n;
  tracker::Vec3 tip_m;
  tracker::JointVector q_rad;
  std::int64_t contour_id = 0;         ///< current or last
  std::uint32_t points = 0;
  double path_length_m = 0.0;
  double distance_to_start_m = 0.0;
  double trace_time_s = 0.0;
  double friction_mu = 0.0;
  double replay_progress = 0.0;
  bool closed = false;
  char message[192] = {};              ///< last transition message
  char fault_message[192] = {};
  // loop statistics
  std::uint64_t cycles = 0;
  std::uint64_t overruns = 0;
  double cycle_p50_us = 0.0, cycle_p99_us = 0.0, cycle_max_us = 0.0, jitter_max_us = 0.0;
  std::uint64_t commands_done = 0;
  std::uint64_t dropped_points = 0;
  std::uint64_t dropped_events = 0;
};

/// Activity of a phase (tracing covers initialise .. retreat).
Activity activity_of(tracker::Phase p) noexcept;

class TrackerThread {
 public:
  struct Options {
    double period_s = 0.001;
    bool realtime = true;      ///< try SCHED_FIFO + mlockall
    int rt_priority = 80;
    double sim_speed = 1.0;    ///< lock-step pacing: 0 = as fast as possible, else real-time factor
  };

  /// The backend must be active. `arm` and `store_ring` must outlive this object.
  TrackerThread(drivers::Backend& backend, const tracker::Kinematics& arm,
                std::unique_ptr<tracker::Tracker> initial, rt::SpscRing<StoreRecord>& store_ring,
                Options options);
  ~TrackerThread();
  TrackerThread(const TrackerThread&) = delete;
  TrackerThread& operator=(const TrackerThread&) = delete;

  /// Starts the thread; returns set-up warnings (no real-time scheduling, no memory lock).
  std::vector<std::string> start();
  /// Stops and joins. A contour still being recorded is ended (fault shutdown).
  void stop();

  /// Thread: the one sender (I/O thread). False if the queue is full.
  [[nodiscard]] bool send(const TrackerCommand& cmd) noexcept { return commands_.try_push(cmd); }
  [[nodiscard]] bool poll_reply(CommandReply& r) noexcept { return replies_.try_pop(r); }
  [[nodiscard]] bool poll_event(TrackerEvent& e) noexcept { return events_.try_pop(e); }
  [[nodiscard]] StatusSnapshot status() const noexcept { return status_.read(); }
  /// Increments once per cycle; the watchdog pings only while it moves.
  [[nodiscard]] std::uint64_t heartbeat() const noexcept { return heartbeat_.load(std::memory_order_acquire); }
  /// Test hook: the thread sleeps `seconds` at its next cycle (a stalled tracker).
  void debug_stall(double seconds) noexcept { stall_s_.store(seconds, std::memory_order_release); }
  [[nodiscard]] const Options& options() const noexcept { return options_; }

 private:
  void run() noexcept;
  void handle_command(const TrackerCommand& c) noexcept;
  void end_contour(const tracker::TrackerOutput& out) noexcept;
  void reply(std::uint64_t id, bool ok, tracker::Tracker* dispose, const char* msg) noexcept;
  void publish(const tracker::TrackerOutput& out) noexcept;

  drivers::Backend& backend_;
  const tracker::Kinematics& arm_;
  std::unique_ptr<tracker::Tracker> tracker_;
  rt::SpscRing<StoreRecord>& store_ring_;
  Options options_;

  rt::SpscRing<TrackerCommand> commands_{64};
  rt::SpscRing<CommandReply> replies_{64};
  rt::SpscRing<TrackerEvent> events_{1024};
  rt::SeqlockMailbox<StatusSnapshot> status_;
  std::atomic<std::uint64_t> heartbeat_{0};
  std::atomic<bool> stop_{false};
  std::atomic<double> stall_s_{0.0};
  std::thread thread_;

  // Owned by the tracker thread.
  StatusSnapshot snap_;
  rt::CycleHistogram hist_;
  std::int64_t contour_id_ = 0;     ///< contour being recorded, 0 none
  bool shutdown_abort_ = false;
  bool client_abort_ = false;
  tracker::Phase last_phase_ = tracker::Phase::kIdle;
  bool trace_seen_active_ = false;
  Activity motion_ = Activity::kTracing;  ///< what the current or last motion command started
  std::vector<std::string> setup_warnings_;
};

}  // namespace contourd::daemon
