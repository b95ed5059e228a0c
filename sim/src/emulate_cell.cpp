// The emulated cell: the ODE cell stepped in real time and the loop serving the devices on it
// (the serial lines, ptys or Unix sockets, in pty_line.cpp, the CAN bus in emulate_can_bus.cpp, the
// fault switches in fault_switches.cpp).
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <mutex>
#include <random>
#include <stdexcept>
#include <thread>

#include "contourd/emulators/emulator.hpp"
#include "emulate_can.hpp"
#include "emulate_devices.hpp"
#include "fault_switches.hpp"
#include "pty_line.hpp"

namespace contourd::sim {

using detail::Frame;
using detail::SerialLine;

namespace {

using SteadyTime = std::chrono::steady_clock;

constexpr double kWorldStepS = 0.001;
/// The serving loop waking this late was descheduled: logged, as a device silent that long.
constexpr double kStallS = 0.020;
/// World steps per pass of the loop: a stall's missed time is caught up within a few passes
/// (a step costs tens of microseconds), so that lag does not pile up over many small stalls.
constexpr int kCatchUpSteps = 100;
/// Behind by more than this, the missed time is skipped instead of raced through. Up to it the
/// world catches up, because that is what the real world does while a device's processor is
/// busy: the motors go on to their last goals. Skipping would stop them for the missed time,
/// which reads as a following error.
constexpr double kMaxCatchUpS = 0.5;

}  // namespace

struct CellEmulator::Impl {
  explicit Impl(EmulatorOptions o) : opt(std::move(o)), rng(opt.fault_seed) {
    const bool can = !opt.can_bus_path.empty();
    if (opt.arm_link.empty() && opt.force_link.empty() && !can) {
      throw std::invalid_argument(
          "emulator: neither an arm link, a force link nor a CAN bus is given");
    }
    if (can && opt.canopen_arm && !opt.arm_link.empty()) {
      throw std::invalid_argument("emulator: one arm at a time: a Dynamixel chain at " +
                                  opt.arm_link + " and CANopen drives on " + opt.can_bus_path);
    }
    if (!can && opt.ati_can)
      throw std::invalid_argument("emulator: the ATI CAN box needs a CAN bus (can_bus_path)");
    if (opt.ati_can && opt.ati_base_id > drivers::ati::kMaxBaseId) {
      throw std::invalid_argument("emulator: ATI base ID " + std::to_string(opt.ati_base_id) +
                                  " is over 0x7F9");
    }
    if (opt.ati_can && !(opt.ati_counts_per_force > 0.0 && opt.ati_counts_per_torque > 0.0)) {
      throw std::invalid_argument("emulator: ATI counts per force and per torque must be > 0");
    }
    if (!(opt.force_stream_rate_hz > 0.0))
      throw std::invalid_argument("emulator: force_stream_rate_hz must be > 0");
    cell = make_sim_backend(opt.sim);
    const auto& joints = opt.sim.arm.joints;
    if (opt.servos.empty()) {
      for (std::size_t i = 0; i < joints.size(); ++i) {
        EmulatedServo s;
        s.id = static_cast<std::uint8_t>(i + 1);
        opt.servos.push_back(s);
      }
    }
    if (opt.servos.size() != joints.size()) {
      throw std::invalid_argument("emulator: " + std::to_string(opt.servos.size()) +
                                  " servos for " + std::to_string(joints.size()) + " joints");
    }
    dxl = std::make_unique<detail::DynamixelServer>(opt.servos, opt.counts_per_revolution, joints);
    if (can && opt.canopen_arm) {
      if (opt.can_drives.empty()) {
        for (std::size_t i = 0; i < joints.size(); ++i) {
          EmulatedDrive d;
          d.node_id = static_cast<std::uint8_t>(i + 1);
          opt.can_drives.push_back(d);
        }
      }
      if (opt.can_drives.size() != joints.size()) {
        throw std::invalid_argument("emulator: " + std::to_string(opt.can_drives.size()) +
                                    " CAN drives for " + std::to_string(joints.size()) + " joints");
      }
      canopen = std::make_unique<detail::CanopenServer>(opt.can_drives, joints);
    }
    if (opt.ati_can) {
      ati = std::make_unique<detail::AtiServer>(opt.ati_base_id, opt.ati_counts_per_force,
                                                opt.ati_counts_per_torque);
    }
    ft = std::make_unique<detail::Ft300Server>(opt.force_power_up_stream, opt.force_stream_rate_hz);
    if (auto ec = cell->arm().configure(); ec)
      throw std::runtime_error("emulator: sim arm: " + ec.message());
    if (auto ec = cell->arm().activate(); ec)
      throw std::runtime_error("emulator: sim arm: " + ec.message());
    if (auto ec = cell->force_sensor().configure(); ec)
      throw std::runtime_error("emulator: sim force: " + ec.message());
    if (auto ec = cell->force_sensor().activate(); ec)
      throw std::runtime_error("emulator: sim force: " + ec.message());
    if (opt.arm_baud > 0) arm.byte_s = 10.0 / opt.arm_baud;
    if (opt.force_baud > 0) force.byte_s = 10.0 / opt.force_baud;
    arm.what = "arm emulator";
    arm.link_path = opt.arm_link;
    force.what = "force emulator";
    force.link_path = opt.force_link;
    if (arm.enabled()) {
      arm.create();
      ++counters.arm_links;
      log("arm: dynamixel " + arm.link_path + " -> " + arm.slave_name);
    }
    if (force.enabled()) {
      try {
        force.create();
      } catch (...) {
        arm.destroy();
        throw;
      }
      ++counters.force_links;
      log("force: ft300 " + force.link_path + " -> " + force.slave_name);
    }
    if (can) {
      try {
        bus = std::make_unique<detail::CanBus>(opt.can_bus_path, opt.can_bitrate, canopen.get(),
                                               ati.get(), rng, opt.log);
      } catch (...) {
        arm.destroy();
        force.destroy();
        throw;
      }
      if (canopen)
        log("arm: canopen unix:" + opt.can_bus_path + " (nodes " + node_list(opt.can_drives) + ")");
      if (ati) log("force: ati-can on unix:" + opt.can_bus_path);
    }
    if (!opt.control_fifo.empty()) fifo = std::make_unique<detail::ControlFifo>(opt.control_fifo);
    // One step so the accessors and the first replies have a state.
    step_world();
  }

