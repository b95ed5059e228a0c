// The emulated cell: the ODE cell stepped in real time, the device servers on pseudo-terminals,
// the fault switches, and `contour-sim emulate`.
#include <fcntl.h>
#include <linux/can/error.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/stat.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <deque>
#include <filesystem>
#include <mutex>
#include <random>
#include <stdexcept>
#include <thread>

#include "contourd/drivers/can/error_frame.hpp"
#include "contourd/drivers/dynamixel/protocol.hpp"
#include "contourd/sim/emulator.hpp"
#include "emulate_can.hpp"
#include "emulate_devices.hpp"

namespace contourd::sim {

using detail::Frame;

namespace {

namespace fs = std::filesystem;
using SteadyTime = std::chrono::steady_clock;

constexpr double kWorldStepS = 0.001;
constexpr double kSpinS = 0.003;

/// One emulated serial line: a pty whose slave is linked at `link_path`.
struct Line {
  std::string what;
  std::string link_path;
  int master = -1;
  int slave = -1;
  std::string slave_name;
  bool down = false;          // hung up, waiting to come back
  double back_at_s = 0.0;
  double drop_p = 0.0;
  /// Pacing: seconds per byte on the wire (10 bits / baud; 0 = the pty's memory speed), when the
  /// half-duplex line is free again, and replies waiting for their time.
  double byte_s = 0.0;
  double line_free_s = 0.0;
  std::deque<std::pair<double, std::vector<std::uint8_t>>> queued;
  double corrupt_p = 0.0;
  std::vector<std::uint8_t> out;

  [[nodiscard]] bool enabled() const { return !link_path.empty(); }

  void create() {
    char name[256] = {};
    if (::openpty(&master, &slave, name, nullptr, nullptr) != 0) {
      throw std::runtime_error(what + ": openpty failed: " + std::strerror(errno));
    }
    slave_name = name;
    ::termios t{};
    ::tcgetattr(slave, &t);
    ::cfmakeraw(&t);
    ::tcsetattr(slave, TCSANOW, &t);
    ::fcntl(master, F_SETFL, ::fcntl(master, F_GETFL) | O_NONBLOCK);
    ::fcntl(master, F_SETFD, FD_CLOEXEC);
    ::fcntl(slave, F_SETFD, FD_CLOEXEC);
    // Point the link at the new slave atomically (a driver reconnecting never sees it missing
    // once it has come back).
    const std::string tmp = link_path + ".tmp" + std::to_string(::getpid());
    ::unlink(tmp.c_str());
    if (::symlink(slave_name.c_str(), tmp.c_str()) != 0 || ::rename(tmp.c_str(), link_path.c_str()) != 0) {
      const std::string err = std::strerror(errno);
      destroy();
      throw std::runtime_error(what + ": cannot link " + link_path + " -> " + slave_name + ": " + err);
    }
    down = false;
    out.clear();
  }

