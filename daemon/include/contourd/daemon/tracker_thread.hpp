#pragma once
/// @file
/// The tracker thread: runs contourd::tracker::Tracker at a fixed period against a Backend.
/// Commands arrive and replies and events leave through a TrackerChannel (SPSC queues plus an
/// eventfd that wakes the I/O thread), status through a latest-value mailbox, recorded points
/// through an SPSC ring to the store thread. The loop never allocates, blocks on I/O, takes a
/// lock or logs.

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <thread>
#include <variant>
#include <vector>

#include "contourd/daemon/config.hpp"
#include "contourd/daemon/store.hpp"
#include "contourd/drivers/device.hpp"
#include "contourd/rt/cycle_histogram.hpp"
#include "contourd/rt/seqlock_mailbox.hpp"
#include "contourd/rt/spsc_ring.hpp"
#include "contourd/tracker/replay.hpp"
#include "contourd/tracker/tracker.hpp"

namespace contourd::daemon {

/// What the tracker thread is doing (kLocating: a touch, its back-off included).
enum class Activity : std::uint8_t { kIdle = 1, kTracing, kReplaying, kHoming, kFault, kLocating };

/// What the I/O thread asks the tracker thread to do. Each travels by value; what the tracker
/// thread keeps (a fresh tracker, a replay plan) travels as an owning handle.
namespace command {
/// Swap in `fresh` (built with the trace's parameters off the tracker thread) and start it.
struct StartTrace {
  std::unique_ptr<tracker::Tracker> fresh;
  tracker::TraceRequest request;
  std::int64_t contour_id = 0;
};
/// Start a replay of `plan`; the tracker thread keeps it while it is in use. A contact replay
/// records into `contour_id` (made by the caller) as a trace does; 0: nothing is recorded.
struct StartReplay {
  std::unique_ptr<const tracker::ReplayPlan> plan;
  std::int64_t contour_id = 0;
};
struct Abort {};
struct EStop {};
struct ResetFault {};
struct Home {};
/// Abort for a daemon shutdown (the contour is stored as ended by the shutdown).
struct Shutdown {};
/// Abort because the lease holder vanished past the grace (stored as fault LEASE_LOST).
struct LeaseLost {};
/// Start a guarded touch; its end comes back as a TouchEnd with the command's id.
struct Touch {
  tracker::TouchRequest request;
};
/// Use `arm` for every motion from the next idle moment on (now, if idle). The caller keeps it
/// alive for as long as the thread runs: the thread never frees a model.
struct SetArm {
  const tracker::Kinematics* arm = nullptr;
};
/// The store cannot write contour `contour_id` (disk full ...): abort it, stored as a store
/// fault. Ignored unless that contour is the one recording.
struct StoreFault {
  std::int64_t contour_id = 0;
};
}  // namespace command

using CommandBody =
    std::variant<command::Abort, command::StartTrace, command::StartReplay, command::EStop,
                 command::ResetFault, command::Home, command::Shutdown, command::Touch,
                 command::SetArm, command::StoreFault, command::LeaseLost>;

/// How a touch the tracker thread started ended: sent once, on the tick it ended.
struct TouchEnd {
  std::uint64_t id = 0;         ///< the command::Touch that started it
  bool completed = false;       ///< ended in kDone with a result (found or missed)
  tracker::TouchResult result;  ///< completed only
  tracker::FaultCode fault = tracker::FaultCode::kNone;  ///< not completed: kNone is an abort
  /// Why: the touch's last transition when completed, else the transition that raised the fault
  /// (or the abort).
  tracker::Transition event;
};

struct TrackerCommand {
  std::uint64_t id = 0;
  CommandBody body;
};

/// What the tracker thread hands back for destruction off the real-time thread: the tracker a
/// trace replaced, a plan no longer in use, or what a refused command carried.
struct Disposal {
  std::unique_ptr<tracker::Tracker> tracker;
  std::unique_ptr<const tracker::ReplayPlan> plan;
};

struct CommandReply {
  std::uint64_t id = 0;
  bool ok = false;
  const char* message = "";  ///< static storage: the tracker thread's fixed sentences
  Disposal disposal;
};

struct TrackerEvent {
  double t_s = 0.0;
  tracker::Phase phase = tracker::Phase::kIdle;
  tracker::FaultCode fault = tracker::FaultCode::kNone;
  std::int64_t contour_id = 0;
  tracker::Transition event;  ///< why; kNone if the phase changed without one
  /// Contour ends sent to the store thread up to and including this event's cycle: a client
  /// told of the event reads a finished contour once StoreWriter::ended() reaches it.
  std::uint64_t store_ends = 0;
};

/// What the tracker thread publishes. Plain data.
struct StatusSnapshot {
  std::uint64_t seq = 0;
  double t_s = 0.0;  ///< tracker (backend) time
  Activity activity = Activity::kIdle;
  tracker::Phase phase = tracker::Phase::kIdle;
  tracker::FaultCode fault = tracker::FaultCode::kNone;
  tracker::Mode mode = tracker::Mode::kContinuous;
  tracker::Vec2 f_corrected_n;
  tracker::Vec3 tip_m;
  tracker::JointVector q_rad;
  std::int64_t contour_id = 0;  ///< current or last
  std::uint32_t points = 0;
  double path_length_m = 0.0;
  double distance_to_start_m = 0.0;
  double trace_time_s = 0.0;
  double friction_mu = 0.0;
  double replay_progress = 0.0;
  bool closed = false;
  tracker::Transition event;  ///< the last transition (worded as the status message)
  TrackerNote fault_note;     ///< why the last fault or trace end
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

/// The link between the I/O thread and the tracker thread: commands one way, replies and events
/// the other, each through an SPSC queue, and an eventfd the tracker thread signals when it has
/// queued a reply or an event, so the I/O thread waits on it instead of polling.
/// Every command gets exactly one reply; the I/O end keeps at most kSlots commands outstanding
/// (TrackerLink does), so a reply always finds a free slot.
class TrackerChannel {
 public:
  static constexpr std::size_t kSlots = 64;

