#include "contourd/daemon/tracker_thread.hpp"

#include <fmt/format.h>
#include <pthread.h>
#include <sched.h>
#include <sys/eventfd.h>
#include <sys/mman.h>
#include <time.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <future>
#include <system_error>
#include <utility>

namespace contourd::daemon {
namespace {

using tracker::FaultCode;
using tracker::Phase;

double mono_s() noexcept {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

void sleep_until_s(double t_s) noexcept {
  timespec ts{};
  ts.tv_sec = static_cast<time_t>(t_s);
  ts.tv_nsec = static_cast<long>((t_s - static_cast<double>(ts.tv_sec)) * 1e9);
  if (ts.tv_nsec >= 1000000000L) {
    ts.tv_sec += 1;
    ts.tv_nsec -= 1000000000L;
  }
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
  }
}

// A closed trace's contour ends after the retreat, not at the closure: the lift-off's bias
// measures the drift its points are corrected for before the contour is finished.
bool ends_trace(Phase p) noexcept {
  return p == Phase::kIdle || p == Phase::kDone || p == Phase::kFault;
}

// Store ring slots points leave free, so that an end marker always finds one.
constexpr std::size_t kEndSlots = 4;

template <class... F>
struct Overloaded : F... {
  using F::operator()...;
};
template <class... F>
Overloaded(F...) -> Overloaded<F...>;

}  // namespace

Activity activity_of(Phase p) noexcept {
  switch (p) {
    case Phase::kInitialise:
    case Phase::kApproach:
    case Phase::kAcquire:
    case Phase::kTrace:
    case Phase::kClosed:  // the tick between a trace's closing and its retreat
    case Phase::kRetreat:
      return Activity::kTracing;
    case Phase::kReplay:
      return Activity::kReplaying;
    case Phase::kHoming:
      return Activity::kHoming;
    case Phase::kTouch:
      return Activity::kLocating;
    case Phase::kFault:
      return Activity::kFault;
    case Phase::kIdle:
    case Phase::kDone:
      return Activity::kIdle;
  }
  return Activity::kIdle;
}

TrackerChannel::TrackerChannel() : wake_fd_(::eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC)) {
  if (wake_fd_ < 0)
    throw std::system_error(errno, std::generic_category(), "tracker link: eventfd");
}

TrackerChannel::~TrackerChannel() { ::close(wake_fd_); }

void TrackerChannel::put_reply(CommandReply&& r) noexcept {
  // Cannot be full: the I/O end keeps at most kSlots commands outstanding.
  (void)replies_.try_push(std::move(r));
  queued_ = true;
}

bool TrackerChannel::put_event(const TrackerEvent& e) noexcept {
  if (!events_.try_push(e)) return false;
  queued_ = true;
  return true;
}

void TrackerChannel::put_touch_end(const TouchEnd& t) noexcept {
  (void)touch_ends_.try_push(t);
  queued_ = true;
}

void TrackerChannel::wake_io() noexcept {
  if (!queued_) return;
  queued_ = false;
  (void)::eventfd_write(wake_fd_, 1);  // non-blocking; a full counter is still readable
}

TrackerThread::TrackerThread(drivers::Backend& backend, const tracker::Kinematics& arm,
                             std::unique_ptr<tracker::Tracker> initial,
                             rt::SpscRing<StoreRecord>& store_ring, Options options)
    : backend_(backend),
      arm_(arm),
      tracker_(std::move(initial)),
      store_ring_(store_ring),
      options_(options) {
  snap_.mode = tracker_->params().mode;
}

TrackerThread::~TrackerThread() { stop(); }

std::vector<std::string> TrackerThread::start() {
  std::promise<void> ready;
  auto done = ready.get_future();
  thread_ = std::thread([this, &ready] {
    // Real-time set-up (may allocate and fail; before the loop).
    if (options_.realtime) {
      sched_param sp{};
      sp.sched_priority = options_.rt_priority;
      const int r = pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp);
      if (r != 0)
        setup_warnings_.push_back(
            fmt::format("tracker thread: SCHED_FIFO priority {} not permitted ({}); running with "
                        "normal scheduling",
                        options_.rt_priority, std::strerror(r)));
      if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0)
        setup_warnings_.push_back(fmt::format(
            "tracker thread: mlockall failed ({}); memory may page", std::strerror(errno)));
    } else {
      setup_warnings_.push_back(
          "tracker thread: real-time scheduling disabled by tracker.realtime = false");
    }
    try {
      backend_.prepare_thread();
    } catch (const std::exception& e) {
      setup_warnings_.push_back(fmt::format("tracker thread: backend set-up: {}", e.what()));
    }
    pthread_setname_np(pthread_self(), "contourd-rt");
    ready.set_value();
    run();
  });
  done.wait();
  return setup_warnings_;
}

