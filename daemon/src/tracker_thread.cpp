#include "contourd/daemon/tracker_thread.hpp"

#include <pthread.h>
#include <sched.h>
#include <sys/mman.h>
#include <time.h>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <fmt/format.h>
#include <future>

namespace contourd::daemon {
namespace {

using tracker::FaultCode;
using tracker::Phase;

void copy_text(char* dst, std::size_t n, const char* src) noexcept {
  std::size_t i = 0;
  for (; src != nullptr && src[i] != '\0' && i + 1 < n; ++i) dst[i] = src[i];
  dst[i] = '\0';
}

double mono_s() noexcept {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

void sleep_until_s(double t_s) noexcept {
  timespec ts{};
  ts.tv_sec = static_cast<time_t>(t_s);
  ts.tv_nsec = static_cast<long>((t_s - static_cast<double>(ts.tv_sec)) * 1e9);
  if (ts.tv_nsec >= 1000000000L) { ts.tv_sec += 1; ts.tv_nsec -= 1000000000L; }
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
  }
}

bool ends_trace(Phase p) noexcept {
  return p == Phase::kIdle || p == Phase::kDone || p == Phase::kClosed || p == Phase::kFault;
}

}  // namespace

Activity activity_of(Phase p) noexcept {
  switch (p) {
    case Phase::kInitialise:
    case Phase::kApproach:
    case Phase::kAcquire:
    case Phase::kTrace:
    case Phase::kRetreat: return Activity::kTracing;
    case Phase::kReplay: return Activity::kReplaying;
    case Phase::kHoming: return Activity::kHoming;
    case Phase::kFault: return Activity::kFault;
    case Phase::kIdle:
    case Phase::kClosed:
    case Phase::kDone: return Activity::kIdle;
  }
  return Activity::kIdle;
}

TrackerThread::TrackerThread(drivers::Backend& backend, const tracker::Kinematics& arm,
                             std::unique_ptr<tracker::Tracker> initial, rt::SpscRing<StoreRecord>& store_ring,
                             Options options)
    : backend_(backend), arm_(arm), tracker_(std::move(initial)), store_ring_(store_ring), options_(options) {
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
        setup_warnings_.push_back(fmt::format(
            "tracker thread: SCHED_FIFO priority {} not permitted ({}); running with normal scheduling",
            options_.rt_priority, std::strerror(r)));
      if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0)
        setup_warnings_.push_back(fmt::format("tracker thread: mlockall failed ({}); memory may page",
                                              std::strerror(errno)));
    } else {
      setup_warnings_.push_back("tracker thread: real-time scheduling disabled by tracker.realtime = false");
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

void TrackerThread::reply(std::uint64_t id, bool ok, tracker::Tracker* dispose, const char* msg) noexcept {
  CommandReply r;
  r.id = id;
  r.ok = ok;
  r.dispose = dispose;
  copy_text(r.message, sizeof r.message, msg);
  // The sender never has more than the queue's capacity outstanding; a full queue would lose a
  // reply and the I/O thread times the command out.
  (void)replies_.try_push(r);
  ++snap_.commands_done;
}

void TrackerThread::handle_command(const TrackerCommand& c) noexcept {
  using K = TrackerCommand::Kind;
  const Phase phase = tracker_->phase();
  switch (c.kind) {
    case K::kStartTrace: {
      if (!(phase == Phase::kIdle || phase == Phase::kDone || phase == Phase::kClosed) || contour_id_ != 0) {
        reply(c.id, false, c.fresh, "busy: the tracker is not idle");
        return;
      }
      if (!c.fresh->start(c.request)) {
        reply(c.id, false, c.fresh, "the tracker refused to start");
        return;
      }
      tracker::Tracker* old = tracker_.release();
      tracker_.reset(c.fresh);
      contour_id_ = c.contour_id;
      motion_ = Activity::kTracing;
      shutdown_abort_ = false;
      client_abort_ = false;
      trace_seen_active_ = false;
      snap_.contour_id = c.contour_id;
      snap_.points = 0;
      snap_.mode = tracker_->params().mode;
      snap_.fault_message[0] = '\0';
      reply(c.id, true, old, "trace started");
      return;
    }
    case K::kStartReplay:
      if (tracker_->start_replay(c.plan)) {
        motion_ = Activity::kReplaying;
        reply(c.id, true, nullptr, "replay started");
      }
      else reply(c.id, false, nullptr, "busy: the tracker is not idle");
      return;
    case K::kHome:
      if (tracker_->home()) {
        motion_ = Activity::kHoming;
        reply(c.id, true, nullptr, "homing");
      }
      else reply(c.id, false, nullptr, "busy: the tracker is not idle");
      return;
    case K::kAbort:
      if (contour_id_ != 0) client_abort_ = true;
      tracker_->abort();
      reply(c.id, true, nullptr, activity_of(phase) == Activity::kIdle ? "nothing to abort" : "aborting: retreating");
      return;
    case K::kShutdown:
      if (contour_id_ != 0) shutdown_abort_ = true;
      tracker_->abort();
      reply(c.id, true, nullptr, "stopping: retreating");
      return;
    case K::kEStop:
      tracker_->estop();
      reply(c.id, true, nullptr, "emergency stop: holding position");
      return;
    case K::kResetFault:
      if (tracker_->reset_fault()) reply(c.id, true, nullptr, "fault reset");
      else reply(c.id, false, nullptr, "not in fault (or the arm is not backed off yet)");
      return;
  }
}

void TrackerThread::end_contour(const tracker::TrackerOutput& out) noexcept {
  StoreRecord r;
  r.kind = StoreRecord::Kind::kEnd;
  r.contour_id = contour_id_;
  r.closed = out.closed;
  r.duration_s = out.trace_time_s;
  if (out.fault != FaultCode::kNone) {
    r.fault = static_cast<int>(out.fault);
    copy_text(r.message, sizeof r.message, out.message);
  } else if (shutdown_abort_) {
    r.fault = static_cast<int>(StoredFault::kShutdown);
    copy_text(r.message, sizeof r.message, "contourd stopped during the trace: retreated safely");
  } else if (client_abort_ && !out.closed) {
    copy_text(r.message, sizeof r.message, "aborted by a client");
  }
  r.complete = out.closed && r.fault == 0;
  copy_text(snap_.fault_message, sizeof snap_.fault_message, r.message);
  // The store thread drains continuously; spin briefly rather than lose the end marker.
  for (int i = 0; i < 1000 && !store_ring_.try_push(r); ++i) sleep_until_s(mono_s() + 0.001);
  contour_id_ = 0;
}

void TrackerThread::publish(const tracker::TrackerOutput& out) noexcept {
  snap_.phase = out.phase;
  snap_.fault = out.fault;
  snap_.activity = activity_of(out.phase);
  // A retreat belongs to whatever motion it ends (a replay also retreats when done).
  if (out.phase == tracker::Phase::kRetreat) snap_.activity = motion_;
  if (contour_id_ != 0 && snap_.activity == Activity::kIdle) snap_.activity = Activity::kTracing;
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
  const double wall_period_s = lockstep && options_.sim_speed > 0.0 ? period_s / options_.sim_speed : period_s;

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
  while (!stop_.load(std::memory_order_acquire)) {
    const double stall = stall_s_.exchange(0.0, std::memory_order_acq_rel);
    if (stall > 0.0) {
      sleep_until_s(mono_s() + stall);  // test hook: a stalled tracker thread
      next_wake_s = mono_s();
    }
    const double t0 = mono_s();
    if (t0 - next_wake_s > wall_period_s && cycle > 0) {
      ++snap_.overruns;
      const double late_us = (t0 - next_wake_s) * 1e6;
      if (late_us > snap_.jitter_max_us) snap_.jitter_max_us = late_us;
    } else if (!max_speed && cycle > 0) {
      const double late_us = (t0 - next_wake_s) * 1e6;
      if (late_us > snap_.jitter_max_us) snap_.jitter_max_us = late_us;
    }

    TrackerCommand c;
    for (int k = 0; k < 4 && commands_.try_pop(c); ++k) handle_command(c);

    // Lock-step at full speed must not outrun the store thread: hold the world still instead.
    const bool store_backlog = lockstep && store_ring_.size_approx() + 64 > store_ring_.capacity();
    if (!store_backlog) {
      if (lockstep) {
        if (cmd_valid) (void)arm.write(cmd);
        backend_.advance(period_s);
      }
      const bool arm_read = arm.read(js);
      (void)sensor.read(fr);
      in.t_s = backend_.clock().now_s();
      in.q_rad = {js.position_rad, js.count};
      in.force.f_n = {fr.fx_n, fr.fy_n};
      in.force.t_s = fr.t_s;
      in.force.seq = fr.seq;
      in.force.valid = fr.ok;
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
        if (!store_ring_.try_push(r)) ++snap_.dropped_points;
      }
      if (out.transition || out.phase != last_phase_) {
        TrackerEvent e;
        e.t_s = in.t_s;
        e.phase = out.phase;
        e.fault = out.fault;
        e.contour_id = contour_id_ != 0 ? contour_id_ : snap_.contour_id;
        copy_text(e.message, sizeof e.message, out.message);
        copy_text(snap_.message, sizeof snap_.message, out.message);
        if (out.fault != FaultCode::kNone) copy_text(snap_.fault_message, sizeof snap_.fault_message, out.message);
        if (!events_.try_push(e)) ++snap_.dropped_events;
        last_phase_ = out.phase;
      }
      if (contour_id_ != 0) {
        if (!ends_trace(out.phase)) trace_seen_active_ = true;
        else if (trace_seen_active_ || out.phase == Phase::kFault) end_contour(out);
      }
    }

    const double t1 = mono_s();
    hist_.add((t1 - t0) * 1e6);
    ++snap_.cycles;
    if ((t1 - t0) > wall_period_s && !max_speed) ++snap_.overruns;
    if ((cycle & 255U) == 0) {
      snap_.cycle_p50_us = hist_.quantile_us(0.50);
      snap_.cycle_p99_us = hist_.quantile_us(0.99);
    }
    snap_.cycle_max_us = hist_.max_us();
    publish(out);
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
    if (next_wake_s < now - 0.1) next_wake_s = now;  // far behind (stall, suspend): resynchronise
    sleep_until_s(next_wake_s);
  }
  if (contour_id_ != 0) {
    shutdown_abort_ = true;
    out.fault = FaultCode::kNone;
    end_contour(out);
  }
  snap_.activity = activity_of(out.phase);
  status_.publish(snap_);
}

}  // namespace contourd::daemon
