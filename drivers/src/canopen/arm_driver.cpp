#include "contourd/drivers/canopen/arm_driver.hpp"

#include <algorithm>
#include <array>
#include <atomic>
#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/io_context.hpp>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <mutex>
#include <stdexcept>

#include "contourd/drivers/bytes.hpp"
#include "contourd/drivers/can/can_channel.hpp"
#include "contourd/drivers/can/error_frame.hpp"
#include "contourd/drivers/canopen/cia402_axis.hpp"
#include "contourd/drivers/canopen/drive_setup.hpp"
#include "contourd/drivers/canopen/master.hpp"
#include "contourd/drivers/canopen/sdo.hpp"
#include "contourd/drivers/lifecycle_device.hpp"
#include "contourd/drivers/meters.hpp"
#include "contourd/drivers/timer.hpp"
#include "contourd/rt/triple_buffer.hpp"
#include "hex_text.hpp"

namespace contourd::drivers::canopen {

namespace {

using Duration = Clock::Duration;
using cia402::State;

std::string seconds_text(double s) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3f s", s);
  return buf;
}

constexpr std::size_t kRoundTripWindow = 2000;

}  // namespace

struct CanopenArm::Impl final : MasterListener, LifecycleDevice {
  struct TimedCommand {
    JointCommand cmd;
    double t_s = 0.0;
  };

  struct Node {
    std::uint8_t id = 0;
    std::size_t joint = 0;
    std::int32_t cpr = 0;
    // I/O thread (the lifecycle thread goes through master.run_on_io()).
    std::uint16_t sw = 0;
    std::int32_t actual = 0;
    bool have_tpdo = false;
    Duration tpdo_time{};  // clock time, as state_since
    bool got = false;      // TPDO1 since the last SYNC
    std::uint64_t tpdo_count = 0;
    std::int32_t target = 0;
    std::int32_t hold_target = 0;
    Cia402Axis axis;  // controlword sequencing, set-point handshake
    bool pdo_on = false;
    State last_state = State::kUnknown;
    Duration state_since{};
    bool drive_fault = false;
    bool needs_boot = false;
    bool booting = false;
    bool following_fault = false;
    double prev_pos_rad = 0.0;
    std::string info;
  };

  explicit Impl(CanopenArmConfig c)
      : LifecycleDevice(c.log_device_prefix ? "canopen arm " + c.bus + ": " : "", c.log),
        cfg(std::move(c)),
        clock(cfg.clock ? cfg.clock : &SteadyClock::instance()),
        master(make_master_config(cfg), [open = cfg.open_channel, bus = cfg.bus,
                                         nodes = node_ids(cfg)](boost::asio::io_context& io) {
          if (open) return open(io);
          can::SocketCanConfig sc;
          sc.filters = can::canopen_master_filters(nodes);
          return can::open_can_channel(io, bus, sc);
        }) {
    node_index.fill(-1);
    for (std::size_t j = 0; j < cfg.joints.size(); ++j) {
      Node n;
      n.id = cfg.joints[j].node_id;
      n.joint = j;
      n.cpr = cfg.joints[j].counts_per_revolution > 0 ? cfg.joints[j].counts_per_revolution
                                                      : cfg.counts_per_revolution;
      node_index[n.id] = static_cast<int>(j);
      nodes.push_back(n);
    }
  }

  static MasterConfig make_master_config(const CanopenArmConfig& c) {
    MasterConfig m;
    m.node_id = c.master_node_id;
    m.heartbeat_period = from_seconds(c.master_heartbeat_period_s);
    m.sync_period = from_seconds(c.sync_period_s);
    m.sdo_timeout = from_seconds(c.sdo_timeout_s);
    m.sdo_retries = c.sdo_retries;
    m.io_thread_rt_priority = c.io_thread_rt_priority;
    m.log = c.log;
    m.clock = c.clock;  // SYNC, SDO timeouts and boot-up waits keep the arm's clock
    return m;
  }
  static std::vector<std::uint8_t> node_ids(const CanopenArmConfig& c) {
    std::vector<std::uint8_t> v;
    for (const auto& j : c.joints) v.push_back(j.node_id);
    return v;
  }

  CanopenArmConfig cfg;
  const Clock* clock;
  Master master;
  std::vector<Node> nodes;
  std::array<int, 128> node_index{};