  /// Closes the pty (the driver's reads fail with EIO) and removes the link.
  void destroy() noexcept {
    if (master >= 0) ::close(master);
    if (slave >= 0) ::close(slave);
    master = slave = -1;
    queued.clear();
    line_free_s = 0.0;
    if (!link_path.empty()) {
      std::error_code ec;
      if (fs::is_symlink(fs::symlink_status(link_path, ec))) fs::remove(link_path, ec);
    }
  }
};

struct FaultError : std::invalid_argument {
  using std::invalid_argument::invalid_argument;
};

double parse_number(const std::string& name, const std::string& v) {
  try {
    std::size_t used = 0;
    const double d = std::stod(v, &used);
    if (used != v.size() || !std::isfinite(d)) throw std::invalid_argument(v);
    return d;
  } catch (const std::exception&) {
    throw FaultError("fault " + name + ": not a number: '" + v + "'");
  }
}

double parse_probability(const std::string& name, const std::string& v) {
  const double p = v.empty() ? 0.0 : parse_number(name, v);
  if (p < 0.0 || p > 1.0) throw FaultError("fault " + name + ": probability must be 0..1, not " + v);
  return p;
}

std::uint8_t parse_id(const std::string& name, const std::string& v) {
  const double d = parse_number(name, v);
  if (d < 0 || d > drivers::dynamixel::kMaxId || d != std::floor(d)) {
    throw FaultError("fault " + name + ": servo ID must be 0..252, not " + v);
  }
  return static_cast<std::uint8_t>(d);
}

/// "on"/""/"1" -> true, "off"/"0" -> false.
bool parse_switch(const std::string& name, const std::string& v) {
  if (v.empty() || v == "on" || v == "1") return true;
  if (v == "off" || v == "0") return false;
  throw FaultError("fault " + name + ": expected on or off, not '" + v + "'");
}

std::uint8_t parse_node(const std::string& name, const std::string& v) {
  const double d = parse_number(name, v);
  if (d < 1 || d > 127 || d != std::floor(d)) throw FaultError("fault " + name + ": node ID must be 1..127, not " + v);
  return static_cast<std::uint8_t>(d);
}

/// An unsigned integer in C notation (0x8611, 33297), at most `max`.
std::uint32_t parse_code(const std::string& name, const std::string& v, std::uint32_t max) {
  try {
    std::size_t used = 0;
    const unsigned long c = std::stoul(v, &used, 0);
    if (used != v.size() || c > max || v.empty() || v[0] == '-') throw std::invalid_argument(v);
    return static_cast<std::uint32_t>(c);
  } catch (const std::exception&) {
    char buf[16];
    std::snprintf(buf, sizeof buf, "0x%X", max);
    throw FaultError("fault " + name + ": expected a number 0.." + buf + " (hex 0x... or decimal), not '" + v + "'");
  }
}

/// "1-5", or "1,3,4" when the IDs do not run.
std::string node_list(const std::vector<EmulatedDrive>& drives) {
  bool run = !drives.empty();
  for (std::size_t i = 1; i < drives.size(); ++i) run = run && drives[i].node_id == drives[i - 1].node_id + 1;
  if (run && drives.size() > 1) {
    return std::to_string(drives.front().node_id) + "-" + std::to_string(drives.back().node_id);
  }
  std::string s;
  for (const auto& d : drives) {
    if (!s.empty()) s += ',';
    s += std::to_string(d.node_id);
  }
  return s;
}

std::uint8_t hardware_error_bits(const std::string& name, const std::string& kind) {
  namespace d = drivers::dynamixel;
  if (kind == "overload") return d::kHwOverload;
  if (kind == "overheating") return d::kHwOverheating;
  if (kind == "voltage") return d::kHwInputVoltage;
  if (kind == "encoder") return d::kHwMotorEncoder;
  if (kind == "shock") return d::kHwElectricalShock;
  throw FaultError("fault " + name + ": unknown hardware error '" + kind +
                   "' (overload, overheating, voltage, encoder, shock)");
}

}  // namespace

struct CellEmulator::Impl {
  explicit Impl(EmulatorOptions o) : opt(std::move(o)), rng(opt.fault_seed) {
    const bool can = !opt.can_bus_path.empty();
    if (opt.arm_link.empty() && opt.force_link.empty() && !can) {
      throw std::invalid_argument("emulator: neither an arm link, a force link nor a CAN bus is given");
    }
    if (can && opt.canopen_arm && !opt.arm_link.empty()) {
      throw std::invalid_argument("emulator: one arm at a time: a Dynamixel chain at " + opt.arm_link +
                                  " and CANopen drives on " + opt.can_bus_path);
    }
    if (!can && opt.ati_can) throw std::invalid_argument("emulator: the ATI CAN box needs a CAN bus (can_bus_path)");
    if (opt.ati_can && opt.ati_base_id > drivers::ati::kMaxBaseId) {
      throw std::invalid_argument("emulator: ATI base ID " + std::to_string(opt.ati_base_id) + " is over 0x7F9");
    }
    if (opt.ati_can && !(opt.ati_counts_per_force > 0.0 && opt.ati_counts_per_torque > 0.0)) {
      throw std::invalid_argument("emulator: ATI counts per force and per torque must be > 0");
    }
    if (!(opt.force_stream_rate_hz > 0.0)) throw std::invalid_argument("emulator: force_stream_rate_hz must be > 0");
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
      throw std::invalid_argument("emulator: " + std::to_string(opt.servos.size()) + " servos for " +
                                  std::to_string(joints.size()) + " joints");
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
        throw std::invalid_argument("emulator: " + std::to_string(opt.can_drives.size()) + " CAN drives for " +
                                    std::to_string(joints.size()) + " joints");
      }
      canopen = std::make_unique<detail::CanopenServer>(opt.can_drives, joints);
    }
    if (opt.ati_can) {
      ati = std::make_unique<detail::AtiServer>(opt.ati_base_id, opt.ati_counts_per_force, opt.ati_counts_per_torque);
    }
    ft = std::make_unique<detail::Ft300Server>(opt.force_power_up_stream, opt.force_stream_rate_hz);
    if (auto ec = cell->arm().configure(); ec) throw std::runtime_error("emulator: sim arm: " + ec.message());
    if (auto ec = cell->arm().activate(); ec) throw std::runtime_error("emulator: sim arm: " + ec.message());
    if (auto ec = cell->force_sensor().configure(); ec) throw std::runtime_error("emulator: sim force: " + ec.message());
    if (auto ec = cell->force_sensor().activate(); ec) throw std::runtime_error("emulator: sim force: " + ec.message());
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
      if (opt.can_bitrate > 0) bit_s = 1.0 / opt.can_bitrate;
      try {
        hub = std::make_unique<detail::CanHub>(opt.can_bus_path);
      } catch (...) {
        arm.destroy();
        force.destroy();
        throw;
      }
      if (canopen) log("arm: canopen unix:" + opt.can_bus_path + " (nodes " + node_list(opt.can_drives) + ")");
      if (ati) log("force: ati-can on unix:" + opt.can_bus_path);
    }
    if (!opt.control_fifo.empty()) open_fifo();
    // One step so the accessors and the first replies have a state.
    step_world();
  }

  ~Impl() {
    arm.destroy();
    force.destroy();
    if (fifo_fd >= 0) ::close(fifo_fd);
    if (fifo_keep_fd >= 0) ::close(fifo_keep_fd);
    if (!opt.control_fifo.empty()) ::unlink(opt.control_fifo.c_str());
  }

  void log(const std::string& line) const {
    if (opt.log) opt.log(line);
  }

  void open_fifo() {
    ::unlink(opt.control_fifo.c_str());
    if (::mkfifo(opt.control_fifo.c_str(), 0600) != 0) {
      throw std::runtime_error("emulator: cannot create control FIFO " + opt.control_fifo + ": " + std::strerror(errno));
    }
    fifo_fd = ::open(opt.control_fifo.c_str(), O_RDONLY | O_NONBLOCK | O_CLOEXEC);
    // Hold a writer ourselves so the FIFO does not report hang-up between writers.
    fifo_keep_fd = ::open(opt.control_fifo.c_str(), O_WRONLY | O_NONBLOCK | O_CLOEXEC);
    if (fifo_fd < 0 || fifo_keep_fd < 0) {
      throw std::runtime_error("emulator: cannot open control FIFO " + opt.control_fifo + ": " + std::strerror(errno));
    }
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
      canopen->step(kWorldStepS, can_out);
    } else {
      dxl->update_present(js);
    }
    drivers::ForceReading f;
    if (cell->force_sensor().read(f)) {
      ft->set_reading(f);
      if (ati) ati->set_reading(f);
    }
    if (ati) ati->sample();
    std::lock_guard lock(mutex);
    q_rad.assign(js.position_rad.begin(), js.position_rad.begin() + static_cast<std::ptrdiff_t>(js.count));
    force_n = Vec3{f.fx_n, f.fy_n, f.fz_n};
    ++counters.world_steps;
  }

  // ---- the wire ----
  /// Writes `bytes` to the master now, through the drop/corrupt switches.
  void transmit(Line& l, std::vector<std::uint8_t>& bytes) {
    if (l.master < 0) {
      bytes.clear();
      return;
    }
    std::uniform_real_distribution<double> u(0.0, 1.0);
    std::size_t k = 0;
    for (const auto b : bytes) {
      if (l.drop_p > 0.0 && u(rng) < l.drop_p) continue;
      std::uint8_t v = b;
      if (l.corrupt_p > 0.0 && u(rng) < l.corrupt_p) v ^= static_cast<std::uint8_t>(1u << (rng() % 8));
      bytes[k++] = v;
    }
    bytes.resize(k);
    std::size_t off = 0;
    while (off < bytes.size()) {
      const ssize_t w = ::write(l.master, bytes.data() + off, bytes.size() - off);
      if (w <= 0) break;  // EAGAIN: nobody drains the line, the rest is lost as on a wire
      off += static_cast<std::size_t>(w);
    }
    bytes.clear();
  }

  /// Sends what the device has to say: now, or (paced) when the line would have carried it,
  /// after `delay_s` (the servos' return delay).
  void send(Line& l, double now_s, double delay_s = 0.0) {
    if (l.out.empty()) return;
    if (l.byte_s <= 0.0) {
      transmit(l, l.out);
      return;
    }
    const double done_s = std::max(now_s, l.line_free_s) + delay_s + static_cast<double>(l.out.size()) * l.byte_s;
    l.line_free_s = done_s;
    l.queued.emplace_back(done_s, std::move(l.out));
    l.out.clear();
  }

  void transmit_due(Line& l, double now_s) {
    while (!l.queued.empty() && l.queued.front().first <= now_s) {
      transmit(l, l.queued.front().second);
      l.queued.pop_front();
    }
  }

  void hang_up(Line& l, double back_after_s, double now_s) {
    if (!l.enabled() || l.down) return;
    l.destroy();
    l.down = true;
    l.back_at_s = now_s + back_after_s;
    log(l.what + ": hung up; back in " + std::to_string(back_after_s) + " s");
  }

  void come_back(Line& l, double now_s) {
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
  /// Parses a fault line into an action run by the serving thread.
  std::function<void(double)> parse_fault(std::string_view text) {
    std::string line(text);
    while (!line.empty() && (line.back() == '\n' || line.back() == '\r' || line.back() == ' ')) line.pop_back();
    while (!line.empty() && line.front() == ' ') line.erase(0, 1);
    const auto eq = line.find('=');
    const std::string name = line.substr(0, eq);
    const std::string v = eq == std::string::npos ? "" : line.substr(eq + 1);
    if (name == "clear") {
      return [this](double) {
        arm.drop_p = arm.corrupt_p = force.drop_p = force.corrupt_p = 0.0;
        dxl->clear_faults();
        ft->set_silent(false);
        ft->set_stream_stopped(false);
        ft->set_offset(0, 0, 0);
        can_drop_p = 0.0;
        if (bus_off) end_bus_off();
        if (canopen) canopen->clear_switches();
        if (ati) {
          ati->set_silent(false);
          ati->set_status(0);
          ati->set_offset(0, 0, 0);
        }
      };
    }
    if (name.rfind("can-", 0) == 0 || name.rfind("ati-", 0) == 0) return parse_can_fault(name, v);
    if (name == "arm-drop") {
      const double p = parse_probability(name, v);
      return [this, p](double) { arm.drop_p = p; };
    }
    if (name == "arm-corrupt") {
      const double p = parse_probability(name, v);
      return [this, p](double) { arm.corrupt_p = p; };
    }
    if (name == "force-drop") {
      const double p = parse_probability(name, v);
      return [this, p](double) { force.drop_p = p; };
    }
    if (name == "force-corrupt") {
      const double p = parse_probability(name, v);
      return [this, p](double) { force.corrupt_p = p; };
    }
    if (name == "arm-silent") {
      if (v.empty() || v == "on" || v == "off") {
        const bool on = parse_switch(name, v);
        return [this, on](double) {
          dxl->set_silent_all(on);
          if (!on) {
            for (const auto& s : opt.servos) dxl->set_silent(s.id, false);
          }
        };
      }
      const auto id = parse_id(name, v);
      return [this, id](double) { dxl->set_silent(id, true); };
    }
    if (name == "arm-hangup" || name == "force-hangup") {
      const double s = v.empty() ? opt.hangup_default_s : parse_number(name, v);
      if (s < 0) throw FaultError("fault " + name + ": seconds must be >= 0");
      Line& l = name == "arm-hangup" ? arm : force;
      if (!l.enabled()) throw FaultError("fault " + name + ": that emulator is not running");
      return [this, &l, s](double now_s) { hang_up(l, s, now_s); };
    }
    if (name == "servo-error" || name == "servo-status-error") {
      const auto colon = v.find(':');
      if (colon == std::string::npos) throw FaultError("fault " + name + ": expected ID:VALUE, not '" + v + "'");
      const auto id = parse_id(name, v.substr(0, colon));
      const std::string what = v.substr(colon + 1);
      if (name == "servo-error") {
        const auto bits = hardware_error_bits(name, what);
        return [this, id, bits](double) { dxl->raise_hardware_error(id, bits); };
      }
      const double num = parse_number(name, what);
      if (num < 0 || num > 0x7F || num != std::floor(num)) throw FaultError("fault " + name + ": error number 0..127");
      return [this, id, num](double) { dxl->set_status_error(id, static_cast<std::uint8_t>(num)); };
    }
    if (name == "force-silent") {
      const bool on = parse_switch(name, v);
      return [this, on](double) { ft->set_silent(on); };
    }
    if (name == "force-stream-stop") {
      const bool on = parse_switch(name, v);
      return [this, on](double) { ft->set_stream_stopped(on); };
    }
    if (name == "force-offset") {
      double f[3] = {0, 0, 0};
      std::size_t start = 0;
      for (int i = 0; i < 3; ++i) {
        const auto comma = v.find(',', start);
        if ((comma == std::string::npos) != (i == 2)) throw FaultError("fault force-offset: expected FX,FY,FZ (N)");
        f[i] = parse_number(name, v.substr(start, comma == std::string::npos ? std::string::npos : comma - start));
        start = comma + 1;
      }
      return [this, f](double) { ft->set_offset(f[0], f[1], f[2]); };
    }
    throw FaultError("unknown fault switch '" + name +
                     "' (arm-drop, arm-corrupt, arm-silent, arm-hangup, servo-error, servo-status-error, "
                     "force-drop, force-corrupt, force-silent, force-hangup, force-stream-stop, force-offset, "
                     "can-heartbeat-stop, can-drive-fault, can-bus-off, can-drop, can-boot-late, can-silent, "
                     "ati-silent, ati-status, ati-offset, clear)");
  }

  std::array<double, 3> parse_offset(const std::string& name, const std::string& v) {
    std::array<double, 3> f{0, 0, 0};
    std::size_t start = 0;
    for (int i = 0; i < 3; ++i) {
      const auto comma = v.find(',', start);
      if ((comma == std::string::npos) != (i == 2)) throw FaultError("fault " + name + ": expected FX,FY,FZ (N)");
      f[i] = parse_number(name, v.substr(start, comma == std::string::npos ? std::string::npos : comma - start));
      start = comma + 1;
    }
    return f;
  }

  /// The CAN bus switches (notes/can-contract.md, sim/README.md).
  std::function<void(double)> parse_can_fault(const std::string& name, const std::string& v) {
    const bool is_ati = name.rfind("ati-", 0) == 0;
    const bool known = name == "can-heartbeat-stop" || name == "can-drive-fault" || name == "can-bus-off" ||
                       name == "can-drop" || name == "can-boot-late" || name == "can-silent" ||
                       name == "ati-silent" || name == "ati-status" || name == "ati-offset";
    if (!known) {
      throw FaultError("unknown fault switch '" + name +
                       "' (can-heartbeat-stop, can-drive-fault, can-bus-off, can-drop, can-boot-late, can-silent, "
                       "ati-silent, ati-status, ati-offset, clear)");
    }
    if (!hub) throw FaultError("fault " + name + ": no CAN bus is emulated (--arm canopen:unix:PATH)");
    if (is_ati) {
      if (!ati) throw FaultError("fault " + name + ": no ATI box is on the bus (--force ati-can)");
      if (name == "ati-silent") {
        const bool on = parse_switch(name, v);
        return [this, on](double) { ati->set_silent(on); };
      }
      if (name == "ati-status") {
        const auto bits = static_cast<std::uint16_t>(parse_code(name, v, 0xFFFF));
        return [this, bits](double) { ati->set_status(bits); };
      }
      const auto f = parse_offset(name, v);
      return [this, f](double) { ati->set_offset(f[0], f[1], f[2]); };
    }
    if (name == "can-drop") {
      const double p = parse_probability(name, v);
      return [this, p](double) { can_drop_p = p; };
    }
    if (name == "can-bus-off") {
      const double s = v.empty() ? 1.0 : parse_number(name, v);
      if (!(s > 0.0) || s > 3600.0) throw FaultError("fault can-bus-off: seconds must be > 0 (and at most 3600), not " + v);
      return [this, s](double now_s) { start_bus_off(now_s, s); };
    }
    if (!canopen) throw FaultError("fault " + name + ": no CANopen drives are on the bus");
    auto node_of = [&](const std::string& text) {
      const auto id = parse_node(name, text);
      if (!canopen->has_node(id)) {
        throw FaultError("fault " + name + ": no node " + text + " on the bus (nodes " + node_list(opt.can_drives) + ")");
      }
      return id;
    };
    if (name == "can-heartbeat-stop") {
      if (v == "off") return [this](double) {
        for (const auto& d : opt.can_drives) canopen->set_heartbeat_stopped(d.node_id, false);
      };
      const auto id = node_of(v);
      return [this, id](double) { canopen->set_heartbeat_stopped(id, true); };
    }
    if (name == "can-silent") {
      if (v == "off" || v == "on" || v == "all") {
        const bool on = v != "off";
        return [this, on](double) { canopen->set_all_silent(on); };
      }
      const auto id = node_of(v);
      return [this, id](double) { canopen->set_silent(id, true); };
    }
    const auto colon = v.find(':');
    if (colon == std::string::npos) {
      throw FaultError("fault " + name + ": expected " + (name == "can-drive-fault" ? "N:CODE" : "N:SECONDS") +
                       ", not '" + v + "'");
    }
    const auto id = node_of(v.substr(0, colon));
    const std::string what = v.substr(colon + 1);
    if (name == "can-drive-fault") {
      const auto code = static_cast<std::uint16_t>(parse_code(name, what, 0xFFFF));
      if (code == 0) throw FaultError("fault can-drive-fault: code 0x0000 means no error");
      return [this, id, code](double now_s) { canopen->raise_fault(id, code, now_s, can_out); };
    }
    const double s = parse_number(name, what);
    if (s < 0.0 || s > 3600.0) throw FaultError("fault can-boot-late: seconds must be 0..3600, not " + what);
    return [this, id, s](double) { canopen->set_boot_late(id, s); };
  }

  // ---- the CAN bus ----
  void start_bus_off(double now_s, double s) {
    if (!bus_off) hub->send_all(drivers::can::make_error_frame(CAN_ERR_BUSOFF));
    bus_off = true;
    bus_off_until_s = now_s + s;
    log("CAN bus off for " + std::to_string(s) + " s");
  }

  void end_bus_off() {
    bus_off = false;
    hub->send_all(drivers::can::make_error_frame(CAN_ERR_RESTARTED));
    log("CAN bus restarted");
  }

  bool lost_on_bus() {
    if (bus_off) return true;
    if (can_drop_p <= 0.0) return false;
    std::uniform_real_distribution<double> u(0.0, 1.0);
    return u(rng) < can_drop_p;
  }

  /// A frame leaves the wire: from a peer (`from` = its key) to every other peer and to the
  /// emulated nodes; from the nodes (`from` = 0) to every peer.
  void deliver(const Frame& f, int from, double now_s) {
    if (lost_on_bus()) {
      ++can_dropped;
      return;
    }
    if (from == 0) {
      hub->send_all(f);
      return;
    }
    hub->send_all(f, from);
    if (canopen) canopen->receive(f, now_s, can_out);
    if (ati) ati->receive(f, can_out);
  }

  /// Puts what the nodes said on the bus (at `t_s`: when it was said).
  void emit_can(double t_s) {
    for (const auto& f : can_out) {
      ++can_frames_out;
      if (bit_s > 0.0) bus_queue.push_back({f, 0, t_s});
      else deliver(f, 0, t_s);
    }
    can_out.clear();
  }

  /// A frame one peer put on the bus.
  void from_peer(const Frame& f, int key, double now_s) {
    if (f.is_error()) return;  // a controller does not transmit error frames
    if (bit_s > 0.0) {
      bus_queue.push_back({f, key, now_s});
      pace_peer(key);
    } else {
      deliver(f, key, now_s);
    }
  }

  /// Paced bus: a peer with kTxQueueFrames waiting is not read until the wire takes them.
  static constexpr std::size_t kTxQueueFrames = 16;
  void pace_peer(int key) {
    std::size_t waiting = 0;
    for (const auto& b : bus_queue) waiting += b.from == key;
    hub->set_paused(key, waiting >= kTxQueueFrames);
  }

  /// Bits a frame occupies on the wire, worst-case bit stuffing (11-bit: 47 + 8n + stuff bits
  /// over the 34 + 8n stuffed bits; 29-bit: 67 + 8n, over 54 + 8n).
  static int frame_bits(const Frame& f) noexcept {
    const int n = f.is_remote() ? 0 : std::min<int>(f.len, 8);
    return f.is_extended() ? 67 + 8 * n + (54 + 8 * n - 1) / 4 : 47 + 8 * n + (34 + 8 * n - 1) / 4;
  }
  /// Arbitration: lower wins; an 11-bit frame beats a 29-bit one with the same base ID.
  static std::uint32_t arbitration_key(const Frame& f) noexcept {
    return f.is_extended() ? ((f.arbitration_id() >> 18) << 1) | 1U : f.arbitration_id() << 1;
  }

  /// Paced bus: moves it on to `now_s` (frames leave the wire one after the other, the lowest
  /// identifier among those waiting first); returns when the frame on the wire is done.
  double pump(double now_s) {
    for (;;) {
      if (on_wire) {
        if (wire_done_s > now_s) return wire_done_s;
        on_wire = false;
        bus_free_s = wire_done_s;
        deliver(wire.f, wire.from, now_s);
        emit_can(wire_done_s);  // the nodes answer when the frame has arrived
      }
      if (bus_queue.empty()) return 1e300;
      double first_s = bus_queue.front().t_s;
      for (const auto& b : bus_queue) first_s = std::min(first_s, b.t_s);
      const double start_s = std::max(bus_free_s, first_s);
      std::size_t pick = bus_queue.size();
      for (std::size_t i = 0; i < bus_queue.size(); ++i) {
        if (bus_queue[i].t_s > start_s) continue;
        if (pick == bus_queue.size() || arbitration_key(bus_queue[i].f) < arbitration_key(bus_queue[pick].f)) pick = i;
      }
      wire = bus_queue[pick];
      bus_queue.erase(bus_queue.begin() + static_cast<std::ptrdiff_t>(pick));
      if (wire.from != 0) pace_peer(wire.from);
      on_wire = true;
      const double d = frame_bits(wire.f) * bit_s;
      wire_done_s = start_s + d;
      bus_busy_s += d;
    }
  }

  void apply(std::string_view line) {
    auto action = parse_fault(line);
    std::lock_guard lock(mutex);
    pending.push_back({std::string(line), std::move(action)});
  }

  void drain_faults(double now_s) {
    std::vector<std::pair<std::string, std::function<void(double)>>> todo;
    {
      std::lock_guard lock(mutex);
      todo.swap(pending);
    }
    for (auto& [line, action] : todo) {
      log("fault: " + line);
      action(now_s);
    }
  }

  void read_fifo() {
    std::array<char, 512> buf{};
    for (;;) {
      const ssize_t n = ::read(fifo_fd, buf.data(), buf.size());
      if (n <= 0) break;
      fifo_text.append(buf.data(), static_cast<std::size_t>(n));
    }
    std::size_t nl;
    while ((nl = fifo_text.find('\n')) != std::string::npos) {
      const std::string line = fifo_text.substr(0, nl);
      fifo_text.erase(0, nl + 1);
      if (line.empty()) continue;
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
    counters.modbus_requests = ft->requests;
    counters.stream_frames = ft->frames;
    counters.stream_starts = ft->starts;
    counters.stream_stops = ft->stops;
    if (hub) {
      counters.can_peers = hub->peers();
      counters.can_frames_in = hub->frames_in;
      counters.can_deliveries = hub->deliveries;
      counters.can_overruns = hub->overruns;
      counters.can_frames_out = can_frames_out;
      counters.can_dropped = can_dropped;
      counters.can_bus_busy_s = bus_busy_s;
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
  void serve(const std::atomic<bool>& stop_flag) {
    const auto t0 = SteadyTime::now();
    auto now_s = [&] { return std::chrono::duration<double>(SteadyTime::now() - t0).count(); };
    double world_s = 0.0;
    std::array<std::uint8_t, 1024> buf{};
    bool powered_up = false;
    double next_bus_s = 1e300;
    // A paced bus sleeps for a frame's time (100 us at 1 Mbit/s): no timer slack.
    if (bit_s > 0.0) ::prctl(PR_SET_TIMERSLACK, 1UL, 0UL, 0UL, 0UL);
    std::vector<pollfd> fds;
    std::vector<std::pair<Frame, int>> can_in;
    while (!stop_flag.load() && !stop.load()) {
      double t = now_s();
      drain_faults(t);
      if (!powered_up) {
        powered_up = true;
        if (canopen) canopen->power_up(t, can_out);
      }
      update_counters();
      int steps = 0;
      while (world_s <= t && steps < 20) {
        step_world();
        world_s += kWorldStepS;
        ++steps;
      }
      if (world_s < t - 0.050) world_s = t;  // fell behind (a loaded machine): skip, do not race
      if (hub) {
        if (bus_off && t >= bus_off_until_s) end_bus_off();
        if (canopen) canopen->tick(t, can_out);
        emit_can(t);
        if (bit_s > 0.0) next_bus_s = pump(t);
      }
      come_back(arm, t);
      come_back(force, t);
      if (force.enabled() && !force.down) ft->tick(t, force.out);
      send(arm, t);
      send(force, t);
      transmit_due(arm, t);
      transmit_due(force, t);

      fds.clear();
      int arm_i = -1, force_i = -1, fifo_i = -1;
      if (arm.master >= 0) { arm_i = static_cast<int>(fds.size()); fds.push_back({arm.master, POLLIN, 0}); }
      if (force.master >= 0) { force_i = static_cast<int>(fds.size()); fds.push_back({force.master, POLLIN, 0}); }
      if (fifo_fd >= 0) { fifo_i = static_cast<int>(fds.size()); fds.push_back({fifo_fd, POLLIN, 0}); }
      const std::size_t hub_i = fds.size();
      if (hub) hub->add_poll_fds(fds);
      const nfds_t nf = fds.size();
      t = now_s();
      double wait_s = std::max(0.0, std::min(world_s - t, kWorldStepS));
      if (bit_s > 0.0) wait_s = std::max(0.0, std::min(wait_s, next_bus_s - t));
      bool spin = false;
      for (const Line* l : {&arm, &force}) {
        if (l->queued.empty()) continue;
        const double due_s = l->queued.front().first - t;
        // A reply due within a few milliseconds is waited for on the CPU: on a loaded machine a
        // sleeping thread can wake several milliseconds late, which would not be the wire's time.
        if (due_s < kSpinS) spin = true;
        wait_s = std::max(0.0, std::min(wait_s, due_s));
      }
      if (spin) {
        const double until_s = t + wait_s;
        while (now_s() < until_s) {
        }
        continue;
      }
      timespec ts{0, static_cast<long>(wait_s * 1e9)};
      const int r = ::ppoll(fds.data(), nf, &ts, nullptr);
      if (r <= 0) continue;
      auto drain = [&](int i, Line& l, auto&& server) {
        if (i < 0 || !(fds[i].revents & POLLIN)) return;
        const double now = now_s();
        std::size_t received = 0;
        for (;;) {
          const ssize_t n = ::read(l.master, buf.data(), buf.size());
          if (n <= 0) break;
          received += static_cast<std::size_t>(n);
          server(std::span<const std::uint8_t>(buf.data(), static_cast<std::size_t>(n)), l.out);
        }
        // Paced: the request occupied the line for its bytes' time before the device answers.
        if (l.byte_s > 0.0) l.line_free_s = std::max(now, l.line_free_s) + static_cast<double>(received) * l.byte_s;
        send(l, now, &l == &arm ? dxl->take_return_delay_s() : 0.0);
        transmit_due(l, now);
      };
      drain(arm_i, arm, [&](auto in, auto& out) {
        if (!arm.down) dxl->receive(in, out);
      });
      drain(force_i, force, [&](auto in, auto& out) {
        if (!force.down) ft->receive(in, out);
      });
      if (fifo_i >= 0 && (fds[fifo_i].revents & POLLIN)) read_fifo();
      if (hub) {
        can_in.clear();
        hub->service(std::span<const pollfd>(fds).subspan(hub_i), can_in);
        if (!can_in.empty()) {
          const double now = now_s();
          for (const auto& [f, key] : can_in) from_peer(f, key, now);
          emit_can(now);
        }
        if (bit_s > 0.0) next_bus_s = pump(now_s());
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
  std::unique_ptr<detail::CanHub> hub;
  std::vector<Frame> can_out;
  double can_drop_p = 0.0;
  // Paced bus (can_bitrate > 0).
  struct BusFrame {
    Frame f;
    int from = 0;     // peer key; 0: the emulated nodes
    double t_s = 0.0; // when it was ready to send
  };
  double bit_s = 0.0;
  std::vector<BusFrame> bus_queue;
  BusFrame wire;
  bool on_wire = false;
  double wire_done_s = 0.0;
  double bus_free_s = 0.0;
  double bus_busy_s = 0.0;
  bool bus_off = false;
  double bus_off_until_s = 0.0;
  std::uint64_t can_frames_out = 0;
  std::uint64_t can_dropped = 0;
  Line arm, force;
  int fifo_fd = -1, fifo_keep_fd = -1;
  std::string fifo_text;

  mutable std::mutex mutex;  // guards pending, q_rad, force_n, counters
  std::vector<std::pair<std::string, std::function<void(double)>>> pending;
  std::vector<double> q_rad;
  Vec3 force_n;
  EmulatorStats counters;

  std::atomic<bool> stop{false};
  std::thread thread;
};

CellEmulator::CellEmulator(EmulatorOptions options) : impl_(std::make_unique<Impl>(std::move(options))) {}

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
std::string CellEmulator::can_bus_path() const { return impl_->hub ? impl_->hub->path() : std::string(); }

// ---- contour-sim emulate ----------------------------------------------------------------------

namespace {

std::atomic<bool> g_stop{false};
extern "C" void on_signal(int) { g_stop.store(true); }

}  // namespace

const char* emulate_usage() noexcept {
  return "  emulate --part PART.json [--arm dynamixel:PATH | --arm canopen:unix:PATH]\n"
         "          [--force ft300:PATH] [--force ati-can] [--seed N]\n"
         "          [--fault SWITCH]... [--control FIFO] [--no-noise] [--no-power-up-stream]\n"
         "          [--arm-baud B] [--force-baud B] [--arm-gear-ratio G] [--can-nodes 1..n] [--ati-base 0x010]\n"
         "          [--can-counts-per-revolution 131072] [--can-gear-ratio 1] [--can-zero-offset 0]\n"
         "          [--can-direction 1] [--can-bitrate B] [--ati-counts-per-force N]\n"
         "          [--ati-counts-per-torque N]\n"
         "        serves a Dynamixel servo chain (IDs 1..n, one per joint) and an FT 300 on\n"
         "        pseudo-terminals linked at PATH, or CiA 402 drives (nodes 1..n) and an ATI\n"
         "        Net F/T box on a CAN bus emulated over a SOCK_SEQPACKET socket at PATH, backed\n"
         "        by the ODE cell in real time, until SIGTERM; fault switches on the command\n"
         "        line or as lines written to FIFO (names in sim/README.md)\n";
}

namespace {

/// "1..5", "1-5" or "1,2,3,4,5" -> node IDs.
std::vector<std::uint8_t> parse_can_nodes(const std::string& v) {
  std::vector<std::uint8_t> ids;
  auto id = [&](const std::string& t) {
    std::size_t used = 0;
    int n = -1;
    try {
      n = std::stoi(t, &used, 0);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used != t.size() || t.empty() || n < 1 || n > 127) {
      throw std::invalid_argument("--can-nodes: node ID must be 1..127, not '" + t + "' in '" + v + "'");
    }
    return static_cast<std::uint8_t>(n);
  };
  std::size_t sep = v.find("..");
  std::size_t sep_len = 2;
  if (sep == std::string::npos && v.find(',') == std::string::npos) {
    sep = v.find('-');
    sep_len = 1;
  }
  if (sep != std::string::npos) {
    const auto a = id(v.substr(0, sep));
    const auto b = id(v.substr(sep + sep_len));
    if (b < a) throw std::invalid_argument("--can-nodes: empty range '" + v + "'");
    for (int i = a; i <= b; ++i) ids.push_back(static_cast<std::uint8_t>(i));
    return ids;
  }
  std::size_t start = 0;
  for (;;) {
    const auto comma = v.find(',', start);
    ids.push_back(id(v.substr(start, comma == std::string::npos ? std::string::npos : comma - start)));
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return ids;
}

}  // namespace

int emulate_main(std::span<const std::string_view> args) {
  EmulatorOptions o;
  std::string part_path;
  std::vector<std::string> faults;
  double arm_gear_ratio = 1.0;  // --arm-gear-ratio: every servo geared down by this
  bool noise = true;
  bool canopen_arm = false;
  std::vector<std::uint8_t> can_nodes;
  EmulatedDrive drive;  // conversions for every drive
  auto value = [&](std::size_t& i) -> std::string {
    if (i + 1 >= args.size()) throw std::invalid_argument(std::string(args[i]) + " needs a value");
    return std::string(args[++i]);
  };
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string_view a = args[i];
    if (a == "--part") part_path = value(i);
    else if (a == "--arm") {
      const std::string v = value(i);
      if (v.rfind("dynamixel:", 0) == 0) {
        o.arm_link = v.substr(10);
      } else if (v.rfind("canopen:unix:", 0) == 0) {
        o.can_bus_path = v.substr(13);
        canopen_arm = true;
      } else if (v.rfind("canopen:", 0) == 0) {
        throw std::invalid_argument("--arm " + v + ": the emulator serves a CAN bus only as canopen:unix:PATH");
      } else {
        throw std::invalid_argument("--arm: expected dynamixel:PATH or canopen:unix:PATH, not " + v);
      }
    } else if (a == "--force") {
      const std::string v = value(i);
      if (v.rfind("ft300:", 0) == 0) {
        o.force_link = v.substr(6);
      } else if (v == "ati-can") {
        o.ati_can = true;
      } else {
        throw std::invalid_argument("--force: expected ft300:PATH or ati-can, not " + v);
      }
    } else if (a == "--can-nodes") {
      can_nodes = parse_can_nodes(value(i));
    } else if (a == "--ati-base") {
      const std::string v = value(i);
      std::size_t used = 0;
      unsigned long b = 0;
      try {
        b = std::stoul(v, &used, 0);
      } catch (const std::exception&) {
        used = 0;
      }
      if (used != v.size() || b > drivers::ati::kMaxBaseId) {
        throw std::invalid_argument("--ati-base: expected an 11-bit ID up to 0x7F9 (e.g. 0x010), not " + v);
      }
      o.ati_base_id = static_cast<std::uint32_t>(b);
    } else if (a == "--can-bitrate") {
      o.can_bitrate = static_cast<std::uint32_t>(std::stoul(value(i)));
    } else if (a == "--can-counts-per-revolution") {
      drive.counts_per_revolution = static_cast<std::int32_t>(std::stol(value(i)));
    } else if (a == "--can-gear-ratio") {
      drive.gear_ratio = std::stod(value(i));
    } else if (a == "--can-zero-offset") {
      drive.zero_offset_counts = static_cast<std::int32_t>(std::stol(value(i)));
    } else if (a == "--can-direction") {
      drive.direction = std::stoi(value(i));
    } else if (a == "--ati-counts-per-force") {
      o.ati_counts_per_force = std::stod(value(i));
    } else if (a == "--ati-counts-per-torque") {
      o.ati_counts_per_torque = std::stod(value(i));
    } else if (a == "--seed") {
      const std::string v = value(i);
      o.sim.seed = std::stoull(v);
      o.fault_seed = o.sim.seed;
    } else if (a == "--fault") faults.push_back(value(i));
    else if (a == "--control") o.control_fifo = value(i);
    else if (a == "--arm-baud") o.arm_baud = std::stoul(value(i));
    else if (a == "--arm-gear-ratio") arm_gear_ratio = std::stod(value(i));
    else if (a == "--force-baud") o.force_baud = std::stoul(value(i));
    else if (a == "--no-noise") noise = false;
    else if (a == "--no-power-up-stream") o.force_power_up_stream = false;
    else throw std::invalid_argument("unknown option " + std::string(a));
  }
  if (part_path.empty()) throw std::invalid_argument("emulate needs --part PART.json");
  if (!(arm_gear_ratio > 0.0)) throw std::invalid_argument("--arm-gear-ratio must be > 0");
  if (arm_gear_ratio != 1.0) {
    for (std::size_t j = 0; j < o.sim.arm.joints.size(); ++j) {
      EmulatedServo sv;
      sv.id = static_cast<std::uint8_t>(j + 1);
      sv.gear_ratio = arm_gear_ratio;
      o.servos.push_back(sv);
    }
  }
  if (o.arm_link.empty() && o.force_link.empty() && o.can_bus_path.empty()) {
    throw std::invalid_argument("emulate needs --arm and/or --force");
  }
  if (o.ati_can && !canopen_arm) throw std::invalid_argument("--force ati-can needs --arm canopen:unix:PATH (the box sits on the arm's bus)");
  if (!can_nodes.empty() && !canopen_arm) throw std::invalid_argument("--can-nodes needs --arm canopen:unix:PATH");
  o.canopen_arm = canopen_arm;
  if (canopen_arm && can_nodes.empty()) {
    for (std::size_t j = 0; j < o.sim.arm.joints.size(); ++j) can_nodes.push_back(static_cast<std::uint8_t>(j + 1));
  }
  for (const auto id : can_nodes) {
    EmulatedDrive d = drive;
    d.node_id = id;
    o.can_drives.push_back(d);
  }
  o.sim.part = load_part(part_path);
  if (!noise) {
    o.sim.force_noise_sigma_n = 0.0;
    o.sim.torque_noise_sigma_nm = 0.0;
  }
  o.log = [](const std::string& line) {
    std::fprintf(stderr, "contour-sim emulate: %s\n", line.c_str());
  };
  struct sigaction sa{};
  sa.sa_handler = on_signal;
  ::sigemptyset(&sa.sa_mask);
  ::sigaction(SIGTERM, &sa, nullptr);
  ::sigaction(SIGINT, &sa, nullptr);
  CellEmulator emu(o);
  for (const auto& f : faults) emu.apply_fault(f);
  if (!o.arm_link.empty()) std::printf("arm: dynamixel:%s -> %s\n", o.arm_link.c_str(), emu.arm_slave().c_str());
  if (!o.force_link.empty()) std::printf("force: ft300:%s -> %s\n", o.force_link.c_str(), emu.force_slave().c_str());
  if (canopen_arm) std::printf("arm: canopen:unix:%s (nodes %s)\n", o.can_bus_path.c_str(), node_list(o.can_drives).c_str());
  if (o.ati_can) std::printf("force: ati-can base 0x%03X on unix:%s\n", o.ati_base_id, o.can_bus_path.c_str());
  std::printf("ready\n");
  std::fflush(stdout);
  emu.run(g_stop);
  std::fprintf(stderr, "contour-sim emulate: stopping\n");
  return 0;
}

}  // namespace contourd::sim