void TrackerThread::stop() {
  stop_.store(true, std::memory_order_release);
  if (thread_.joinable()) thread_.join();
}

void TrackerThread::reply(std::uint64_t id, bool ok, const char* msg, Disposal disposal) noexcept {
  CommandReply r;
  r.id = id;
  r.ok = ok;
  r.disposal = std::move(disposal);
  r.message = msg;
  channel_.put_reply(std::move(r));
  ++snap_.commands_done;
}

void TrackerThread::start_trace(std::uint64_t id, command::StartTrace& c) noexcept {
  const Phase phase = tracker_->phase();
  Disposal refused;
  refused.tracker = std::move(c.fresh);
  if (!(phase == Phase::kIdle || phase == Phase::kDone || phase == Phase::kClosed) ||
      contour_id_ != 0 || end_held_) {
    reply(id, false, "busy: the tracker is not idle", std::move(refused));
    return;
  }
  if (!refused.tracker || !refused.tracker->start(c.request)) {
    reply(id, false, "the tracker refused to start", std::move(refused));
    return;
  }
  Disposal old;
  old.tracker = std::exchange(tracker_, std::move(refused.tracker));
  contour_id_ = c.contour_id;
  motion_ = Activity::kTracing;
  shutdown_abort_ = false;
  client_abort_ = false;
  store_abort_ = false;
  lease_lost_abort_ = false;
  trace_seen_active_ = false;
  closed_time_s_ = -1.0;
  snap_.contour_id = c.contour_id;
  snap_.points = 0;
  snap_.mode = tracker_->params().mode;
  snap_.fault_note = {};
  reply(id, true, "trace started", std::move(old));
}

void TrackerThread::start_replay(std::uint64_t id, command::StartReplay& c) noexcept {
  Disposal d;
  if (c.contour_id != 0 && (contour_id_ != 0 || end_held_)) {
    d.plan = std::move(c.plan);
    reply(id, false, "busy: the tracker is not idle", std::move(d));
    return;
  }
  if (!c.plan || !tracker_->start_replay(c.plan.get())) {
    d.plan = std::move(c.plan);
    reply(id, false, "busy: the tracker is not idle", std::move(d));
    return;
  }
  // The tracker was idle, so the previous plan is no longer in use.
  d.plan = std::exchange(plan_, std::move(c.plan));
  motion_ = Activity::kReplaying;
  if (c.contour_id != 0) {  // a contact replay records as a trace does
    contour_id_ = c.contour_id;
    shutdown_abort_ = false;
    client_abort_ = false;
    store_abort_ = false;
    lease_lost_abort_ = false;
    trace_seen_active_ = false;
    closed_time_s_ = -1.0;
    snap_.contour_id = c.contour_id;
    snap_.points = 0;
    snap_.fault_note = {};
  }
  reply(id, true, "replay started", std::move(d));
}

void TrackerThread::start_touch(std::uint64_t id, const command::Touch& c) noexcept {
  if (contour_id_ != 0 || end_held_ || touch_id_ != 0) {
    reply(id, false, "busy: the tracker is not idle");
    return;
  }
  if (const char* issue = tracker::touch_request_issue(c.request)) {
    reply(id, false, issue);
    return;
  }
  if (!tracker_->start_touch(c.request)) {
    reply(id, false, "busy: the tracker is not idle");
    return;
  }
  touch_id_ = id;
  touch_fault_ = {};
  motion_ = Activity::kLocating;
  reply(id, true, "touch started");
}

void TrackerThread::take_pending_arm() noexcept {
  if (pending_arm_ != nullptr && touch_id_ == 0 && tracker_->set_arm(*pending_arm_)) {
    arm_in_use_ = pending_arm_;
    pending_arm_ = nullptr;
  }
}