  std::atomic<bool> link_lost{false};
  std::atomic<bool> bus_off{false};

  // Tracker <-> I/O thread.
  rt::TripleBuffer<JointState> measured;
  rt::TripleBuffer<TimedCommand> commanded;
  JointState tracker_view;
  std::atomic<double> active_since_s{1e300};
  std::atomic<bool> cyclic_active{false};

  // I/O thread.
  TimedCommand latest{};
  bool have_command = false;
  bool holding = true;
  bool cycle_open = false;
  Duration sync_time{};  // clock times
  Duration last_set_time{};
  bool have_set = false;
  std::uint64_t seq = 0;

  // Stats.
  std::atomic<std::uint64_t> tpdo_sets{0}, incomplete_sets{0}, emcy_received{0}, error_frames{0};
  std::atomic<std::uint64_t> clamped{0}, stale_holds{0}, rpdo_refused{0}, internal_limits{0};
  RoundTripWindow round_trips{kRoundTripWindow};
  // Written by the lifecycle thread, read by stats() from any thread.
  std::atomic<double> boot_time_s{0.0}, enable_time_s{0.0};

  // Lifecycle thread: run only inside pause(), by the thread that waits.
  boost::asio::io_context lifecycle_io;

  // ---- logging and faults (the ledger and log prefix: LifecycleDevice) ----
  std::string node_name(const Node& n) const {
    return "node " + std::to_string(n.id) + " (joint " + std::to_string(n.joint + 1) + ")";
  }
  void clear_faults_and_error() {
    clear_faults();
    set_error({});
  }

  Node* find(std::uint8_t id) {
    if (id >= 128 || node_index[id] < 0) return nullptr;
    return &nodes[static_cast<std::size_t>(node_index[id])];
  }

  // ---- I/O thread: cyclic exchange ----
  void on_sync(Duration now) noexcept override {
    // The cycle bookkeeping keeps the clock the master sends SYNC on: SYNC at `now`, TPDOs
    // stamped when their read completes.
    TimedCommand c;
    if (commanded.take(c)) {
      latest = c;
      have_command = latest.t_s >= active_since_s.load();
    }
    if (cycle_open) {
      bool all = true, any = false;
      for (const auto& n : nodes) {
        all = all && n.got;
        any = any || n.got;
      }
      if (!all) {
        incomplete_sets.fetch_add(1, std::memory_order_relaxed);
        if (any) publish(now);
      }
    }
    const bool active = cyclic_active.load();
    const bool fresh = active && have_command &&
                       to_seconds(clock->now()) - latest.t_s <= cfg.stale_command_timeout_s;
    if (!fresh && !holding) {
      // Commands went stale, or the cyclic exchange stopped (fault, reset, deactivate): hold
      // where the joints are now, never at an older hold position.
      holding = true;
      if (active) stale_holds.fetch_add(1, std::memory_order_relaxed);
      for (auto& n : nodes) n.hold_target = n.actual;
    }
    if (fresh) holding = false;

    for (auto& n : nodes) {
      n.got = false;
      if (!n.pdo_on) continue;
      const State st = cia402::decode_state(n.sw);
      const bool enabled = st == State::kOperationEnabled && n.have_tpdo;
      if (!enabled) {
        n.target = n.actual;
        n.hold_target = n.actual;
      } else if (fresh) {
        const auto& jc = cfg.joints[n.joint];
        const double q = latest.cmd.position_rad[n.joint];
        const double qc = std::clamp(q, jc.lower_rad, jc.upper_rad);
        if (qc != q) clamped.fetch_add(1, std::memory_order_relaxed);
        n.target = rad_to_counts(jc, n.cpr, qc);
      } else {
        n.target = n.hold_target;
      }
      const AxisCommand out = n.axis.cycle(n.sw, enabled, n.target, n.actual,
                                           cfg.mode == CanopenMode::kProfilePosition);
      can::Frame f;
      f.id = cob_id(Function::kRpdo1, n.id);
      f.len = 6;
      bytes::put_u16_le(std::span(f.data).subspan(0, 2), out.controlword);
      bytes::put_u32_le(std::span(f.data).subspan(2, 4),
                        static_cast<std::uint32_t>(out.target_counts));
      if (master.try_send(f)) rpdo_refused.fetch_add(1, std::memory_order_relaxed);
    }
    sync_time = now;
    cycle_open = std::any_of(nodes.begin(), nodes.end(), [](const Node& n) { return n.pdo_on; });
  }