  ~Impl() {
    arm.destroy();
    force.destroy();
  }

  void log(const std::string& line) const {
    if (opt.log) opt.log(line);
  }

  /// What the fault switches may act on.
  [[nodiscard]] detail::FaultTargets fault_targets() const {
    detail::FaultTargets t;
    t.arm_line = arm.enabled();
    t.force_line = force.enabled();
    t.can_bus = bus != nullptr;
    t.canopen = canopen != nullptr;
    t.ati = ati != nullptr;
    t.can_drives = opt.can_drives;
    t.hangup_default_s = opt.hangup_default_s;
    return t;
  }

  // ---- the world ----
  void step_world() {
    drivers::JointState js;
    (void)cell->arm().read(js);
    drivers::JointCommand cmd;
    if (canopen) {
      canopen->update_present(js);
      canopen->goals(cmd);
    } else {
      dxl->update_present(js);
      dxl->goals(cmd);
    }
    (void)cell->arm().write(cmd);
    cell->advance(kWorldStepS);
    (void)cell->arm().read(js);
    if (canopen) {
      canopen->update_present(js);
      canopen->step(kWorldStepS, bus->node_out());
    } else {
      dxl->update_present(js);
      dxl->advance(kWorldStepS);
    }
    drivers::ForceReading f;
    if (cell->force_sensor().read(f)) {
      ft->set_reading(f);
      if (ati) ati->set_reading(f);
    }
    if (ati) ati->sample();
    std::lock_guard lock(mutex);
    q_rad.assign(js.position_rad.begin(),
                 js.position_rad.begin() + static_cast<std::ptrdiff_t>(js.count));
    force_n = Vec3{f.fx_n, f.fy_n, f.fz_n};
    ++counters.world_steps;
  }