  /// @throws std::system_error if no eventfd can be made.
  TrackerChannel();
  ~TrackerChannel();
  TrackerChannel(const TrackerChannel&) = delete;
  TrackerChannel& operator=(const TrackerChannel&) = delete;

  // The I/O end (one thread).
  /// False if the queue is full (`c` is then left as it was).
  [[nodiscard]] bool send(TrackerCommand&& c) noexcept { return commands_.try_push(std::move(c)); }
  [[nodiscard]] bool poll_reply(CommandReply& r) noexcept { return replies_.try_pop(r); }
  [[nodiscard]] bool poll_event(TrackerEvent& e) noexcept { return events_.try_pop(e); }
  [[nodiscard]] bool poll_touch_end(TouchEnd& t) noexcept { return touch_ends_.try_pop(t); }
  /// Readable when the tracker end has queued something since it was last read.
  [[nodiscard]] int wake_fd() const noexcept { return wake_fd_; }

  // The tracker end (the tracker thread). RT-safe.
  [[nodiscard]] bool take_command(TrackerCommand& c) noexcept { return commands_.try_pop(c); }
  void put_reply(CommandReply&& r) noexcept;
  /// False if the event queue is full (the event is lost).
  [[nodiscard]] bool put_event(const TrackerEvent& e) noexcept;
  /// Cannot be full: one touch runs at a time and each ends once.
  void put_touch_end(const TouchEnd& t) noexcept;
  /// Signals the eventfd if a reply or an event was queued since the last call: one
  /// non-blocking write per cycle at most.
  void wake_io() noexcept;

 private:
  rt::SpscRing<TrackerCommand> commands_{kSlots};
  rt::SpscRing<CommandReply> replies_{kSlots};
  rt::SpscRing<TrackerEvent> events_{1024};
  rt::SpscRing<TouchEnd> touch_ends_{8};
  int wake_fd_ = -1;
  bool queued_ = false;  ///< tracker end: something queued since the last wake_io()
};

class TrackerThread {
 public:
  /// The [tracker] loop section, and the pacing of a lock-step backend.
  struct Options : LoopConfig {
    double sim_speed = 1.0;  ///< lock-step pacing: 0 = as fast as possible, else real-time factor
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