  void on_frame(const can::TimedFrame& tf) noexcept override {
    const auto& f = tf.frame;
    const Duration received = clock->now();
    const CobId c = decode_cob_id(f.id);
    if (c.kind != CobId::Kind::kTpdo || c.pdo != 1 || f.len < 6) return;
    Node* n = find(c.node);
    if (n == nullptr) return;
    const std::uint16_t old_sw = n->sw;
    n->sw = bytes::get_u16_le(std::span<const std::uint8_t>(f.data).subspan(0, 2));
    if ((n->sw & cia402::kSwInternalLimit) && !(old_sw & cia402::kSwInternalLimit) &&
        n->have_tpdo) {
      internal_limits.fetch_add(1, std::memory_order_relaxed);
      try {
        log(kLogWarning, node_name(*n) + ": internal limit active (statusword " + hex(n->sw, 4) +
                             "): the drive clamps the target (0x607D software position limits)");
      } catch (...) {
      }
    }
    n->actual = bytes::get_i32_le(std::span<const std::uint8_t>(f.data).subspan(2, 4));
    n->have_tpdo = true;
    n->tpdo_time = received;
    n->got = true;
    ++n->tpdo_count;
    const State st = cia402::decode_state(n->sw);
    if (st != n->last_state) {
      n->last_state = st;
      n->state_since = received;
    }
    if ((st == State::kFault || st == State::kFaultReactionActive) &&
        !n->axis.fault_reset_allowed() && !n->drive_fault) {
      n->drive_fault = true;
      try {
        latch_fault(node_name(*n) + ": drive in " + cia402::to_string(st) + " (statusword " +
                    hex(n->sw, 4) + ")");
      } catch (...) {
      }
    }
    if (cfg.following_error_window_rad > 0.0 && cyclic_active.load() &&
        st == State::kOperationEnabled && !n->following_fault) {
      const auto& jc = cfg.joints[n->joint];
      const double err =
          std::abs(counts_to_rad(jc, n->cpr, n->target) - counts_to_rad(jc, n->cpr, n->actual));
      if (err > cfg.following_error_window_rad) {
        n->following_fault = true;
        try {
          char buf[96];
          std::snprintf(buf, sizeof buf, ": following error %.4f rad > window %.4f rad", err,
                        cfg.following_error_window_rad);
          latch_fault(node_name(*n) + buf);
        } catch (...) {
        }
      }
    }
    if (cycle_open &&
        std::all_of(nodes.begin(), nodes.end(), [](const Node& x) { return x.got || !x.pdo_on; })) {
      cycle_open = false;
      tpdo_sets.fetch_add(1, std::memory_order_relaxed);
      round_trips.add(to_seconds(received - sync_time));
      publish(received);
    }
  }

  void publish(Duration now) noexcept {
    JointState s;
    s.count = nodes.size();
    const double dt = have_set ? to_seconds(now - last_set_time) : 0.0;
    bool ok = true;
    for (auto& n : nodes) {
      const double q = counts_to_rad(cfg.joints[n.joint], n.cpr, n.actual);
      s.position_rad[n.joint] = q;
      s.velocity_rad_s[n.joint] = dt > 0.0 ? (q - n.prev_pos_rad) / dt : 0.0;
      n.prev_pos_rad = q;
      ok = ok && n.have_tpdo && to_seconds(now - n.tpdo_time) <= cfg.stale_state_timeout_s;
    }
    last_set_time = now;
    have_set = true;
    s.t_s = to_seconds(clock->now());
    s.seq = ++seq;
    s.ok = ok;
    measured.publish(s);
  }

  void on_emcy(const Emcy& e) override {
    Node* n = find(e.node);
    if (n == nullptr) return;
    emcy_received.fetch_add(1, std::memory_order_relaxed);
    const std::string text = node_name(*n) + ": EMCY " + hex(e.error_code, 4) + " " +
                             emcy_code_meaning(e.error_code) +
                             " (error register: " + describe_error_register(e.error_register) + ")";
    if (e.error_code == 0) {
      log(kLogNotice, text);
      return;
    }
    if (n->booting) {
      log(kLogWarning, text + " during boot");
      return;
    }
    n->drive_fault = true;
    latch_fault(text);
  }