  // ---- the serial lines ----
  void hang_up(SerialLine& l, double back_after_s, double now_s) {
    if (!l.enabled() || l.down) return;
    l.destroy();
    l.down = true;
    l.back_at_s = now_s + back_after_s;
    log(l.what + ": hung up; back in " + std::to_string(back_after_s) + " s");
  }

  void come_back(SerialLine& l, double now_s) {
    if (!l.down || now_s < l.back_at_s) return;
    try {
      l.create();
    } catch (const std::exception& e) {
      log(std::string(e.what()) + "; retrying");
      l.back_at_s = now_s + 0.1;
      return;
    }
    if (&l == &force) {
      ft->power_up(opt.force_power_up_stream);
      ++counters.force_links;
    } else {
      ++counters.arm_links;
    }
    log(l.what + ": back: " + l.link_path + " -> " + l.slave_name);
  }

  // ---- faults ----
  /// Runs one parsed fault line on the serving thread.
  void run_fault(const detail::FaultCommand& c, double now_s) {
    using S = detail::FaultSwitch;
    switch (c.what) {
      case S::kClear:
        arm.drop_p = arm.corrupt_p = force.drop_p = force.corrupt_p = 0.0;
        dxl->clear_faults();
        ft->set_silent(false);
        ft->set_stream_stopped(false);
        ft->set_offset(0, 0, 0);
        if (bus) {
          bus->set_drop(0.0);
          if (bus->bus_off()) bus->end_bus_off();
        }
        if (canopen) canopen->clear_switches();
        if (ati) {
          ati->set_silent(false);
          ati->set_status(0);
          ati->set_offset(0, 0, 0);
        }
        return;
      case S::kArmDrop:
        arm.drop_p = c.value;
        return;
      case S::kArmCorrupt:
        arm.corrupt_p = c.value;
        return;
      case S::kForceDrop:
        force.drop_p = c.value;
        return;
      case S::kForceCorrupt:
        force.corrupt_p = c.value;
        return;
      case S::kArmSilent:
        dxl->set_silent_all(c.on);
        if (!c.on) {
          for (const auto& s : opt.servos) dxl->set_silent(s.id, false);
        }
        return;
      case S::kServoSilent:
        dxl->set_silent(c.id, true);
        return;
      case S::kArmHangup:
        hang_up(arm, c.value, now_s);
        return;
      case S::kForceHangup:
        hang_up(force, c.value, now_s);
        return;
      case S::kServoError:
        dxl->raise_hardware_error(c.id, static_cast<std::uint8_t>(c.code));
        return;
      case S::kServoStatusError:
        dxl->set_status_error(c.id, static_cast<std::uint8_t>(c.code));
        return;
      case S::kForceSilent:
        ft->set_silent(c.on);
        return;
      case S::kForceStreamStop:
        ft->set_stream_stopped(c.on);
        return;
      case S::kForceOffset:
        ft->set_offset(c.offset_n[0], c.offset_n[1], c.offset_n[2]);
        return;
      case S::kCanDrop:
        bus->set_drop(c.value);
        return;
      case S::kCanBusOff:
        bus->start_bus_off(now_s, c.value);
        return;
      case S::kCanHeartbeatStop:
        canopen->set_heartbeat_stopped(c.id, true);
        return;
      case S::kCanHeartbeatResume:
        for (const auto& d : opt.can_drives) canopen->set_heartbeat_stopped(d.node_id, false);
        return;
      case S::kCanSilentAll:
        canopen->set_all_silent(c.on);
        return;
      case S::kCanSilent:
        canopen->set_silent(c.id, true);
        return;
      case S::kCanDriveFault:
        canopen->raise_fault(c.id, static_cast<std::uint16_t>(c.code), now_s, bus->node_out());
        return;
      case S::kCanBootLate:
        canopen->set_boot_late(c.id, c.value);
        return;
      case S::kAtiSilent:
        ati->set_silent(c.on);
        return;
      case S::kAtiStatus:
        ati->set_status(static_cast<std::uint16_t>(c.code));
        return;
      case S::kAtiOffset:
        ati->set_offset(c.offset_n[0], c.offset_n[1], c.offset_n[2]);
        return;
    }
  }

  void apply(std::string_view line) {
    const auto command = detail::parse_fault(line, fault_targets());
    std::lock_guard lock(mutex);
    pending.push_back({std::string(line), command});
  }

