#pragma once
// Private to sim/: the CAN side of the emulated cell (contract in docs/canopen-bring-up.md,
// summary in sim/README.md "Emulators"). Each server is pure "frames in -> frames out": it takes
// the frames on the bus with the time they arrived and appends the frames its nodes send. The
// cell moves the frames over the hub (CanHub), applies the bus faults and steps the world.
// One thread owns each object.

#include <poll.h>

#include <array>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <optional>
#include <random>
#include <span>
#include <string>
#include <vector>

#include "contourd/drivers/ati/netft_can.hpp"
#include "contourd/drivers/can/can_channel.hpp"
#include "contourd/drivers/can/frame.hpp"
#include "contourd/drivers/canopen/canopen.hpp"
#include "contourd/drivers/canopen/cia402.hpp"
#include "contourd/drivers/device.hpp"
#include "contourd/emulators/emulator.hpp"

namespace contourd::sim::detail {

using drivers::can::Frame;

/// counts = zero_offset + direction * round(rad * gear * cpr / 2pi) (the contract's formula).
std::int32_t drive_counts_from_rad(const EmulatedDrive& d, double rad) noexcept;
double drive_rad_from_counts(const EmulatedDrive& d, double counts) noexcept;

/// CiA 402 servo drives speaking CiA 301 (one CANopen node per joint of the ODE arm).
class CanopenServer {
 public:
  /// The device's answers to 0x1000 / 0x1018 (contract values).
  static constexpr std::uint32_t kDeviceType = 0x00020192;
  static constexpr std::uint32_t kVendorId = 0x00000C0D;
  static constexpr std::uint32_t kProductCode = 0x00000402;
  static constexpr std::uint32_t kSupportedModes = 0x00000081;

  CanopenServer(std::vector<EmulatedDrive> drives, std::span<const tracker::JointSpec> joints);
  ~CanopenServer();
  CanopenServer(const CanopenServer&) = delete;
  CanopenServer& operator=(const CanopenServer&) = delete;

  /// Power-up: every node resets (node reset) and sends its boot-up (late if so switched).
  void power_up(double now_s, std::vector<Frame>& out);
  /// A frame on the bus at `now_s` (from the master or another peer).
  void receive(const Frame& f, double now_s, std::vector<Frame>& out);
  /// Timers: boot-ups due, heartbeats, the master-heartbeat consumer.
  void tick(double now_s, std::vector<Frame>& out);

  /// World side, once per physics step: the ODE motor angles and speeds, then the drives'
  /// motion (profile position) and the following-error check (which may send an EMCY).
  void update_present(const drivers::JointState& js) noexcept;
  void step(double dt_s, std::vector<Frame>& out);
  /// The joint set-points: the drive's demand in Operation enabled, else where the motor was
  /// when it left it (held).
  void goals(drivers::JointCommand& cmd) const noexcept;

  // Fault switches (node IDs; false when no such node).
  bool set_heartbeat_stopped(std::uint8_t node, bool on) noexcept;
  bool raise_fault(std::uint8_t node, std::uint16_t code, double now_s, std::vector<Frame>& out);
  bool set_silent(std::uint8_t node, bool on) noexcept;
  void set_all_silent(bool on) noexcept;
  bool set_boot_late(std::uint8_t node, double delay_s) noexcept;
  /// Every switch off (a drive fault stays until fault reset).
  void clear_switches() noexcept;

  [[nodiscard]] bool has_node(std::uint8_t node) const noexcept;
  /// For tests: the node's CiA 402 state and NMT state.
  [[nodiscard]] drivers::cia402::State drive_state(std::uint8_t node) const noexcept;
  [[nodiscard]] drivers::canopen::NmtState nmt_state(std::uint8_t node) const noexcept;
  [[nodiscard]] std::uint16_t statusword(std::uint8_t node) const noexcept;
  [[nodiscard]] std::size_t size() const noexcept;

  std::uint64_t syncs = 0;
  std::uint64_t sdo_requests = 0;
  std::uint64_t sdo_aborts = 0;
  std::uint64_t rpdos = 0;
  std::uint64_t tpdos = 0;
  std::uint64_t emcys = 0;
  std::uint64_t heartbeats = 0;
  std::uint64_t boot_ups = 0;