  void on_heartbeat_lost(std::uint8_t node, Clock::Duration silent) override {
    const double silent_s = to_seconds(silent);
    Node* n = find(node);
    if (n == nullptr) return;
    n->needs_boot = true;
    latch_fault(node_name(*n) + ": heartbeat lost (none for " + seconds_text(silent_s) + ")");
  }

  void on_boot_up(std::uint8_t node) override {
    Node* n = find(node);
    if (n == nullptr || n->booting) return;
    if (state.load() == DeviceState::kUnconfigured) return;
    n->needs_boot = true;
    n->pdo_on = false;
    latch_fault(node_name(*n) +
                ": unexpected boot-up (the node restarted and lost its configuration)");
  }

  void on_error_frame(const can::ErrorFrame& e) override {
    error_frames.fetch_add(1, std::memory_order_relaxed);
    const std::string text = can::describe(e);
    if (e.bus_off) {
      bus_off = true;
      latch_fault("bus " + master.channel_name() + ": bus-off (" + text + ")");
    } else if (e.restarted) {
      log(kLogNotice, "bus " + master.channel_name() + ": controller restarted (" + text + ")");
    } else if (e.state() == can::BusState::kErrorPassive) {
      log(kLogWarning, "bus " + master.channel_name() + ": error passive (" + text + ")");
    } else {
      log(kLogInfo, "bus " + master.channel_name() + ": error frame (" + text + ")");
    }
  }

  void on_link_lost(std::error_code ec) override {
    link_lost = true;
    for (auto& n : nodes) n.needs_boot = true;
    latch_fault("bus " + master.channel_name() + ": link lost (" + ec.message() + ")");
  }

  // ---- lifecycle helpers (lifecycle thread) ----
  template <typename F>
  auto on_io(F&& f) {
    using R = decltype(f());
    if constexpr (std::is_void_v<R>) {
      master.run_on_io(std::forward<F>(f));
    } else {
      R r{};
      master.run_on_io([&] { r = f(); });
      return r;
    }
  }

  std::string start_master() {
    try {
      master.start(this);
    } catch (const std::exception& e) {
      return std::string("bus ") + cfg.bus + ": " + e.what();
    }
    link_lost = false;
    return {};
  }

  /// Boot steps 1-5 for the given joints. Empty: success.
  std::string boot(const std::vector<std::size_t>& js) {
    on_io([&] {
      for (auto j : js) {
        nodes[j].booting = true;
        nodes[j].pdo_on = false;
        nodes[j].have_tpdo = false;
      }
    });
    for (auto j : js) master.watch_heartbeat(nodes[j].id, Clock::Duration::zero());
    master.set_heartbeat_producer(true);
    std::vector<std::size_t> pending = js;
    for (int attempt = 1; attempt <= cfg.boot_attempts && !pending.empty(); ++attempt) {
      std::vector<std::uint32_t> since;
      for (auto j : pending) {
        since.push_back(master.boot_count(nodes[j].id));
        if (auto ec = master.nmt(NmtCommand::kResetCommunication, nodes[j].id)) {
          return "bus " + cfg.bus + ": NMT reset communication to node " +
                 std::to_string(nodes[j].id) + " not sent: " + ec.message();
        }
      }
      const auto deadline = clock->now() + from_seconds(cfg.boot_timeout_s);
      std::vector<std::size_t> still;
      for (std::size_t k = 0; k < pending.size(); ++k) {
        const auto left = std::max(Duration::zero(), deadline - clock->now());
        if (!master.wait_boot_up(nodes[pending[k]].id, since[k], left)) still.push_back(pending[k]);
      }
      for (auto j : still) {
        log(kLogWarning, node_name(nodes[j]) + ": no boot-up within " +
                             seconds_text(cfg.boot_timeout_s) + " (attempt " +
                             std::to_string(attempt) + " of " + std::to_string(cfg.boot_attempts) +
                             ")");
      }
      pending = still;
    }
    if (!pending.empty()) {
      std::string s;
      on_io([&] {
        for (auto j : pending) nodes[j].needs_boot = true;
      });
      for (auto j : pending) {
        s += (s.empty() ? "" : "; ") + std::string("node ") + std::to_string(nodes[j].id) +
             ": no boot-up after " + std::to_string(cfg.boot_attempts) + " attempts";
      }
      return s;
    }
    for (auto j : js) {
      if (auto s = configure_node(nodes[j]); !s.empty()) {
        on_io([&] { nodes[j].needs_boot = true; });
        return s;
      }
    }
    on_io([&] {
      for (auto j : js) {
        nodes[j].booting = false;
        nodes[j].needs_boot = false;
        nodes[j].drive_fault = false;
        nodes[j].following_fault = false;
      }
    });
    for (auto j : js) master.watch_heartbeat(nodes[j].id, from_seconds(cfg.heartbeat_timeout_s));
    return {};
  }