  void drain_faults(double now_s) {
    std::vector<std::pair<std::string, detail::FaultCommand>> todo;
    {
      std::lock_guard lock(mutex);
      todo.swap(pending);
    }
    for (const auto& [line, command] : todo) {
      log("fault: " + line);
      run_fault(command, now_s);
    }
  }

  void read_fifo() {
    for (const auto& line : fifo->read_lines()) {
      try {
        apply(line);
      } catch (const std::exception& e) {
        log(std::string("control: ") + e.what());
      }
    }
  }

  void update_counters() {
    std::lock_guard lock(mutex);
    counters.instructions = dxl->instructions;
    counters.status_packets = dxl->status_packets;
    counters.sync_writes = dxl->sync_writes;
    counters.reboots = dxl->reboots;
    counters.torque_offs = dxl->torque_offs;
    counters.bus_watchdog_trips = dxl->bus_watchdog_trips;
    counters.bus_watchdog_armed = dxl->bus_watchdog_armed;
    counters.bus_watchdog_units_min = dxl->bus_watchdog_units_min;
    counters.modbus_requests = ft->requests;
    counters.stream_frames = ft->frames;
    counters.stream_starts = ft->starts;
    counters.stream_stops = ft->stops;
    if (bus) {
      const auto& hub = bus->hub();
      counters.can_peers = hub.peers();
      counters.can_frames_in = hub.frames_in;
      counters.can_deliveries = hub.deliveries;
      counters.can_overruns = hub.overruns;
      counters.can_frames_out = bus->frames_out;
      counters.can_dropped = bus->dropped;
      counters.can_bus_busy_s = bus->busy_s;
    }
    if (canopen) {
      counters.can_syncs = canopen->syncs;
      counters.can_sdo_requests = canopen->sdo_requests;
      counters.can_emcys = canopen->emcys;
    }
    if (ati) counters.ati_requests = ati->requests;
    timespec cpu{};
    ::clock_gettime(CLOCK_THREAD_CPUTIME_ID, &cpu);
    counters.serve_cpu_s = static_cast<double>(cpu.tv_sec) + cpu.tv_nsec * 1e-9;
  }

  // ---- serving ----
  /// The loop woke `late_s` after its wait should have ended (`poll_late_s` of it in the wait
  /// itself): counted, and logged when over kStallS, because the devices were silent that long.
  /// A wait on a pty ends late when the kernel worker that moves the other side's bytes waits
  /// for a CPU: poll and read of an empty pty wait for that worker, whatever this thread's
  /// priority.
  void note_stall(double late_s, double poll_late_s, double now_s) {
    std::lock_guard lock(mutex);
    counters.max_late_s = std::max(counters.max_late_s, late_s);
    if (late_s < kStallS) return;
    ++counters.stalls;
    if (opt.log) {
      char buf[160];
      std::snprintf(buf, sizeof buf,
                    "stall: serving loop woke %.0f ms late at t = %.3f s (the wait ended %.0f ms "
                    "late, reading and answering took the rest)",
                    late_s * 1e3, now_s, poll_late_s * 1e3);
      opt.log(buf);
    }
  }