  struct Node;  // defined in emulate_canopen_node.hpp

 private:
  Node* find(std::uint8_t node) noexcept;
  const Node* find(std::uint8_t node) const noexcept;
  std::vector<Node> nodes_;
};

/// An ATI Net F/T box on the CAN bus, short format (netft_can.hpp).
class AtiServer {
 public:
  AtiServer(std::uint32_t base_id, double counts_per_force, double counts_per_torque) noexcept
      : base_(base_id), cpf_(counts_per_force), cpt_(counts_per_torque) {}

  void receive(const Frame& f, std::vector<Frame>& out);
  /// The reading the box reports (sensor frame = table frame).
  void set_reading(const drivers::ForceReading& r) noexcept { reading_ = r; }
  /// One emulated millisecond: the box samples at 1 kHz.
  void sample() noexcept { ++sample_; }

  void set_silent(bool on) noexcept { silent_ = on; }
  void set_status(std::uint16_t bits) noexcept { status_ = bits; }
  void set_offset(double fx_n, double fy_n, double fz_n) noexcept { offset_ = {fx_n, fy_n, fz_n}; }
  [[nodiscard]] std::uint32_t base_id() const noexcept { return base_; }
  /// The sample a request would get now.
  [[nodiscard]] drivers::ati::ShortSample current() const noexcept;

  std::uint64_t requests = 0;
  std::uint64_t biases = 0;

 private:
  std::array<double, 6> raw() const noexcept;  // Fx Fy Fz Tx Ty Tz, offset included
  std::uint32_t base_;
  double cpf_, cpt_;
  drivers::ForceReading reading_{};
  std::array<double, 6> bias_{};
  std::array<double, 3> offset_{};
  std::uint16_t sample_ = 0;
  std::uint16_t status_ = 0;
  bool silent_ = false;
};

/// The bus: a listening Unix SOCK_SEQPACKET socket; every connection is a peer; a record is one
/// 16-byte struct can_frame. Frames a peer sends are handed to the caller, which forwards them
/// (send_all with that peer excepted). Writes never block: a peer that does not read has its
/// frames queued (bounded; the oldest are lost beyond kMaxQueued).
class CanHub {
 public:
  static constexpr std::size_t kMaxQueued = 8192;
  /// Listens at `path` (a stale socket file is removed first).
  /// @throws std::runtime_error naming the path.
  explicit CanHub(std::string path);
  ~CanHub();
  CanHub(const CanHub&) = delete;
  CanHub& operator=(const CanHub&) = delete;

  /// Appends the descriptors to poll (listener first, then the peers; POLLOUT where frames wait).
  void add_poll_fds(std::vector<pollfd>& fds) const;
  /// After poll: reads every record, flushes queues, accepts new peers, drops closed peers.
  /// `fds` are exactly the ones add_poll_fds added. Received frames go to `in` with the peer's key.
  void service(std::span<const pollfd> fds, std::vector<std::pair<Frame, int>>& in);
  /// Sends `f` to every peer but `except` (a peer key, or -1).
  void send_all(const Frame& f, int except = -1);
  [[nodiscard]] std::size_t peers() const noexcept { return peers_.size(); }
  /// A paused peer is not read (its frames back up in its socket, as in a full TX queue).
  void set_paused(int key, bool paused) noexcept;
  [[nodiscard]] const std::string& path() const noexcept { return path_; }

  std::uint64_t frames_in = 0;    ///< records received from peers
  std::uint64_t deliveries = 0;   ///< records written to peers
  std::uint64_t bad_records = 0;  ///< records that were not 16 bytes
  std::uint64_t overruns = 0;     ///< frames lost because a peer's queue was full
  std::uint64_t accepted = 0;