  /// SDO part of the boot of one node (device checks, PDO mapping, heartbeats, mode).
  std::string configure_node(Node& n) {
    const std::uint8_t id = n.id;
    SdoResult r = master.sdo_upload(id, kObjDeviceType, 0);
    if (!r.ok) return r.error;
    const std::uint32_t device_type = r.u32();
    if (auto why = check_device_type(id, device_type); !why.empty()) return why;
    r = master.sdo_upload(id, kObjIdentity, 1);
    if (!r.ok) return r.error;
    const std::uint32_t vendor = r.u32();
    r = master.sdo_upload(id, kObjIdentity, 2);
    if (!r.ok) return r.error;
    const std::uint32_t product = r.u32();
    r = master.sdo_upload(id, cia402::kSupportedDriveModes, 0);
    if (!r.ok) return r.error;
    const std::uint32_t modes = r.u32();
    const auto mode = drive_mode(cfg.mode);
    if (auto why = check_drive_modes(id, modes, mode); !why.empty()) return why;
    n.info = "node " + std::to_string(id) + ": vendor " + hex(vendor, 8) + " product " +
             hex(product, 8) + " device type " + hex(device_type, 8) + " drive modes " +
             hex(modes, 8);
    log(kLogInfo, n.info);

    for (const auto& x : drive_setup_writes(cfg, id)) {
      std::vector<std::uint8_t> data(x.size);
      for (std::size_t i = 0; i < x.size; ++i)
        data[i] = static_cast<std::uint8_t>(x.value >> (8 * i));
      r = master.sdo_download(id, x.index, x.sub, std::move(data));
      if (!r.ok) return r.error;
    }
    r = master.sdo_upload(id, cia402::kModesOfOperationDisplay, 0);
    if (!r.ok) return r.error;
    return check_mode_display(id, r.u32(), mode);
  }

  /// Steps 6-7 for the given joints: NMT start, seed from 0x6064, PDOs on (walk starts at the
  /// next SYNC). Empty: success.
  std::string start_nodes(const std::vector<std::size_t>& js) {
    for (auto j : js) {
      if (auto ec = master.nmt(NmtCommand::kStart, nodes[j].id)) {
        return "bus " + cfg.bus + ": NMT start to node " + std::to_string(nodes[j].id) +
               " not sent: " + ec.message();
      }
    }
    for (auto j : js) {
      const SdoResult r = master.sdo_upload(nodes[j].id, cia402::kPositionActualValue, 0);
      if (!r.ok) return r.error;
      const std::int32_t actual = r.i32();
      const auto& jc = cfg.joints[j];
      const double q = counts_to_rad(jc, nodes[j].cpr, actual);
      if (q < jc.lower_rad || q > jc.upper_rad) {
        log(kLogWarning, node_name(nodes[j]) + " is at " + std::to_string(q) +
                             " rad, outside its limits; the first command moves it inside");
      }
      on_io([&] {
        auto& n = nodes[j];
        n.actual = actual;
        n.target = actual;
        n.hold_target = actual;
        n.axis.seed(actual);
        n.have_tpdo = false;
        n.pdo_on = true;
      });
    }
    master.set_sync(true);
    return {};
  }

