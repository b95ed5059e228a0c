#pragma once
/// @file
/// Device emulators backed by the simulated cell: a chain of Dynamixel Protocol 2.0 servos (one
/// per joint of the ODE arm) and a Robotiq FT 300 force table (Modbus RTU + 100 Hz stream), each
/// on a pseudo-terminal whose slave is linked at a given path, served byte for byte; and/or a
/// CAN bus (a Unix SOCK_SEQPACKET hub) carrying one CiA 402 drive per joint and an ATI Net F/T
/// box, frame for frame. The world
/// advances in real time (1 ms physics steps on a steady clock). Fault switches (names in
/// sim/README.md, "Emulators") can be flipped at run time.

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "contourd/sim/sim.hpp"

namespace contourd::sim {

/// One emulated servo: which joint it drives and the conversions (the driver's, see
/// contourd::drivers::dynamixel::JointConfig).
struct EmulatedServo {
  std::uint8_t id = 1;
  std::int32_t zero_offset_counts = 2048;
  int direction = 1;
  double gear_ratio = 1.0;
  std::uint16_t model = 1020;  ///< XM430-W350
  std::uint8_t firmware = 46;
};

/// One emulated CiA 402 drive on the CAN bus: its node ID and the conversions
/// (counts = zero_offset + direction * round(rad * gear_ratio * counts_per_revolution / 2pi)).
struct EmulatedDrive {
  std::uint8_t node_id = 1;
  std::int32_t counts_per_revolution = 131072;  ///< 17-bit encoder
  double gear_ratio = 1.0;
  std::int32_t zero_offset_counts = 0;
  int direction = 1;
};

struct EmulatorOptions {
  /// The simulated cell (part, arm, seed, noise...).
  SimOptions sim;
  /// Where to link the Dynamixel line's pty slave; empty: no arm emulator.
  std::string arm_link;
  /// Where to link the FT 300's pty slave; empty: no force emulator.
  std::string force_link;
  /// One servo per joint, in joint order; empty: IDs 1..n with the defaults.
  std::vector<EmulatedServo> servos;
  std::int32_t counts_per_revolution = 4096;
  /// The FT 300 streams from power-up (the driver must jam it), as the real one may.
  bool force_power_up_stream = true;
  double force_stream_rate_hz = 100.0;
  /// Pace each line as a half-duplex wire at this baud (10 bits per byte; the servos' Return
  /// Delay Time counts too), so cycle rates over the pty are the link's; 0: memory speed.
  std::uint32_t arm_baud = 0;
  std::uint32_t force_baud = 0;
  /// A hung-up link comes back after this long unless the switch says otherwise, s.
  double hangup_default_s = 0.5;
  /// Path of the emulated CAN bus (a Unix SOCK_SEQPACKET socket carrying struct can_frame
  /// records, created here, removed at exit); empty: no CAN bus.
  std::string can_bus_path;
  /// Pace the bus at this bit rate (frames take their bit time, worst-case stuffing, one at a
  /// time, lowest identifier first); 0: memory speed (the default, as the contract says).
  std::uint32_t can_bitrate = 0;
  /// CiA 402 drives on the bus, one per joint (the arm; not together with arm_link).
  bool canopen_arm = true;
  /// One drive per joint, in joint order; empty: nodes 1..n with the defaults.
  std::vector<EmulatedDrive> can_drives;
  /// The ATI Net F/T box on the bus (short format), its base ID and scaling.
  bool ati_can = false;
  std::uint32_t ati_base_id = 0x010;
  double ati_counts_per_force = 100.0;    ///< counts per N
  double ati_counts_per_torque = 1000.0;  ///< counts per N*m
  /// Seed of the fault switches' randomness (dropped and corrupted bytes).
  std::uint64_t fault_seed = 1;
  /// Optional FIFO path (created, removed at exit) taking fault lines, one per line.
  std::string control_fifo;
  /// Log lines (faults applied, links created). May be empty.
  std::function<void(const std::string&)> log;
};

/// Counters for tests and the log.
struct EmulatorStats {
  std::uint64_t instructions = 0;    ///< Dynamixel instruction packets received
  std::uint64_t status_packets = 0;  ///< Dynamixel status packets sent
  std::uint64_t sync_writes = 0;
  std::uint64_t reboots = 0;
  std::uint64_t torque_offs = 0;             ///< writes that turned a servo's torque off
  std::uint64_t bus_watchdog_trips = 0;      ///< servos that stopped on their bus watchdog
  std::uint32_t bus_watchdog_armed = 0;      ///< servos whose bus watchdog is armed now
  std::uint32_t bus_watchdog_units_min = 0;  ///< smallest armed value (20 ms units); 0: none
  std::uint64_t modbus_requests = 0;
  std::uint64_t stream_frames = 0;  ///< FT 300 frames sent
  std::uint64_t stream_starts = 0;
  std::uint64_t stream_stops = 0;  ///< by a run of 0xFF
  std::uint64_t world_steps = 0;
  std::uint64_t arm_links = 0;  ///< times the arm pty was (re)created
  std::uint64_t force_links = 0;
  // CAN bus
  std::uint64_t can_peers = 0;       ///< peers connected now
  std::uint64_t can_frames_in = 0;   ///< frames received from peers
  std::uint64_t can_frames_out = 0;  ///< frames the emulated nodes put on the bus
  std::uint64_t can_deliveries = 0;  ///< records written to peers
  std::uint64_t can_dropped = 0;     ///< frames lost by can-drop or bus-off
  std::uint64_t can_overruns = 0;    ///< frames lost because a peer did not read
  std::uint64_t can_syncs = 0;
  std::uint64_t can_sdo_requests = 0;
  std::uint64_t can_emcys = 0;
  std::uint64_t ati_requests = 0;
  double can_bus_busy_s = 0.0;  ///< time the paced bus carried frames, s
  /// CPU time the serving thread has used (world steps, servers, hub), s.
  double serve_cpu_s = 0.0;
  /// Times the serving loop woke or worked 20 ms or more late (the devices fell silent), the
  /// most it woke late, and times the world fell 0.5 s behind and skipped the missed time.
  std::uint64_t stalls = 0;
  double max_late_s = 0.0;
  std::uint64_t world_skips = 0;
};

/// The emulated cell. Thread: the constructor, start/stop and the accessors from one thread;
/// apply_fault() from any thread; run() on the thread that serves (start() makes one).
class CellEmulator {
 public:
  /// Builds the cell, creates the ptys and links them.
  /// @throws std::invalid_argument (bad options) or std::runtime_error (pty or link failed).
  explicit CellEmulator(EmulatorOptions options);
  /// Stops serving and removes the links (and the FIFO).
  ~CellEmulator();
  CellEmulator(const CellEmulator&) = delete;
  CellEmulator& operator=(const CellEmulator&) = delete;

  /// Serves on a thread of its own until stop().
  void start();
  void stop();
  /// Serves on the calling thread until `stop_flag` is set.
  void run(const std::atomic<bool>& stop_flag);

  /// Applies one fault line ("arm-drop=0.1", "servo-error=3:overload", "clear", ...).
  /// @throws std::invalid_argument naming the unknown switch or the bad value.
  void apply_fault(std::string_view line);

  /// Motor angles of the ODE arm now, rad (any thread; copied under a lock each step).
  [[nodiscard]] std::vector<double> joint_positions_rad() const;
  /// The table force the cell measures now (noise and bias included), N.
  [[nodiscard]] Vec3 table_force_n() const;
  [[nodiscard]] EmulatorStats stats() const;
  /// The current pty slave paths the links point at.
  [[nodiscard]] std::string arm_slave() const;
  [[nodiscard]] std::string force_slave() const;
  /// The CAN bus socket path (empty without a bus).
  [[nodiscard]] std::string can_bus_path() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// The drives' node IDs as people write them: "1-5", or "1,3,4" when they do not run.
std::string node_list(std::span<const EmulatedDrive> drives);

}  // namespace contourd::sim