bool TrackerThread::watch_touch(const tracker::TrackerOutput& out, TouchEnd& t) noexcept {
  if (touch_id_ == 0) return false;
  if (out.transition && out.fault != FaultCode::kNone &&
      touch_fault_.code == tracker::TransitionCode::kNone)
    touch_fault_ = out.event;
  if (out.transition && out.event.code == tracker::TransitionCode::kAbort) touch_fault_ = out.event;
  const bool ended = out.touch_done || out.phase == Phase::kDone || out.phase == Phase::kFault ||
                     out.phase == Phase::kIdle;
  if (!ended) return false;
  t = {};
  t.id = touch_id_;
  t.completed = out.touch_done;
  if (out.touch_done) {
    t.result = out.touch;
    t.event = out.event;
  } else {
    t.fault = out.fault;
    t.event = touch_fault_;
  }
  touch_id_ = 0;
  return true;
}

void TrackerThread::handle_command(TrackerCommand& c) noexcept {
  const Phase phase = tracker_->phase();
  const std::uint64_t id = c.id;
  std::visit(Overloaded{
                 [&](command::StartTrace& m) { start_trace(id, m); },
                 [&](command::StartReplay& m) { start_replay(id, m); },
                 [&](command::Touch& m) { start_touch(id, m); },
                 [&](command::Home&) {
                   if (tracker_->home()) {
                     motion_ = Activity::kHoming;
                     reply(id, true, "homing");
                   } else {
                     reply(id, false, "busy: the tracker is not idle");
                   }
                 },
                 [&](command::Abort&) {
                   if (contour_id_ != 0) client_abort_ = true;
                   tracker_->abort();
                   reply(id, true,
                         activity_of(phase) == Activity::kIdle ? "nothing to abort"
                                                               : "aborting: retreating");
                 },
                 [&](command::Shutdown&) {
                   if (contour_id_ != 0) shutdown_abort_ = true;
                   tracker_->abort();
                   reply(id, true, "stopping: retreating");
                 },
                 [&](command::StoreFault& m) {
                   if (contour_id_ == 0 || contour_id_ != m.contour_id) {
                     reply(id, false, "not recording into that contour");
                     return;
                   }
                   store_abort_ = true;
                   tracker_->abort();
                   reply(id, true, "the store cannot write: retreating");
                 },
                 [&](command::LeaseLost&) {
                   if (contour_id_ != 0) lease_lost_abort_ = true;
                   tracker_->abort();
                   reply(id, true, "lease holder gone: retreating");
                 },
                 [&](command::EStop&) {
                   tracker_->estop();
                   reply(id, true, "emergency stop: holding position");
                 },
                 [&](command::SetArm& m) {
                   if (m.arm == nullptr || m.arm->joint_count() != arm_.joint_count()) {
                     reply(id, false, "the model has another number of joints than the arm");
                     return;
                   }
                   pending_arm_ = m.arm;
                   take_pending_arm();
                   reply(id, true,
                         pending_arm_ == nullptr ? "model in use"
                                                 : "model taken: in use once the arm is idle");
                 },
                 [&](command::ResetFault&) {
                   if (tracker_->reset_fault())
                     reply(id, true, "fault reset");
                   else
                     reply(id, false, "not in fault (or the arm is not backed off yet)");
                 },
             },
             c.body);
}

void TrackerThread::end_contour(const tracker::TrackerOutput& out) noexcept {
  StoreRecord& r = end_;
  r = StoreRecord{};
  r.kind = StoreRecord::Kind::kEnd;
  r.contour_id = contour_id_;
  r.closed = out.closed;
  // A closed trace lasted until it closed (the retreat after it is not tracing).
  r.duration_s = out.closed && closed_time_s_ >= 0.0 ? closed_time_s_ : out.trace_time_s;
  if (out.fault != FaultCode::kNone) {
    r.fault = static_cast<int>(out.fault);
    // The cause, as the status gives it (set above when the fault began).
    r.note = out.fault == snap_.fault && snap_.fault_note.kind == TrackerNote::Kind::kTransition
                 ? snap_.fault_note
                 : TrackerNote::of(out.event);
  } else if (store_abort_) {
    r.fault = static_cast<int>(StoredFault::kStore);
    r.note = TrackerNote::of(TrackerNote::Kind::kStoreFault);
  } else if (shutdown_abort_) {
    r.fault = static_cast<int>(StoredFault::kShutdown);
    r.note = TrackerNote::of(TrackerNote::Kind::kShutdown);
  } else if (lease_lost_abort_) {
    r.fault = static_cast<int>(StoredFault::kLeaseLost);
    r.note = TrackerNote::of(TrackerNote::Kind::kLeaseLost);
  } else if (client_abort_ && !out.closed) {
    r.note = TrackerNote::of(TrackerNote::Kind::kClientAbort);
  }
  r.complete = out.closed && r.fault == 0;
  // The drift the lift-off measured: the store thread takes it out of the points.
  if (out.liftoff_bias_measured) {
    r.drift = {out.liftoff_drift_n, out.bias_t_s, out.liftoff_bias_t_s};
    r.drift_kin = arm_in_use_ != nullptr ? arm_in_use_ : &arm_;
  }
  snap_.fault_note = r.note;
  // Points leave kEndSlots free, so this normally goes at once; if not, it is held (and no
  // point overtakes it) until the store thread has made room.
  end_held_ = true;
  ++ends_sent_;
  (void)flush_end();
  contour_id_ = 0;
}