  /// Sets the wanted state of `js` and waits until they are all in it. Empty: success.
  std::string walk(const std::vector<std::size_t>& js, State want) {
    const auto t0 = clock->now();
    // A node counts as there only from its second TPDO1 after this point: what arrived before
    // may predate an EMCY we are reacting to (the drive's Fault shows in the next TPDO).
    std::vector<std::uint64_t> start_count(js.size());
    on_io([&] {
      for (std::size_t k = 0; k < js.size(); ++k) start_count[k] = nodes[js[k]].tpdo_count;
      for (auto j : js) {
        nodes[j].axis.set_want(want);
        nodes[j].state_since = clock->now();
        nodes[j].last_state =
            nodes[j].have_tpdo ? cia402::decode_state(nodes[j].sw) : State::kUnknown;
      }
    });
    const auto step = from_seconds(cfg.state_step_timeout_s);
    while (true) {
      struct Snap {
        State st;
        std::uint16_t sw;
        bool have;
        Duration since;
        std::uint64_t count;
      };
      std::vector<Snap> snap;
      on_io([&] {
        for (auto j : js) {
          const auto& n = nodes[j];
          snap.push_back({n.have_tpdo ? cia402::decode_state(n.sw) : State::kUnknown, n.sw,
                          n.have_tpdo, n.state_since, n.tpdo_count});
        }
      });
      bool all = true;
      const auto now = clock->now();
      for (std::size_t k = 0; k < js.size(); ++k) {
        if (snap[k].have && snap[k].st == want && snap[k].count >= start_count[k] + 2) continue;
        all = false;
        if (now - snap[k].since > step) {
          const Node& n = nodes[js[k]];
          if (!snap[k].have) {
            return node_name(n) + ": no TPDO1 (statusword, position) within " +
                   seconds_text(cfg.state_step_timeout_s) + " on the way to " +
                   cia402::to_string(want);
          }
          return node_name(n) + ": stuck in " + cia402::to_string(snap[k].st) + " (statusword " +
                 hex(snap[k].sw, 4) + ") on the way to " + cia402::to_string(want);
        }
      }
      if (all) break;
      if (has_faults()) return last_error();
      if (now - t0 > step * 8)
        return "state machine walk to " + std::string(cia402::to_string(want)) + " timed out";
      // How often the states are looked at; on the arm's clock as the step timeouts, so that
      // on a ManualClock the walk looks again only when time moves.
      pause(std::chrono::milliseconds(1));
    }
    return {};
  }

  /// Waits `d` on the arm's clock (lifecycle thread): a Timer on lifecycle_io, which this
  /// thread runs until the timer has fired (on SteadyClock a steady_timer, as a sleep).
  void pause(Duration d) {
    Timer timer(lifecycle_io, *clock);
    bool fired = false;
    timer.expires_after(d);
    timer.async_wait([&fired](std::error_code) { fired = true; });
    // A ManualClock's wait is no Asio work: keep run_one() waiting for its handler.
    auto work = boost::asio::make_work_guard(lifecycle_io);
    lifecycle_io.restart();
    while (!fired) lifecycle_io.run_one();
  }

  std::vector<std::size_t> all_joints() const {
    std::vector<std::size_t> v(nodes.size());
    for (std::size_t j = 0; j < v.size(); ++j) v[j] = j;
    return v;
  }

  std::error_code fail_setup(const std::string& s, std::errc e = std::errc::io_error) {
    set_error(s);
    log(kLogError, s);
    return std::make_error_code(e);
  }

  // ---- lifecycle hooks (lifecycle thread) ----
  std::error_code on_configure() override {
    clear_faults_and_error();
    if (auto s = start_master(); !s.empty()) return fail_setup(s, std::errc::no_such_device);
    const auto t0 = clock->now();
    if (auto s = boot(all_joints()); !s.empty()) {
      master.stop();
      return fail_setup(s, std::errc::no_such_device);
    }
    boot_time_s = to_seconds(clock->now() - t0);
    log(kLogInfo,
        "configured " + std::to_string(nodes.size()) + " nodes in " + seconds_text(boot_time_s));
    return {};
  }

  std::error_code on_activate() override {
    const auto t0 = clock->now();
    if (auto s = start_nodes(all_joints()); !s.empty()) {
      latch_fault(s);
      return std::make_error_code(std::errc::io_error);
    }
    if (auto s = walk(all_joints(), State::kOperationEnabled); !s.empty()) {
      latch_fault(s);
      return std::make_error_code(std::errc::io_error);
    }
    enable_time_s = to_seconds(clock->now() - t0);
    start_cyclic();
    return {};
  }
  void on_active() override {
    log(kLogInfo, "active: " + std::string(to_string(cfg.mode)) + ", Operation enabled in " +
                      seconds_text(enable_time_s) + ", holding the present position");
  }