 private:
  struct Peer {
    int fd = -1;
    int key = 0;
    bool dead = false;
    bool paused = false;
    std::deque<::can_frame> queue;
  };
  bool write_one(Peer& p, const ::can_frame& cf);
  void reap();
  std::string path_;
  int listen_fd_ = -1;
  int next_key_ = 1;
  std::vector<Peer> peers_;
};

/// Bits a frame occupies on the wire, worst-case bit stuffing (11-bit: 47 + 8n + stuff bits over
/// the 34 + 8n stuffed bits; 29-bit: 67 + 8n, over 54 + 8n).
int frame_bits(const Frame& f) noexcept;
/// Arbitration: lower wins; an 11-bit frame beats a 29-bit one with the same base ID.
std::uint32_t arbitration_key(const Frame& f) noexcept;

/// The bus as the emulated cell runs it: the hub, the nodes behind it (CiA 402 drives, the ATI
/// box), the bus faults (dropped frames, bus-off) and, given a bit rate, the wire: one frame at a
/// time for its bit time, the lowest identifier among those waiting first; a frame reaches the
/// others when it has left the wire. Without a bit rate frames pass at memory speed.
class CanBus {
 public:
  /// A peer with this many frames waiting for the paced wire is not read (a full TX queue).
  static constexpr std::size_t kTxQueueFrames = 16;

  /// Listens at `path`. `canopen` and `ati` may be null; `rng` draws the dropped frames.
  /// @throws std::runtime_error naming the path.
  CanBus(std::string path, std::uint32_t bitrate, CanopenServer* canopen, AtiServer* ati,
         std::mt19937_64& rng, std::function<void(const std::string&)> log);

  [[nodiscard]] CanHub& hub() noexcept { return hub_; }
  [[nodiscard]] const CanHub& hub() const noexcept { return hub_; }
  [[nodiscard]] bool paced() const noexcept { return bit_s_ > 0.0; }
  /// Where the nodes' frames go (the servers append to it); emit() puts them on the bus.
  [[nodiscard]] std::vector<Frame>& node_out() noexcept { return node_out_; }

  /// Puts what the nodes said on the bus (at `t_s`: when it was said).
  void emit(double t_s);
  /// A frame one peer (`key`) put on the bus at `now_s`.
  void from_peer(const Frame& f, int key, double now_s);
  /// Paced: moves the wire on to `now_s`; returns when the frame on it is done (1e300: idle).
  double pump(double now_s);

  void set_drop(double p) noexcept { drop_p_ = p; }
  /// Error frame "bus-off" to every peer, then nothing passes for `s` seconds.
  void start_bus_off(double now_s, double s);
  /// Error frame "restarted" to every peer.
  void end_bus_off();
  /// Ends a bus-off whose time is up.
  void end_bus_off_if_due(double now_s);
  [[nodiscard]] bool bus_off() const noexcept { return bus_off_; }

  std::uint64_t frames_out = 0;  ///< frames the nodes put on the bus
  std::uint64_t dropped = 0;     ///< frames lost by the drop switch or bus-off
  double busy_s = 0.0;           ///< time the paced wire carried frames, s

 private:
  struct BusFrame {
    Frame f;
    int from = 0;      // peer key; 0: the emulated nodes
    double t_s = 0.0;  // when it was ready to send
  };
  bool lost() noexcept;
  /// A frame leaves the wire: from a peer to every other peer and to the nodes; from the nodes
  /// (`from` = 0) to every peer.
  void deliver(const Frame& f, int from, double now_s);
  void pace_peer(int key);