  /// The I/O end of the command link.
  [[nodiscard]] TrackerChannel& channel() noexcept { return channel_; }
  /// Shorthands for the channel's I/O end. Thread: the one sender (I/O thread).
  [[nodiscard]] bool send(TrackerCommand&& cmd) noexcept { return channel_.send(std::move(cmd)); }
  [[nodiscard]] bool poll_reply(CommandReply& r) noexcept { return channel_.poll_reply(r); }
  [[nodiscard]] bool poll_event(TrackerEvent& e) noexcept { return channel_.poll_event(e); }
  [[nodiscard]] StatusSnapshot status() const noexcept { return status_.read(); }
  /// Increments once per cycle; the watchdog pings only while it moves.
  [[nodiscard]] std::uint64_t heartbeat() const noexcept {
    return heartbeat_.load(std::memory_order_acquire);
  }
  [[nodiscard]] const Options& options() const noexcept { return options_; }

 private:
  void run() noexcept;
  void handle_command(TrackerCommand& c) noexcept;
  void start_trace(std::uint64_t id, command::StartTrace& c) noexcept;
  void start_replay(std::uint64_t id, command::StartReplay& c) noexcept;
  void start_touch(std::uint64_t id, const command::Touch& c) noexcept;
  /// Hands a model set_arm() sent to the tracker once it is idle.
  void take_pending_arm() noexcept;
  /// Fills `t` with the TouchEnd of a touch in progress once this tick's output ends it, and
  /// says so (run() sends it after the tick's status, as it does the tick's event).
  bool watch_touch(const tracker::TrackerOutput& out, TouchEnd& t) noexcept;
  void end_contour(const tracker::TrackerOutput& out) noexcept;
  /// Pushes a held end marker; true if none is held (any more).
  bool flush_end() noexcept;
  /// `msg` must have static storage: the reply carries the pointer, not a copy.
  void reply(std::uint64_t id, bool ok, const char* msg, Disposal disposal = {}) noexcept;
  void publish(const tracker::TrackerOutput& out) noexcept;

  drivers::Backend& backend_;
  const tracker::Kinematics& arm_;
  std::unique_ptr<tracker::Tracker> tracker_;
  rt::SpscRing<StoreRecord>& store_ring_;
  Options options_;

  TrackerChannel channel_;
  rt::SeqlockMailbox<StatusSnapshot> status_;
  std::atomic<std::uint64_t> heartbeat_{0};
  std::atomic<bool> stop_{false};
  std::thread thread_;

  // Owned by the tracker thread.
  StatusSnapshot snap_;
  rt::CycleHistogram hist_;
  std::int64_t contour_id_ = 0;                       ///< contour being recorded, 0 none
  std::unique_ptr<const tracker::ReplayPlan> plan_;   ///< the replay in use (or last used)
  const tracker::Kinematics* pending_arm_ = nullptr;  ///< sent while moving: taken once idle
  /// The model the tracker computes with since the last set_arm(); null: `arm_`.
  const tracker::Kinematics* arm_in_use_ = nullptr;
  StoreRecord end_;  ///< an end marker the store ring had no room for yet
  bool end_held_ = false;
  std::uint64_t ends_sent_ = 0;  ///< end markers made (TrackerEvent::store_ends)
  bool shutdown_abort_ = false;
  bool client_abort_ = false;
  bool store_abort_ = false;
  bool lease_lost_abort_ = false;
  tracker::Phase last_phase_ = tracker::Phase::kIdle;
  bool trace_seen_active_ = false;
  double closed_time_s_ = -1.0;           ///< trace time when the contour closed, -1 not yet
  Activity motion_ = Activity::kTracing;  ///< what the current or last motion command started
  std::uint64_t touch_id_ = 0;            ///< the command of the touch in progress, 0 none
  tracker::Transition touch_fault_;       ///< the first fault transition of that touch
  std::vector<std::string> setup_warnings_;
};

}  // namespace contourd::daemon