  std::error_code on_deactivate() override {
    cyclic_active = false;
    active_since_s = 1e300;
    if (state != DeviceState::kActive) return {};
    std::string s = walk(all_joints(), State::kSwitchedOn);
    if (s.empty()) s = walk(all_joints(), State::kReadyToSwitchOn);
    if (!s.empty()) {
      latch_fault(s);
      return std::make_error_code(std::errc::io_error);
    }
    return {};
  }
  void on_inactive() override { log(kLogInfo, "inactive: drives disabled (Ready to switch on)"); }

  void on_cleanup() override {
    cyclic_active = false;
    if (!master.running()) return;
    if (!link_lost) {
      // Drives disabled first, then their consumer of our heartbeat off, pre-operational,
      // and only then our heartbeat stops.
      (void)walk(all_joints(), State::kReadyToSwitchOn);
      for (const auto& n : nodes) {
        const auto r = master.sdo_download_u32(n.id, kObjConsumerHeartbeatTime, 1, 0);
        if (!r.ok) log(kLogWarning, r.error);
      }
      for (const auto& n : nodes) (void)master.nmt(NmtCommand::kEnterPreOperational, n.id);
    }
    master.set_sync(false);
    master.set_heartbeat_producer(false);
    master.stop();
  }

  std::error_code on_reset(bool reactivate) override;

  void start_cyclic() {
    on_io([&] {
      have_command = false;
      holding = true;
      for (auto& n : nodes) n.hold_target = n.actual;
    });
    active_since_s = to_seconds(clock->now());
    cyclic_active = true;
  }
};

// ------------------------------------------------------------------------------------------

CanopenArm::CanopenArm(CanopenArmConfig config) {
  validate(config);
  impl_ = std::make_unique<Impl>(std::move(config));
}

CanopenArm::~CanopenArm() { impl_->master.stop(); }

std::error_code CanopenArm::configure() { return impl_->configure(); }
std::error_code CanopenArm::activate() { return impl_->activate(); }
std::error_code CanopenArm::deactivate() { return impl_->deactivate(); }
std::error_code CanopenArm::cleanup() { return impl_->cleanup(); }
std::error_code CanopenArm::reset() { return impl_->reset(); }

std::error_code CanopenArm::Impl::on_reset(bool reactivate) {
  auto& d = *this;
  d.cyclic_active = false;
  if (d.link_lost || !d.master.running()) {
    d.master.stop();
    if (auto s = d.start_master(); !s.empty()) {
      d.latch_fault(s);
      return std::make_error_code(std::errc::no_such_device);
    }
    d.on_io([&] {
      for (auto& n : d.nodes) n.needs_boot = true;
    });
  }
  d.bus_off = false;
  std::vector<std::size_t> reboot, faulted;
  d.on_io([&] {
    for (auto& n : d.nodes) {
      const State st = cia402::decode_state(n.sw);
      if (n.needs_boot) {
        reboot.push_back(n.joint);
      } else if (n.drive_fault || st == State::kFault || st == State::kFaultReactionActive) {
        faulted.push_back(n.joint);
        n.axis.allow_fault_reset(true);
      }
      n.drive_fault = false;
      n.following_fault = false;
    }
  });
  d.clear_faults_and_error();
  std::string s;
  if (!reboot.empty()) {
    s = d.boot(reboot);
    if (s.empty() && reactivate) s = d.start_nodes(reboot);
  }
  if (s.empty()) {
    const State want = reactivate ? State::kOperationEnabled : State::kSwitchOnDisabled;
    std::vector<std::size_t> walking;
    d.on_io([&] {
      for (const auto& n : d.nodes) {
        if (reactivate || n.pdo_on) walking.push_back(n.joint);
      }
    });
    s = d.walk(walking, want);
  }
  d.on_io([&] {
    for (auto& n : d.nodes) n.axis.allow_fault_reset(false);
  });
  if (!s.empty()) {
    d.latch_fault(s);
    return std::make_error_code(std::errc::io_error);
  }
  d.clear_faults_and_error();
  if (reactivate) {
    d.start_cyclic();
    d.state = DeviceState::kActive;
  } else {
    d.state = DeviceState::kInactive;
  }
  d.log(kLogNotice, "reset done: " + std::to_string(reboot.size()) + " node(s) booted again, " +
                        std::to_string(faulted.size()) + " fault reset(s)");
  return {};
}