  void serve(const std::atomic<bool>& stop_flag) {
    const auto t0 = SteadyTime::now();
    auto now_s = [&] { return std::chrono::duration<double>(SteadyTime::now() - t0).count(); };
    double world_s = 0.0;
    std::array<std::uint8_t, 1024> buf{};
    bool powered_up = false;
    double next_bus_s = 1e300;
    // Paced lines and a paced bus sleep for a byte's or a frame's time (10 us at 1 Mbaud): no
    // timer slack. The loop sleeps rather than spins, so that on a loaded machine it stays a
    // thread that wakes promptly instead of one the scheduler preempts as a CPU hog.
    ::prctl(PR_SET_TIMERSLACK, 1UL, 0UL, 0UL, 0UL);
    double wake_s = 0.0;    // when the last wait would have ended at the latest
    double polled_s = 0.0;  // when it ended
    std::vector<pollfd> fds;
    std::vector<std::pair<Frame, int>> can_in;
    while (!stop_flag.load() && !stop.load()) {
      double t = now_s();
      note_stall(t - wake_s, polled_s - wake_s, t);
      drain_faults(t);
      if (!powered_up) {
        powered_up = true;
        if (canopen) canopen->power_up(t, bus->node_out());
      }
      update_counters();
      int steps = 0;
      while (world_s <= t && steps < kCatchUpSteps) {
        step_world();
        world_s += kWorldStepS;
        ++steps;
      }
      if (world_s < t - kMaxCatchUpS) {
        log("world: " + std::to_string(static_cast<int>((t - world_s) * 1e3)) +
            " ms behind at t = " + std::to_string(t) + " s, skipped");
        world_s = t;
        std::lock_guard lock(mutex);
        ++counters.world_skips;
      }
      if (bus) {
        bus->end_bus_off_if_due(t);
        if (canopen) canopen->tick(t, bus->node_out());
        bus->emit(t);
        if (bus->paced()) next_bus_s = bus->pump(t);
      }
      come_back(arm, t);
      come_back(force, t);
      if (force.enabled() && !force.down) ft->tick(t, force.out);
      arm.send(t, 0.0, rng);
      force.send(t, 0.0, rng);
      arm.transmit_due(t, rng);
      force.transmit_due(t, rng);

      fds.clear();
      int arm_i = -1, force_i = -1, fifo_i = -1, arm_l = -1, force_l = -1;
      if (arm.master >= 0) {
        arm_i = static_cast<int>(fds.size());
        fds.push_back({arm.master, POLLIN, 0});
      }
      if (force.master >= 0) {
        force_i = static_cast<int>(fds.size());
        fds.push_back({force.master, POLLIN, 0});
      }
      if (arm.listener >= 0) {
        arm_l = static_cast<int>(fds.size());
        fds.push_back({arm.listener, POLLIN, 0});
      }
      if (force.listener >= 0) {
        force_l = static_cast<int>(fds.size());
        fds.push_back({force.listener, POLLIN, 0});
      }
      if (fifo) {
        fifo_i = static_cast<int>(fds.size());
        fds.push_back({fifo->fd(), POLLIN, 0});
      }
      const std::size_t hub_i = fds.size();
      if (bus) bus->hub().add_poll_fds(fds);
      const nfds_t nf = fds.size();
      const double top_s = t;
      t = now_s();
      if (t - top_s >= kStallS) {
        {
          std::lock_guard lock(mutex);
          ++counters.stalls;
        }
        log("stall: " + std::to_string(steps) + " world steps and the servers took " +
            std::to_string(static_cast<int>((t - top_s) * 1e3)) +
            " ms at t = " + std::to_string(t) + " s");
      }
      double wait_s = std::max(0.0, std::min(world_s - t, kWorldStepS));
      if (bus && bus->paced()) wait_s = std::max(0.0, std::min(wait_s, next_bus_s - t));
      for (const SerialLine* l : {&arm, &force}) {
        if (l->queued.empty()) continue;
        wait_s = std::max(0.0, std::min(wait_s, l->queued.front().first - t));
      }
      wake_s = t + wait_s;
      timespec ts{0, static_cast<long>(wait_s * 1e9)};
      const int r = ::ppoll(fds.data(), nf, &ts, nullptr);
      polled_s = now_s();
      if (r <= 0) continue;
      auto drain = [&](int i, SerialLine& l, auto&& server) {
        if (i < 0) return;
        // A socket whose driver closed its end reads 0 (POLLIN with POLLHUP): wait for the next.
        if (l.on_socket() && (fds[i].revents & (POLLIN | POLLHUP | POLLERR))) {
          int avail = 0;
          std::uint8_t probe = 0;
          const ssize_t n = ::ioctl(l.master, FIONREAD, &avail) == 0 && avail == 0
                                ? ::recv(l.master, &probe, 1, MSG_PEEK | MSG_DONTWAIT)
                                : 1;
          if (n == 0 || (n < 0 && errno != EAGAIN && errno != EWOULDBLOCK)) {
            log(l.what + ": the driver closed " + l.slave_name);
            l.drop_peer();
            return;
          }
        }
        if (!(fds[i].revents & POLLIN)) return;
        const double now = now_s();
        std::size_t received = 0;
        // Reads only what is there: a read of an empty pty waits for the kernel worker that
        // moves the other side's bytes (see note_stall), which on a loaded machine can take
        // 100 ms.
        int avail = 0;
        if (::ioctl(l.master, FIONREAD, &avail) != 0) avail = static_cast<int>(buf.size());
        while (avail > 0) {
          const ssize_t n =
              ::read(l.master, buf.data(), std::min(buf.size(), static_cast<std::size_t>(avail)));
          if (n <= 0) break;
          avail -= static_cast<int>(n);
          received += static_cast<std::size_t>(n);
          server(std::span<const std::uint8_t>(buf.data(), static_cast<std::size_t>(n)), l.out);
        }
        // Paced: the request occupied the line for its bytes' time before the device answers.
        l.occupy(now, received);
        l.send(now, &l == &arm ? dxl->take_return_delay_s() : 0.0, rng);
        l.transmit_due(now, rng);
      };
      // Accepted after the reads, so that each descriptor read is the one polled above.
      drain(arm_i, arm, [&](auto in, auto& out) {
        if (!arm.down) dxl->receive(in, out);
      });
      drain(force_i, force, [&](auto in, auto& out) {
        if (!force.down) ft->receive(in, out);
      });
      if (arm_l >= 0 && (fds[arm_l].revents & POLLIN)) arm.accept_peer();
      if (force_l >= 0 && (fds[force_l].revents & POLLIN)) force.accept_peer();
      if (fifo_i >= 0 && (fds[fifo_i].revents & POLLIN)) read_fifo();
      if (bus) {
        can_in.clear();
        bus->hub().service(std::span<const pollfd>(fds).subspan(hub_i), can_in);
        if (!can_in.empty()) {
          const double now = now_s();
          for (const auto& [f, key] : can_in) bus->from_peer(f, key, now);
          bus->emit(now);
        }
        if (bus->paced()) next_bus_s = bus->pump(now_s());
      }
    }
  }