bool TrackerThread::flush_end() noexcept {
  if (end_held_ && store_ring_.try_push(end_)) end_held_ = false;
  return !end_held_;
}

void TrackerThread::publish(const tracker::TrackerOutput& out) noexcept {
  snap_.phase = out.phase;
  snap_.fault = out.fault;
  snap_.activity = activity_of(out.phase);
  // A retreat belongs to whatever motion it ends (a replay also retreats when done), and so does
  // the closing tick before it: the contour may already be ended there, the motion is not.
  if (out.phase == tracker::Phase::kRetreat || out.phase == tracker::Phase::kClosed)
    snap_.activity = motion_;
  if (contour_id_ != 0 && snap_.activity == Activity::kIdle) snap_.activity = motion_;
  snap_.f_corrected_n = out.f_corrected_n;
  snap_.tip_m = out.tip_m;
  snap_.points = contour_id_ != 0 || out.points > 0 ? out.points : snap_.points;
  snap_.path_length_m = out.path_length_m;
  snap_.distance_to_start_m = out.distance_to_start_m;
  snap_.trace_time_s = out.trace_time_s;
  snap_.friction_mu = out.friction_mu;
  snap_.replay_progress = out.replay_progress;
  snap_.closed = out.closed;
  ++snap_.seq;
  status_.publish(snap_);
}