DeviceState CanopenArm::state() const noexcept { return impl_->state; }
std::string CanopenArm::last_error() const { return impl_->last_error(); }
std::size_t CanopenArm::joint_count() const noexcept { return impl_->nodes.size(); }

bool CanopenArm::read(JointState& out) noexcept {
  auto& d = *impl_;
  (void)d.measured.take(d.tracker_view);
  out = d.tracker_view;
  if (d.state != DeviceState::kActive) out.ok = false;
  if (to_seconds(d.clock->now()) - out.t_s > d.cfg.stale_state_timeout_s) out.ok = false;
  return out.ok;
}

bool CanopenArm::write(const JointCommand& cmd) noexcept {
  auto& d = *impl_;
  if (d.state != DeviceState::kActive || cmd.count != d.nodes.size()) return false;
  for (std::size_t j = 0; j < cmd.count; ++j) {
    if (!std::isfinite(cmd.position_rad[j])) return false;
  }
  d.commanded.publish(Impl::TimedCommand{cmd, to_seconds(d.clock->now())});
  return true;
}

CanopenArmStats CanopenArm::stats() const {
  const auto& d = *impl_;
  CanopenArmStats s;
  const SyncStats ss = d.master.sync_stats();
  s.syncs = ss.syncs;
  s.sync_overruns = ss.overruns;
  s.tpdo_sets = d.tpdo_sets.load();
  s.incomplete_sets = d.incomplete_sets.load();
  s.write_refused = d.rpdo_refused.load() + ss.refused;
  s.sdo_transfers = d.master.sdo_transfers();
  s.sdo_retries = d.master.sdo_retries();
  s.emcy_received = d.emcy_received.load();
  s.error_frames = d.error_frames.load();
  s.clamped_commands = d.clamped.load();
  s.stale_holds = d.stale_holds.load();
  s.internal_limits = d.internal_limits.load();
  s.sync_period_mean_s = ss.mean_s;
  s.sync_period_p50_s = ss.p50_s;
  s.sync_period_p99_s = ss.p99_s;
  s.sync_period_max_s = ss.max_s;
  s.sync_jitter_p99_s = ss.jitter_p99_s;
  const std::vector<double> round_trips_s = d.round_trips.snapshot();
  if (!round_trips_s.empty()) {
    s.round_trip_p50_s = percentile(round_trips_s, 0.5);
    s.round_trip_p99_s = percentile(round_trips_s, 0.99);
    s.round_trip_max_s = *std::max_element(round_trips_s.begin(), round_trips_s.end());
  }
  s.boot_time_s = d.boot_time_s;
  s.enable_time_s = d.enable_time_s;
  return s;
}

std::vector<CanopenDriveStatus> CanopenArm::drive_status() const {
  auto& d = *impl_;
  std::vector<CanopenDriveStatus> v;
  d.master.run_on_io([&] {
    for (const auto& n : d.nodes) {
      CanopenDriveStatus s;
      s.node_id = n.id;
      s.statusword = n.sw;
      s.state = n.have_tpdo ? cia402::decode_state(n.sw) : State::kUnknown;
      s.controlword = n.axis.controlword();
      s.actual_counts = n.actual;
      s.target_counts =
          d.cfg.mode == CanopenMode::kProfilePosition ? n.axis.set_point_counts() : n.target;
      s.drive_fault = n.drive_fault;
      s.needs_boot = n.needs_boot;
      s.target_reached = (n.sw & cia402::kSwTargetReached) != 0;
      v.push_back(s);
    }
  });
  for (auto& s : v) s.nmt = d.master.node_state(s.node_id);
  return v;
}

std::vector<std::string> CanopenArm::node_info() const {
  std::vector<std::string> v;
  for (const auto& n : impl_->nodes) v.push_back(n.info);
  return v;
}

std::unique_ptr<Arm> make_canopen_arm(CanopenArmConfig config) {
  return std::make_unique<CanopenArm>(std::move(config));
}

}  // namespace contourd::drivers::canopen