  EmulatorOptions opt;
  std::mt19937_64 rng;
  std::unique_ptr<SimBackend> cell;
  std::unique_ptr<detail::DynamixelServer> dxl;
  std::unique_ptr<detail::Ft300Server> ft;
  std::unique_ptr<detail::CanopenServer> canopen;
  std::unique_ptr<detail::AtiServer> ati;
  std::unique_ptr<detail::CanBus> bus;
  SerialLine arm, force;
  std::unique_ptr<detail::ControlFifo> fifo;

  mutable std::mutex mutex;  // guards pending, q_rad, force_n, counters
  std::vector<std::pair<std::string, detail::FaultCommand>> pending;
  std::vector<double> q_rad;
  Vec3 force_n;
  EmulatorStats counters;

  std::atomic<bool> stop{false};
  std::thread thread;
};

CellEmulator::CellEmulator(EmulatorOptions options)
    : impl_(std::make_unique<Impl>(std::move(options))) {}

CellEmulator::~CellEmulator() { stop(); }

void CellEmulator::start() {
  if (impl_->thread.joinable()) return;
  impl_->stop = false;
  impl_->thread = std::thread([this] {
    const std::atomic<bool> never{false};
    impl_->serve(never);
  });
}

void CellEmulator::stop() {
  impl_->stop = true;
  if (impl_->thread.joinable()) impl_->thread.join();
}

void CellEmulator::run(const std::atomic<bool>& stop_flag) { impl_->serve(stop_flag); }

void CellEmulator::apply_fault(std::string_view line) { impl_->apply(line); }

std::vector<double> CellEmulator::joint_positions_rad() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->q_rad;
}

Vec3 CellEmulator::table_force_n() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->force_n;
}

EmulatorStats CellEmulator::stats() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->counters;
}

std::string CellEmulator::arm_slave() const { return impl_->arm.slave_name; }
std::string CellEmulator::force_slave() const { return impl_->force.slave_name; }
std::string CellEmulator::can_bus_path() const {
  return impl_->bus ? impl_->bus->hub().path() : std::string();
}

}  // namespace contourd::sim
