// `contour-sim emulate`: the command line of the emulated cell (sim/README.md "Emulators"),
// serving until SIGTERM or SIGINT.
#include "emulate_main.hpp"

#include <signal.h>

#include <atomic>
#include <cstdio>
#include <stdexcept>
#include <string>
#include <vector>

#include "contourd/drivers/ati/netft_can.hpp"
#include "contourd/emulators/emulator.hpp"
#include "contourd/part/part.hpp"
#include "contourd/sim/cell.hpp"

namespace contourd::sim {

namespace {

std::atomic<bool> g_stop{false};
extern "C" void on_signal(int) { g_stop.store(true); }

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
      throw std::invalid_argument("--can-nodes: node ID must be 1..127, not '" + t + "' in '" + v +
                                  "'");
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
    ids.push_back(
        id(v.substr(start, comma == std::string::npos ? std::string::npos : comma - start)));
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return ids;
}

}  // namespace

const char* emulate_usage() noexcept {
  return "  emulate --part PART.json [--arm dynamixel:PATH | --arm canopen:unix:PATH]\n"
         "          [--force ft300:PATH] [--force ati-can] [--seed N]\n"
         "          [--fault SWITCH]... [--control FIFO] [--no-noise] [--no-power-up-stream]\n"
         "          [--cell FILE.json|nominal]\n"
         "          [--arm-baud B] [--force-baud B] [--arm-gear-ratio G] [--can-nodes 1..n] "
         "[--ati-base 0x010]\n"
         "          [--can-counts-per-revolution 131072] [--can-gear-ratio 1] [--can-zero-offset "
         "0]\n"
         "          [--can-direction 1] [--can-bitrate B] [--ati-counts-per-force N]\n"
         "          [--ati-counts-per-torque N]\n"
         "        serves a Dynamixel servo chain (IDs 1..n, one per joint) and an FT 300 on\n"
         "        pseudo-terminals linked at PATH (unix:PATH: Unix sockets listening at PATH), or "
         "CiA 402 drives (nodes 1..n) and an ATI\n"
         "        Net F/T box on a CAN bus emulated over a SOCK_SEQPACKET socket at PATH, backed\n"
         "        by the ODE cell in real time, until SIGTERM; fault switches on the command\n"
         "        line or as lines written to FIFO (names in sim/README.md); --cell: the\n"
         "        true cell's deviations from the nominal arm (sim/README.md \"Cell files\")\n";
}

int emulate_main(std::span<const std::string_view> args) {
  EmulatorOptions o;
  std::string part_path;
  std::string cell_path = "nominal";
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
    if (a == "--part")
      part_path = value(i);
    else if (a == "--cell")
      cell_path = value(i);
    else if (a == "--arm") {
      const std::string v = value(i);
      if (v.rfind("dynamixel:", 0) == 0) {
        o.arm_link = v.substr(10);
      } else if (v.rfind("canopen:unix:", 0) == 0) {
        o.can_bus_path = v.substr(13);
        canopen_arm = true;
      } else if (v.rfind("canopen:", 0) == 0) {
        throw std::invalid_argument("--arm " + v +
                                    ": the emulator serves a CAN bus only as canopen:unix:PATH");
      } else {
        throw std::invalid_argument("--arm: expected dynamixel:PATH or canopen:unix:PATH, not " +
                                    v);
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
        throw std::invalid_argument(
            "--ati-base: expected an 11-bit ID up to 0x7F9 (e.g. 0x010), not " + v);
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
    } else if (a == "--fault")
      faults.push_back(value(i));
    else if (a == "--control")
      o.control_fifo = value(i);
    else if (a == "--arm-baud")
      o.arm_baud = std::stoul(value(i));
    else if (a == "--arm-gear-ratio")
      arm_gear_ratio = std::stod(value(i));
    else if (a == "--force-baud")
      o.force_baud = std::stoul(value(i));
    else if (a == "--no-noise")
      noise = false;
    else if (a == "--no-power-up-stream")
      o.force_power_up_stream = false;
    else
      throw std::invalid_argument("unknown option " + std::string(a));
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
  if (o.ati_can && !canopen_arm)
    throw std::invalid_argument(
        "--force ati-can needs --arm canopen:unix:PATH (the box sits on the arm's bus)");
  if (!can_nodes.empty() && !canopen_arm)
    throw std::invalid_argument("--can-nodes needs --arm canopen:unix:PATH");
  o.canopen_arm = canopen_arm;
  if (canopen_arm && can_nodes.empty()) {
    for (std::size_t j = 0; j < o.sim.arm.joints.size(); ++j)
      can_nodes.push_back(static_cast<std::uint8_t>(j + 1));
  }
  for (const auto id : can_nodes) {
    EmulatedDrive d = drive;
    d.node_id = id;
    o.can_drives.push_back(d);
  }
  o.sim.part = load_part(part_path);
  o.sim.cell = load_cell(cell_path, o.sim.arm.joints.size());
  if (!noise) {
    o.sim.force_noise_sigma_n = 0.0;
    o.sim.torque_noise_sigma_nm = 0.0;
  }
  o.log = [](const std::string& line) {
    std::fprintf(stderr, "contour-sim emulate: %s\n", line.c_str());
  };
  struct sigaction sa {};
  sa.sa_handler = on_signal;
  ::sigemptyset(&sa.sa_mask);
  ::sigaction(SIGTERM, &sa, nullptr);
  ::sigaction(SIGINT, &sa, nullptr);
  CellEmulator emu(o);
  for (const auto& f : faults) emu.apply_fault(f);
  if (!o.arm_link.empty())
    std::printf("arm: dynamixel:%s -> %s\n", o.arm_link.c_str(), emu.arm_slave().c_str());
  if (!o.force_link.empty())
    std::printf("force: ft300:%s -> %s\n", o.force_link.c_str(), emu.force_slave().c_str());
  if (canopen_arm)
    std::printf("arm: canopen:unix:%s (nodes %s)\n", o.can_bus_path.c_str(),
                node_list(o.can_drives).c_str());
  if (o.ati_can)
    std::printf("force: ati-can base 0x%03X on unix:%s\n", o.ati_base_id, o.can_bus_path.c_str());
  std::printf("ready\n");
  std::fflush(stdout);
  emu.run(g_stop);
  std::fprintf(stderr, "contour-sim emulate: stopping\n");
  return 0;
}

}  // namespace contourd::sim