void TrackerThread::run() noexcept {
  drivers::Arm& arm = backend_.arm();
  drivers::ForceSensor& sensor = backend_.force_sensor();
  const bool lockstep = backend_.lockstep();
  const double period_s = options_.period_s;
  const bool max_speed = lockstep && options_.sim_speed <= 0.0;
  const double wall_period_s =
      lockstep && options_.sim_speed > 0.0 ? period_s / options_.sim_speed : period_s;

  drivers::JointState js;
  drivers::ForceReading fr;
  drivers::JointCommand cmd;
  tracker::TrackerInput in;
  tracker::TrackerOutput out;

  // Hold the measured position until the tracker commands something.
  const bool have_q = arm.read(js);
  cmd = {js.position_rad, js.count};
  bool cmd_valid = have_q && js.ok;

  double next_wake_s = mono_s();
  std::uint64_t cycle = 0;
  TrackerCommand c;
  while (!stop_.load(std::memory_order_acquire)) {
    const double t0 = mono_s();
    // Full-speed lock-step has no schedule to be late for, except after an idle wait.
    const bool started_late = cycle > 0 && t0 - next_wake_s > wall_period_s;
    if (cycle > 0 && (started_late || !max_speed)) {
      const double late_us = (t0 - next_wake_s) * 1e6;
      if (late_us > snap_.jitter_max_us) snap_.jitter_max_us = late_us;
    }

    for (int k = 0; k < 4 && channel_.take_command(c); ++k) handle_command(c);
    take_pending_arm();
    const bool end_stored = flush_end();

    // Lock-step at full speed must not outrun the store thread: hold the world still instead.
    const bool store_backlog = lockstep && store_ring_.size_approx() + 64 > store_ring_.capacity();
    bool has_event = false, touch_ended = false;
    TrackerEvent e;
    TouchEnd touch_end;
    if (!store_backlog) {
      if (lockstep) {
        if (cmd_valid) (void)arm.write(cmd);
        backend_.advance(period_s);
      }
      const bool arm_read = arm.read(js);
      (void)sensor.read(fr);
      in.t_s = drivers::to_seconds(backend_.clock().now());
      in.q_rad = {js.position_rad, js.count};
      in.force.f_n = {fr.fx_n, fr.fy_n};
      in.force.t_s = fr.t_s;
      in.force.seq = fr.seq;
      in.force.valid = fr.ok;
      // As for the arm: a driver in fault (link lost) is stale at once, not after its last
      // reading has been walked on for sensor_stale_s.
      in.force.device_ok = sensor.state() != drivers::DeviceState::kFault;
      in.arm_ok = arm_read && js.ok && arm.state() != drivers::DeviceState::kFault;
      tracker_->step(in, out);
      snap_.t_s = in.t_s;
      snap_.q_rad = {js.position_rad, js.count};

      if (out.command_valid) {
        cmd = {out.q_cmd_rad.v, out.q_cmd_rad.n};
        cmd_valid = true;
      }
      if (!lockstep && cmd_valid) (void)arm.write(cmd);

      if (out.point_recorded && contour_id_ != 0) {
        StoreRecord r;
        r.kind = StoreRecord::Kind::kPoint;
        r.contour_id = contour_id_;
        r.point = out.point;
        const bool room =
            end_stored && store_ring_.size_approx() + kEndSlots < store_ring_.capacity();
        if (!room || !store_ring_.try_push(std::move(r))) ++snap_.dropped_points;
      }
      has_event = out.transition || out.phase != last_phase_;
      if (has_event) {
        e.t_s = in.t_s;
        e.phase = out.phase;
        e.fault = out.fault;
        e.contour_id = contour_id_ != 0 ? contour_id_ : snap_.contour_id;
        e.event = out.event;
        snap_.event = out.event;
        // The fault's cause ("|F| = 40 N during trace"), not the back-off's end that follows
        // with the same code ("backed off and at the safe height"): that is the message.
        if (out.fault != FaultCode::kNone && out.fault != snap_.fault)
          snap_.fault_note = TrackerNote::of(out.event);
        last_phase_ = out.phase;
      }
      touch_ended = watch_touch(out, touch_end);
      if (contour_id_ != 0) {
        if (out.phase == Phase::kClosed && closed_time_s_ < 0.0) closed_time_s_ = out.trace_time_s;
        if (!ends_trace(out.phase))
          trace_seen_active_ = true;
        else if (trace_seen_active_ || out.phase == Phase::kFault)
          end_contour(out);
      }
      // After the end marker, so that the event can say which end it waits for.
      if (has_event) e.store_ends = ends_sent_;
    }

    const double t1 = mono_s();
    hist_.add((t1 - t0) * 1e6);
    ++snap_.cycles;
    // One overrun per cycle that missed its slot, by starting late or by running long.
    if (started_late || ((t1 - t0) > wall_period_s && !max_speed)) ++snap_.overruns;
    if ((cycle & 255U) == 0) {
      snap_.cycle_p50_us = hist_.quantile_us(0.50);
      snap_.cycle_p99_us = hist_.quantile_us(0.99);
    }
    snap_.cycle_max_us = hist_.max_us();
    publish(out);
    // After the status: whoever takes this cycle's event or touch end reads a status at least as
    // new, so a request it makes next (StartTrace after a touch) is not refused on a stale phase.
    if (has_event && !channel_.put_event(e)) ++snap_.dropped_events;
    if (touch_ended) channel_.put_touch_end(touch_end);
    channel_.wake_io();
    heartbeat_.fetch_add(1, std::memory_order_acq_rel);
    ++cycle;

    // Pacing. Full-speed lock-step runs flat out while something moves; idle, it keeps real
    // time so an idle simulated daemon does not burn a core.
    const bool busy = snap_.activity != Activity::kIdle && snap_.activity != Activity::kFault;
    if (max_speed && busy && !store_backlog) {
      next_wake_s = mono_s();
      continue;
    }
    next_wake_s += store_backlog ? 0.001 : (max_speed ? period_s : wall_period_s);
    const double now = mono_s();
    // Behind after a stall: a hardware loop starts afresh (a burst of catch-up ticks would only
    // resend the same set-point to drives that take one a period); lock-step keeps the
    // simulated time up with the wall unless far behind (suspend).
    if (next_wake_s < now - (lockstep ? 0.1 : 2.0 * wall_period_s)) next_wake_s = now;
    sleep_until_s(next_wake_s);
  }
  if (contour_id_ != 0) {
    shutdown_abort_ = true;
    out.fault = FaultCode::kNone;
    end_contour(out);
  }
  // Stopping, off the loop: the store thread still drains (it stops after this thread), so a
  // held end marker gets a slot within a few milliseconds.
  for (int i = 0; i < 1000 && !flush_end(); ++i) sleep_until_s(mono_s() + 0.001);
  channel_.wake_io();
  snap_.activity = activity_of(out.phase);
  status_.publish(snap_);
}

}  // namespace contourd::daemon
