#include "fault_switches.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>

#include "contourd/drivers/dynamixel/protocol.hpp"
#include "contourd/textparse/number.hpp"

namespace contourd::sim::detail {

namespace {

using S = FaultSwitch;

double parse_number(const std::string& name, const std::string& v) {
  if (const auto d = textparse::finite_number(v)) return *d;
  throw FaultError("fault " + name + ": not a number: '" + v + "'");
}

double parse_probability(const std::string& name, const std::string& v) {
  const double p = v.empty() ? 0.0 : parse_number(name, v);
  if (p < 0.0 || p > 1.0) {
    throw FaultError("fault " + name + ": probability must be 0..1, not " + v);
  }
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
  if (d < 1 || d > 127 || d != std::floor(d)) {
    throw FaultError("fault " + name + ": node ID must be 1..127, not " + v);
  }
  return static_cast<std::uint8_t>(d);
}

/// An unsigned integer in C notation (0x8611, 33297), at most `max`.
std::uint32_t parse_code(const std::string& name, const std::string& v, std::uint32_t max) {
  if (const auto c = textparse::unsigned_number(v, max)) return static_cast<std::uint32_t>(*c);
  char buf[16];
  std::snprintf(buf, sizeof buf, "0x%X", max);
  throw FaultError("fault " + name + ": expected a number 0.." + buf +
                   " (hex 0x... or decimal), not '" + v + "'");
}

/// "FX,FY,FZ" in N.
std::array<double, 3> parse_offset(const std::string& name, const std::string& v) {
  std::array<double, 3> f{0, 0, 0};
  std::size_t start = 0;
  for (std::size_t i = 0; i < 3; ++i) {
    const auto comma = v.find(',', start);
    if ((comma == std::string::npos) != (i == 2)) {
      throw FaultError("fault " + name + ": expected FX,FY,FZ (N)");
    }
    const auto len = comma == std::string::npos ? std::string::npos : comma - start;
    f[i] = parse_number(name, v.substr(start, len));
    start = comma + 1;
  }
  return f;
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

FaultCommand command(S what) {
  FaultCommand c;
  c.what = what;
  return c;
}

FaultCommand with_value(S what, double value) {
  FaultCommand c = command(what);
  c.value = value;
  return c;
}

FaultCommand with_on(S what, bool on) {
  FaultCommand c = command(what);
  c.on = on;
  return c;
}

FaultCommand with_id(S what, std::uint8_t id) {
  FaultCommand c = command(what);
  c.id = id;
  return c;
}

FaultCommand with_offset(S what, const std::array<double, 3>& offset_n) {
  FaultCommand c = command(what);
  c.offset_n = offset_n;
  return c;
}

/// The CAN bus switches (docs/canopen-bring-up.md, sim/README.md).
FaultCommand parse_can_fault(const std::string& name, const std::string& v, const FaultTargets& t) {
  const bool is_ati = name.rfind("ati-", 0) == 0;
  const bool known = name == "can-heartbeat-stop" || name == "can-drive-fault" ||
                     name == "can-bus-off" || name == "can-drop" || name == "can-boot-late" ||
                     name == "can-silent" || name == "ati-silent" || name == "ati-status" ||
                     name == "ati-offset";
  if (!known) {
    throw FaultError("unknown fault switch '" + name +
                     "' (can-heartbeat-stop, can-drive-fault, can-bus-off, can-drop, "
                     "can-boot-late, can-silent, ati-silent, ati-status, ati-offset, clear)");
  }
  if (!t.can_bus) {
    throw FaultError("fault " + name + ": no CAN bus is emulated (--arm canopen:unix:PATH)");
  }
  if (is_ati) {
    if (!t.ati) throw FaultError("fault " + name + ": no ATI box is on the bus (--force ati-can)");
    if (name == "ati-silent") return with_on(S::kAtiSilent, parse_switch(name, v));
    if (name == "ati-status") {
      FaultCommand c = command(S::kAtiStatus);
      c.code = parse_code(name, v, 0xFFFF);
      return c;
    }
    return with_offset(S::kAtiOffset, parse_offset(name, v));
  }
  if (name == "can-drop") return with_value(S::kCanDrop, parse_probability(name, v));
  if (name == "can-bus-off") {
    const double s = v.empty() ? 1.0 : parse_number(name, v);
    if (!(s > 0.0) || s > 3600.0) {
      throw FaultError("fault can-bus-off: seconds must be > 0 (and at most 3600), not " + v);
    }
    return with_value(S::kCanBusOff, s);
  }
  if (!t.canopen) throw FaultError("fault " + name + ": no CANopen drives are on the bus");
  auto node_of = [&](const std::string& text) {
    const auto id = parse_node(name, text);
    bool there = false;
    for (const auto& d : t.can_drives) there = there || d.node_id == id;
    if (!there) {
      throw FaultError("fault " + name + ": no node " + text + " on the bus (nodes " +
                       node_list(t.can_drives) + ")");
    }
    return id;
  };
  if (name == "can-heartbeat-stop") {
    if (v == "off") return command(S::kCanHeartbeatResume);
    return with_id(S::kCanHeartbeatStop, node_of(v));
  }
  if (name == "can-silent") {
    if (v == "off" || v == "on" || v == "all") return with_on(S::kCanSilentAll, v != "off");
    return with_id(S::kCanSilent, node_of(v));
  }
  const auto colon = v.find(':');
  if (colon == std::string::npos) {
    throw FaultError("fault " + name + ": expected " +
                     (name == "can-drive-fault" ? "N:CODE" : "N:SECONDS") + ", not '" + v + "'");
  }
  FaultCommand c = with_id(name == "can-drive-fault" ? S::kCanDriveFault : S::kCanBootLate,
                           node_of(v.substr(0, colon)));
  const std::string what = v.substr(colon + 1);
  if (name == "can-drive-fault") {
    c.code = parse_code(name, what, 0xFFFF);
    if (c.code == 0) throw FaultError("fault can-drive-fault: code 0x0000 means no error");
    return c;
  }
  c.value = parse_number(name, what);
  if (c.value < 0.0 || c.value > 3600.0) {
    throw FaultError("fault can-boot-late: seconds must be 0..3600, not " + what);
  }
  return c;
}

}  // namespace

FaultCommand parse_fault(std::string_view text, const FaultTargets& t) {
  std::string line(text);
  while (!line.empty() && (line.back() == '\n' || line.back() == '\r' || line.back() == ' ')) {
    line.pop_back();
  }
  while (!line.empty() && line.front() == ' ') line.erase(0, 1);
  const auto eq = line.find('=');
  const std::string name = line.substr(0, eq);
  const std::string v = eq == std::string::npos ? "" : line.substr(eq + 1);
  if (name == "clear") return command(S::kClear);
  if (name.rfind("can-", 0) == 0 || name.rfind("ati-", 0) == 0) return parse_can_fault(name, v, t);
  if (name == "arm-drop") return with_value(S::kArmDrop, parse_probability(name, v));
  if (name == "arm-corrupt") return with_value(S::kArmCorrupt, parse_probability(name, v));
  if (name == "force-drop") return with_value(S::kForceDrop, parse_probability(name, v));
  if (name == "force-corrupt") return with_value(S::kForceCorrupt, parse_probability(name, v));
  if (name == "arm-silent") {
    // "1" and "0" are servo IDs here, not on/off.
    if (v.empty() || v == "on" || v == "off") return with_on(S::kArmSilent, parse_switch(name, v));
    return with_id(S::kServoSilent, parse_id(name, v));
  }
  if (name == "arm-hangup" || name == "force-hangup") {
    const double s = v.empty() ? t.hangup_default_s : parse_number(name, v);
    if (s < 0) throw FaultError("fault " + name + ": seconds must be >= 0");
    const bool arm = name == "arm-hangup";
    if (!(arm ? t.arm_line : t.force_line)) {
      throw FaultError("fault " + name + ": that emulator is not running");
    }
    return with_value(arm ? S::kArmHangup : S::kForceHangup, s);
  }
  if (name == "servo-error" || name == "servo-status-error") {
    const auto colon = v.find(':');
    if (colon == std::string::npos) {
      throw FaultError("fault " + name + ": expected ID:VALUE, not '" + v + "'");
    }
    const auto id = parse_id(name, v.substr(0, colon));
    const std::string what = v.substr(colon + 1);
    if (name == "servo-error") {
      FaultCommand c = with_id(S::kServoError, id);
      c.code = hardware_error_bits(name, what);
      return c;
    }
    const double num = parse_number(name, what);
    if (num < 0 || num > 0x7F || num != std::floor(num)) {
      throw FaultError("fault " + name + ": error number 0..127");
    }
    FaultCommand c = with_id(S::kServoStatusError, id);
    c.code = static_cast<std::uint32_t>(num);
    return c;
  }
  if (name == "force-silent") return with_on(S::kForceSilent, parse_switch(name, v));
  if (name == "force-stream-stop") return with_on(S::kForceStreamStop, parse_switch(name, v));
  if (name == "force-offset") return with_offset(S::kForceOffset, parse_offset("force-offset", v));
  throw FaultError("unknown fault switch '" + name +
                   "' (arm-drop, arm-corrupt, arm-silent, arm-hangup, servo-error, "
                   "servo-status-error, force-drop, force-corrupt, force-silent, force-hangup, "
                   "force-stream-stop, force-offset, can-heartbeat-stop, can-drive-fault, "
                   "can-bus-off, can-drop, can-boot-late, can-silent, ati-silent, ati-status, "
                   "ati-offset, clear)");
}

}  // namespace contourd::sim::detail

namespace contourd::sim {

std::string node_list(std::span<const EmulatedDrive> drives) {
  bool run = !drives.empty();
  for (std::size_t i = 1; i < drives.size(); ++i) {
    run = run && drives[i].node_id == drives[i - 1].node_id + 1;
  }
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

}  // namespace contourd::sim

namespace contourd::sim::detail {

ControlFifo::ControlFifo(std::string path) : path_(std::move(path)) {
  ::unlink(path_.c_str());
  if (::mkfifo(path_.c_str(), 0600) != 0) {
    throw std::runtime_error("emulator: cannot create control FIFO " + path_ + ": " +
                             std::strerror(errno));
  }
  fd_ = ::open(path_.c_str(), O_RDONLY | O_NONBLOCK | O_CLOEXEC);
  keep_fd_ = ::open(path_.c_str(), O_WRONLY | O_NONBLOCK | O_CLOEXEC);
  if (fd_ < 0 || keep_fd_ < 0) {
    const std::string err = std::strerror(errno);
    if (fd_ >= 0) ::close(fd_);
    if (keep_fd_ >= 0) ::close(keep_fd_);
    throw std::runtime_error("emulator: cannot open control FIFO " + path_ + ": " + err);
  }
}

ControlFifo::~ControlFifo() {
  ::close(fd_);
  ::close(keep_fd_);
  ::unlink(path_.c_str());
}

std::vector<std::string> ControlFifo::read_lines() {
  std::array<char, 512> buf{};
  for (;;) {
    const ssize_t n = ::read(fd_, buf.data(), buf.size());
    if (n <= 0) break;
    text_.append(buf.data(), static_cast<std::size_t>(n));
  }
  std::vector<std::string> lines;
  std::size_t nl;
  while ((nl = text_.find('\n')) != std::string::npos) {
    std::string line = text_.substr(0, nl);
    text_.erase(0, nl + 1);
    if (!line.empty()) lines.push_back(std::move(line));
  }
  return lines;
}

}  // namespace contourd::sim::detail