  CanHub hub_;
  CanopenServer* canopen_;
  AtiServer* ati_;
  std::mt19937_64& rng_;
  std::function<void(const std::string&)> log_;
  std::vector<Frame> node_out_;
  double drop_p_ = 0.0;
  bool bus_off_ = false;
  double bus_off_until_s_ = 0.0;
  double bit_s_ = 0.0;
  std::vector<BusFrame> queue_;
  BusFrame wire_;
  bool on_wire_ = false;
  double wire_done_s_ = 0.0;
  double bus_free_s_ = 0.0;
};

/// The CAN side of the emulated cell (the CiA 402 drives, the ATI box and the ODE world they
/// move) on a handed-in clock, attached to an in-memory bus (drivers::can::MemoryCanBus) instead
/// of the Unix hub. Its timers are drivers::Timer on that clock: the world's 1 ms step, which
/// also runs the nodes' timers (boot-ups, heartbeats, the master-heartbeat check, event TPDOs)
/// and the box's 1 kHz sampling, and the paced wire's frame ends. Unpaced (`can_bitrate` 0), a
/// frame from a driver is served when it arrives, at the clock's time: SYNC-driven TPDOs, SDO
/// replies and the box's reply leave at once. Paced, the wire is CanBus's: one frame at a time
/// for its worst-case bit time, the lowest identifier first among those ready; a driver's frame
/// is ready at the clock time it was written and reaches the nodes when it has left the wire,
/// their answers reach the drivers when they have. (The drivers see each other's frames at
/// once: the in-memory bus carries those.)
/// On a steady clock (null) the cell runs on its own in real time. On a ManualClock a test
/// moves time with step() / run_for(): the clock stops at every millisecond, every frame end of
/// the wire and every write a periodic writer (SYNC, poll, heartbeat) is due to make, and the bus
/// settles at each stop (every frame sent is taken in and answered before time moves on), so
/// drivers and emulator run in lock-step.
/// Thread: its own I/O thread serves the bus; the test calls the rest from one thread.
class ClockedCanCell {
 public:
  using Duration = drivers::Clock::Duration;
  static constexpr Duration kWorldStep = std::chrono::milliseconds(1);

  /// Uses `o.sim`, `o.canopen_arm` / `o.can_drives`, `o.ati_can` and the ATI scaling.
  /// @throws std::invalid_argument as CellEmulator does for bad drives or ATI options.
  ClockedCanCell(EmulatorOptions o, drivers::Clock* clock);
  ~ClockedCanCell();
  ClockedCanCell(const ClockedCanCell&) = delete;
  ClockedCanCell& operator=(const ClockedCanCell&) = delete;

  /// For a driver's config (`open_channel`): a node on the in-memory bus whose handlers run on
  /// the driver's io_context, which settle() then waits on.
  [[nodiscard]] drivers::can::ChannelFactory channel_factory();
  /// Powers the nodes up (boot-ups) and starts the world's step.
  void start();

  /// ManualClock only: one world step (the clock to the next millisecond), then settle().
  void step();
  /// ManualClock only: steps until `d` has passed.
  void run_for(Duration d);
  /// ManualClock only: steps until `done()` (checked after every step) or `limit` has passed;
  /// returns done().
  bool run_until(const std::function<bool()>& done, Duration limit);
  /// Waits until every frame sent has been taken in by every node on the bus and nothing more is
  /// sent in reply (each I/O context ran everything posted to it, twice over, without a frame
  /// moving). Returns whether a frame moved meanwhile.
  bool settle();

  /// Runs `f` on the cell's I/O thread and waits (the fault switches and servers' counters).
  void run_on_io(const std::function<void(CanopenServer*, AtiServer*, std::vector<Frame>&)>& f);
  /// Bus-off for `s` of clock time: every node reads CAN_ERR_BUSOFF and cannot send, then
  /// CAN_ERR_RESTARTED.
  void bus_off(double s);
  /// The next `n` frames written by any node are lost.
  void drop_next(std::size_t n);
  /// Each frame the emulated nodes send is lost with probability `p` (the seeded `fault_seed`
  /// draw, so a lock-step run loses the same frames every time).
  void set_node_drop(double p);

  [[nodiscard]] std::vector<double> joint_positions_rad() const;
  [[nodiscard]] Vec3 table_force_n() const;
  [[nodiscard]] std::uint64_t world_steps() const;
  [[nodiscard]] double now_s() const;
  /// A frame on the bus: a driver's at the clock time it was written, a node's at the time it
  /// reached the drivers (paced: when it left the wire).
  struct BusRecord {
    Frame f;
    Duration t{};
    bool from_node = false;
  };
  /// Every frame since the start, in the order recorded.
  [[nodiscard]] std::vector<BusRecord> bus_record() const;
  /// Paced: the time the wire carried frames, s.
  [[nodiscard]] double wire_busy_s();

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

}  // namespace contourd::sim::detail
