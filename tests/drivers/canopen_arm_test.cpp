// The CiA 402 arm driver against a drive the test plays over a Unix SOCK_SEQPACKET socket:
// the boot sequence is checked frame by frame against docs/canopen-bring-up.md (bytes written
// out by hand from CiA 301 / CiA 402), then a small hand-written drive (state machine from the
// CiA 402 diagram, CSP: position = target at SYNC; profile position: set-point handshake) answers
// the PDOs. Everything runs on a ManualClock: the SDO and boot-up timeouts happen when the test
// moves time, and the test thread plays the drive in lock-step with it (each SYNC period the
// clock to the SYNC, the drive takes RPDO1 and SYNC, the clock on to its reply, TPDO1), so
// SYNCs, set-points, stale holds and faults are counted and timed exactly.
#include <gtest/gtest.h>
#include <net/if.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <future>
#include <numbers>

#include "can_test_peer.hpp"
#include "contourd/drivers/canopen/arm_driver.hpp"
#include "contourd/drivers/manual_clock.hpp"

namespace contourd::drivers::canopen {
namespace {

using std::chrono::microseconds;
using std::chrono::milliseconds;
using std::chrono::nanoseconds;
using testing::CanPeer;
using testing::poll_until;
using testing::RawFrame;
using testing::SeqpacketListener;
using testing::to_text;

std::string temp_socket(const char* name) {
  return (std::filesystem::temp_directory_path() /
          (std::string("contourd-") + name + "-" + std::to_string(::getpid()) + ".sock"))
      .string();
}

/// The request/reply pairs of the boot of node 1 after its boot-up (contract steps 2-5, CSP,
/// default heartbeats 100 ms / consumer 300 ms of node 0x7F, SYNC 1 ms).
std::vector<std::pair<RawFrame, RawFrame>> boot_script_node1() {
  auto dl_ok = [](std::uint8_t lo, std::uint8_t hi, std::uint8_t sub) {
    return RawFrame{0x581, {0x60, lo, hi, sub, 0x00, 0x00, 0x00, 0x00}};
  };
  return {
      // 0x1000 device type -> 0x00020192
      {{0x601, {0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0}},
       {0x581, {0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00}}},
      // 0x1018:01 vendor 0x00000C0D, :02 product 0x00000402
      {{0x601, {0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0}},
       {0x581, {0x43, 0x18, 0x10, 0x01, 0x0D, 0x0C, 0x00, 0x00}}},
      {{0x601, {0x40, 0x18, 0x10, 0x02, 0, 0, 0, 0}},
       {0x581, {0x43, 0x18, 0x10, 0x02, 0x02, 0x04, 0x00, 0x00}}},
      // 0x6502 supported drive modes 0x81 (PP, CSP)
      {{0x601, {0x40, 0x02, 0x65, 0x00, 0, 0, 0, 0}},
       {0x581, {0x43, 0x02, 0x65, 0x00, 0x81, 0x00, 0x00, 0x00}}},
      // RPDO1: disable, sub0 = 0, controlword, target position, sub0 = 2, synchronous, enable
      {{0x601, {0x23, 0x00, 0x14, 0x01, 0x01, 0x02, 0x00, 0x80}}, dl_ok(0x00, 0x14, 0x01)},
      {{0x601, {0x2F, 0x00, 0x16, 0x00, 0x00, 0, 0, 0}}, dl_ok(0x00, 0x16, 0x00)},
      {{0x601, {0x23, 0x00, 0x16, 0x01, 0x10, 0x00, 0x40, 0x60}}, dl_ok(0x00, 0x16, 0x01)},
      {{0x601, {0x23, 0x00, 0x16, 0x02, 0x20, 0x00, 0x7A, 0x60}}, dl_ok(0x00, 0x16, 0x02)},
      {{0x601, {0x2F, 0x00, 0x16, 0x00, 0x02, 0, 0, 0}}, dl_ok(0x00, 0x16, 0x00)},
      {{0x601, {0x2F, 0x00, 0x14, 0x02, 0x01, 0, 0, 0}}, dl_ok(0x00, 0x14, 0x02)},
      {{0x601, {0x23, 0x00, 0x14, 0x01, 0x01, 0x02, 0x00, 0x00}}, dl_ok(0x00, 0x14, 0x01)},
      // TPDO1: disable (bit 30 no RTR), sub0 = 0, statusword, position actual, sub0 = 2, sync,
      // enable
      {{0x601, {0x23, 0x00, 0x18, 0x01, 0x81, 0x01, 0x00, 0xC0}}, dl_ok(0x00, 0x18, 0x01)},
      {{0x601, {0x2F, 0x00, 0x1A, 0x00, 0x00, 0, 0, 0}}, dl_ok(0x00, 0x1A, 0x00)},
      {{0x601, {0x23, 0x00, 0x1A, 0x01, 0x10, 0x00, 0x41, 0x60}}, dl_ok(0x00, 0x1A, 0x01)},
      {{0x601, {0x23, 0x00, 0x1A, 0x02, 0x20, 0x00, 0x64, 0x60}}, dl_ok(0x00, 0x1A, 0x02)},
      {{0x601, {0x2F, 0x00, 0x1A, 0x00, 0x02, 0, 0, 0}}, dl_ok(0x00, 0x1A, 0x00)},
      {{0x601, {0x2F, 0x00, 0x18, 0x02, 0x01, 0, 0, 0}}, dl_ok(0x00, 0x18, 0x02)},
      {{0x601, {0x23, 0x00, 0x18, 0x01, 0x81, 0x01, 0x00, 0x40}}, dl_ok(0x00, 0x18, 0x01)},
      // 0x1017 producer 100 ms (U16); 0x1016:01 consumer of node 0x7F, 300 ms
      {{0x601, {0x2B, 0x17, 0x10, 0x00, 0x64, 0x00, 0, 0}}, dl_ok(0x17, 0x10, 0x00)},
      {{0x601, {0x23, 0x16, 0x10, 0x01, 0x2C, 0x01, 0x7F, 0x00}}, dl_ok(0x16, 0x10, 0x01)},
      // 0x60C2:02 = -3 (I8), 0x60C2:01 = 1 ms
      {{0x601, {0x2F, 0xC2, 0x60, 0x02, 0xFD, 0, 0, 0}}, dl_ok(0xC2, 0x60, 0x02)},
      {{0x601, {0x2F, 0xC2, 0x60, 0x01, 0x01, 0, 0, 0}}, dl_ok(0xC2, 0x60, 0x01)},
      // 0x6060 = 8 (CSP), read back 0x6061
      {{0x601, {0x2F, 0x60, 0x60, 0x00, 0x08, 0, 0, 0}}, dl_ok(0x60, 0x60, 0x00)},
      {{0x601, {0x40, 0x61, 0x60, 0x00, 0, 0, 0, 0}},
       {0x581, {0x4F, 0x61, 0x60, 0x00, 0x08, 0x00, 0x00, 0x00}}},
  };
}

// Statuswords the test drive reports (CiA 402 patterns + remote bit 9).
constexpr std::uint16_t kSwSwitchOnDisabled = 0x0250;
constexpr std::uint16_t kSwReadyToSwitchOn = 0x0231;
constexpr std::uint16_t kSwSwitchedOn = 0x0233;
constexpr std::uint16_t kSwOperationEnabled = 0x0237;
constexpr std::uint16_t kSwFault = 0x0218;

constexpr auto kSyncPeriod = milliseconds(1);        // as the scripted boot writes (0x60C2)
constexpr auto kReplyDelay = microseconds(200);      // SYNC to TPDO1, on the drive
constexpr auto kDriveHeartbeat = milliseconds(100);  // as the boot writes (0x1017)
/// Timers on the clock while a lifecycle call waits in its state-machine walk: the master's
/// heartbeat producer, its heartbeat check, SYNC, and the walk's pause between two looks.
constexpr std::size_t kWalkWaiting = 4;

/// Longest wait for what the arm must send or take in next (only a failing test waits it out).
constexpr double kEventWait_s = 10.0;

/// When it goes out of scope, ends a lifecycle call still waiting on the clock (a test that
/// failed half-way): moves the clock on until the call gives up on its timeouts, so that the
/// test fails instead of hanging in the future's destructor.
class EndsOnTheClock {
 public:
  EndsOnTheClock(ManualClock& clock, std::future<std::error_code>& call)
      : clock_(clock), call_(call) {}
  ~EndsOnTheClock() {
    while (call_.valid() && call_.wait_for(milliseconds(1)) != std::future_status::ready)
      clock_.advance(milliseconds(100));
  }
  EndsOnTheClock(const EndsOnTheClock&) = delete;
  EndsOnTheClock& operator=(const EndsOnTheClock&) = delete;

 private:
  ManualClock& clock_;
  std::future<std::error_code>& call_;
};

/// A one-node drive played by the test thread in lock-step with the clock, after the scripted
/// boot: answers NMT, SDO (an object table), RPDO1 + SYNC with TPDO1 kReplyDelay after the
/// SYNC, heartbeats every 100 ms. The clock moves only in cycle(), so the arm sees each frame
/// at an instant the test chose.
class TestDrive {
 public:
  TestDrive(CanPeer& peer, ManualClock& clock, CanopenArm& arm, std::int32_t position)
      : position_counts(position), peer_(peer), clock_(clock), arm_(arm) {}

  bool heartbeats = true;
  bool profile_position = false;
  std::uint16_t sw = kSwSwitchOnDisabled;
  std::int32_t position_counts;
  /// Controlwords and targets of the RPDO1 taken at each SYNC; NMT and SDO requests.
  std::vector<std::uint16_t> controlwords;
  std::vector<std::int32_t> targets;
  std::vector<RawFrame> nmt, sdo;
  std::uint64_t syncs = 0;  ///< SYNCs received
  std::uint64_t tpdos = 0;  ///< TPDO1s sent
  Clock::Duration last_heartbeat{};
  /// When the next cycle() moves the clock to (its SYNC).
  [[nodiscard]] Clock::Duration next_sync() const {
    return sync_grid_ ? next_sync_ : clock_.now() + kSyncPeriod;
  }

  /// An EMCY with `code` at the next reply (the drive then in Fault).
  void fault(std::uint16_t code) { pending_emcy_ = code; }

  /// One SYNC period: the clock to the next SYNC (the arm sends RPDO1 and SYNC, the drive takes
  /// them), then kReplyDelay on, where the drive sends a due heartbeat, a pending EMCY and
  /// TPDO1 and waits until the arm has taken TPDO1 in. `call`: a lifecycle call running on
  /// another thread, served in between (its SDOs answered, its walk looking at the drive
  /// before the drive replies).
  void cycle(std::future<std::error_code>* call = nullptr) {
    if (!sync_grid_) {
      // The first SYNC comes one period after set_sync(), and time has stood since.
      next_sync_ = clock_.now() + kSyncPeriod;
      sync_grid_ = true;
    }
    const auto before = syncs;
    clock_.set(next_sync_);
    settle(call);
    EXPECT_EQ(syncs, before + 1) << "SYNCs at " << to_seconds(next_sync_) << " s";
    clock_.set(next_sync_ + kReplyDelay);
    settle(call);
    reply();
    next_sync_ += kSyncPeriod;
  }

  /// Runs a lifecycle call of the arm to its end, serving it and running SYNC periods while
  /// it waits in its walk.
  template <typename F>
  std::error_code run(F f) {
    auto call = std::async(std::launch::async, f);
    return run(call);
  }
  std::error_code run(std::future<std::error_code>& call) {
    EndsOnTheClock end(clock_, call);
    for (int cycles = 0;; ++cycles) {
      settle(&call);
      if (done(call)) return call.get();
      if (::testing::Test::HasFatalFailure()) return {};
      if (cycles == 10000) {
        ADD_FAILURE() << "the lifecycle call did not end in " << cycles << " SYNC periods";
        return {};
      }
      cycle(&call);
    }
  }

 private:
  static bool done(std::future<std::error_code>& call) {
    return call.wait_for(std::chrono::seconds(0)) == std::future_status::ready;
  }

  /// Serves every frame the arm has sent. With `call` running, waits until it has ended or
  /// waits in its walk; a request is in the socket before its timeout is armed, so a count
  /// taken before the socket is found empty is not a pending request's.
  void settle(std::future<std::error_code>* call) {
    for (;;) {
      const bool ended = call == nullptr || done(*call);
      const std::size_t waiting = clock_.waiting();
      if (auto f = peer_.recv(0.0)) {
        serve(*f);
        continue;
      }
      if (ended || waiting >= kWalkWaiting) return;
      if (auto f = peer_.recv(0.001)) serve(*f);
    }
  }

  void serve(const RawFrame& f) {
    if (f.id == 0x000 && f.data.size() == 2 && (f.data[1] == 1 || f.data[1] == 0)) {
      nmt.push_back(f);
      if (f.data[0] == 0x01) operational_ = true;
      if (f.data[0] == 0x80 || f.data[0] == 0x02) operational_ = false;
      if (f.data[0] == 0x82 || f.data[0] == 0x81) {
        operational_ = false;
        sw = kSwSwitchOnDisabled;
        peer_.send(0x701, {0x00});
        // The boot-up is taken in when the boot's first SDO request comes.
        const auto next = peer_.recv_except({0x77F}, kEventWait_s);
        ASSERT_TRUE(next) << "no SDO request after the boot-up";
        serve(*next);
      }
    } else if (f.id == 0x601) {
      const auto before = arm_.stats().sdo_transfers;
      answer_sdo(f);
      ASSERT_TRUE(poll_until([&] { return arm_.stats().sdo_transfers > before; }, kEventWait_s))
          << "the arm did not take the SDO reply in";
    } else if (f.id == 0x201 && f.data.size() == 6 && operational_) {
      cw_ = static_cast<std::uint16_t>(f.data[0] | (f.data[1] << 8));
      target_ = static_cast<std::int32_t>(f.data[2] | (f.data[3] << 8) | (f.data[4] << 16) |
                                          (static_cast<std::uint32_t>(f.data[5]) << 24));
      have_rpdo_ = true;
    } else if (f.id == 0x080) {
      ++syncs;
      if (!operational_) return;
      if (have_rpdo_) {
        controlwords.push_back(cw_);
        targets.push_back(target_);
        apply(cw_, prev_cw_, target_);
        prev_cw_ = cw_;
        have_rpdo_ = false;
      }
      sync_pending_ = true;
    }
  }

  void reply() {
    // After cleanup() the arm has closed its end: nothing more to send.
    if (arm_.state() == DeviceState::kUnconfigured) return;
    const auto now = clock_.now();
    if (heartbeats && now >= next_heartbeat_) {
      peer_.send(0x701, {static_cast<std::uint8_t>(operational_ ? 0x05 : 0x7F)});
      last_heartbeat = now;
      next_heartbeat_ = now + kDriveHeartbeat;
    }
    if (pending_emcy_ != 0) {
      const auto c = pending_emcy_;
      pending_emcy_ = 0;
      sw = kSwFault;
      peer_.send(0x081, {static_cast<std::uint8_t>(c & 0xFF), static_cast<std::uint8_t>(c >> 8),
                         0x21, 0, 0, 0, 0, 0});
    }
    if (!sync_pending_) return;
    sync_pending_ = false;
    if (!operational_) return;  // NMT stopped or pre-operational since the SYNC: no PDOs
    const auto before = arm_.stats().tpdo_sets;
    const std::uint16_t s = sw;
    const std::int32_t p = position_counts;
    peer_.send(
        0x181,
        {static_cast<std::uint8_t>(s & 0xFF), static_cast<std::uint8_t>(s >> 8),
         static_cast<std::uint8_t>(p & 0xFF), static_cast<std::uint8_t>((p >> 8) & 0xFF),
         static_cast<std::uint8_t>((p >> 16) & 0xFF), static_cast<std::uint8_t>((p >> 24) & 0xFF)});
    ++tpdos;
    // The heartbeat and EMCY went before it, so they are in as well.
    ASSERT_TRUE(poll_until([&] { return arm_.stats().tpdo_sets > before; }, kEventWait_s))
        << "the arm did not take TPDO1 in";
  }

  // CiA 402 device control (the transitions of the state diagram used here).
  void apply(std::uint16_t cw, std::uint16_t prev_cw, std::int32_t target) {
    std::uint16_t s = sw & 0x6F;
    const bool fault_reset_edge = (cw & 0x80) && !(prev_cw & 0x80);
    if ((sw & 0x4F) == 0x08) {  // Fault
      if (fault_reset_edge) sw = kSwSwitchOnDisabled;
      return;
    }
    std::uint16_t next = sw;
    if ((cw & 0x02) == 0) {
      next = kSwSwitchOnDisabled;  // disable voltage
    } else if ((cw & 0x87) == 0x06) {
      next = kSwReadyToSwitchOn;  // shutdown
    } else if ((cw & 0x8F) == 0x07 && (s == 0x21 || s == 0x27)) {
      next = kSwSwitchedOn;  // switch on / disable operation
    } else if ((cw & 0x8F) == 0x0F && (s == 0x23 || s == 0x27)) {
      next = kSwOperationEnabled;
    }
    if ((next & 0x6F) == 0x27) {
      if (!profile_position) {
        position_counts = target;  // CSP: the set-point is taken at the SYNC
      } else {
        // Profile position: bit 4 rising edge = new set-point, acknowledged by bit 12 while high.
        std::uint16_t extra = sw & (0x1000 | 0x0400);
        if ((cw & 0x10) && !(prev_cw & 0x10)) {
          pp_target_ = target;
          extra |= 0x1000;
        }
        if (!(cw & 0x10)) extra &= static_cast<std::uint16_t>(~0x1000);
        // Moves 500 counts per SYNC toward the set-point.
        std::int32_t p = position_counts;
        p += std::clamp(pp_target_ - p, -500, 500);
        position_counts = p;
        extra = static_cast<std::uint16_t>((extra & ~0x0400) | (p == pp_target_ ? 0x0400 : 0));
        next = static_cast<std::uint16_t>(kSwOperationEnabled | extra);
      }
    }
    sw = next;
  }

  void answer_sdo(const RawFrame& f) {
    sdo.push_back(f);
    const std::uint8_t lo = f.data[1], hi = f.data[2], sub = f.data[3];
    const std::uint16_t index = static_cast<std::uint16_t>(lo | (hi << 8));
    if ((f.data[0] & 0xE0) == 0x20) {  // initiate download, expedited
      peer_.send(0x581, {0x60, lo, hi, sub, 0, 0, 0, 0});
      if (index == 0x6060) mode_ = f.data[4];
      return;
    }
    if (f.data[0] == 0x40) {  // initiate upload
      std::uint32_t v = 0;
      std::uint8_t cmd = 0x43;
      switch (index) {
        case 0x1000:
          v = 0x00020192;
          break;
        case 0x1018:
          v = sub == 1 ? 0x0C0D : 0x0402;
          break;
        case 0x6502:
          v = 0x81;
          break;
        case 0x6061:
          v = mode_;
          cmd = 0x4F;
          break;
        case 0x6064:
          v = static_cast<std::uint32_t>(position_counts);
          break;
        default:
          peer_.send(0x581, {0x80, lo, hi, sub, 0x00, 0x00, 0x02, 0x06});
          return;
      }
      peer_.send(0x581,
                 {cmd, lo, hi, sub, static_cast<std::uint8_t>(v & 0xFF),
                  static_cast<std::uint8_t>((v >> 8) & 0xFF),
                  static_cast<std::uint8_t>((v >> 16) & 0xFF), static_cast<std::uint8_t>(v >> 24)});
    }
  }

  CanPeer& peer_;
  ManualClock& clock_;
  CanopenArm& arm_;
  bool operational_ = false;
  bool have_rpdo_ = false;
  bool sync_pending_ = false;
  bool sync_grid_ = false;
  Clock::Duration next_sync_{};
  Clock::Duration next_heartbeat_{};
  std::uint16_t cw_ = 0, prev_cw_ = 0;
  std::int32_t target_ = 0;
  std::uint16_t pending_emcy_ = 0;
  std::uint8_t mode_ = 8;
  std::int32_t pp_target_ = 0;
};

/// One joint at node 1 on `clock`, SYNC every 1 ms (the contract's scripted boot writes
/// 0x60C2:01 = 1 ms): nothing times out unless the test moves the clock, so the timeouts are
/// the defaults and are checked exactly.
CanopenArmConfig manual_time_config(const std::string& path, const Clock& clock) {
  CanopenArmConfig c;
  c.bus = "unix:" + path;
  c.joints = default_canopen_joints(1);
  c.joints[0].lower_rad = -3.0;
  c.joints[0].upper_rad = 3.0;
  c.sync_period_s = to_seconds(kSyncPeriod);
  c.clock = &clock;
  return c;
}

/// Counts of `rad` on joint 0 (no offset, direction +1, 17-bit encoder): round(q * cpr / 2pi).
std::int32_t counts_of(double rad) {
  return static_cast<std::int32_t>(std::lround(rad * 131072 / (2 * std::numbers::pi)));
}

std::string seconds_text(Clock::Duration d) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3f s", to_seconds(d));
  return buf;
}

class ArmTest : public ::testing::Test {
 protected:
  ArmTest() : listener(temp_socket("arm")) {}

  CanopenArmConfig config() { return manual_time_config(listener.path(), clock); }

  /// Commands joint 0 to `rad` for one SYNC period (in CSP the drive is there at the SYNC
  /// after the write), then writes it once more; `counts` is where that is in counts.
  static void move_to(CanopenArm& arm, TestDrive& drive, double rad, std::int32_t& counts) {
    JointCommand cmd;
    cmd.count = 1;
    cmd.position_rad[0] = rad;
    counts = counts_of(rad);
    ASSERT_TRUE(arm.write(cmd));
    drive.cycle();
    ASSERT_EQ(drive.position_counts, counts);
    ASSERT_TRUE(arm.write(cmd));
  }

  /// configure() with the scripted boot, the node answering every request 1 ms after it;
  /// leaves the peer connected.
  void scripted_configure(CanopenArm& arm) {
    const auto reply_delay = [this] { clock.advance(milliseconds(1)); };
    auto fut = std::async(std::launch::async, [&] { return arm.configure(); });
    EndsOnTheClock end(clock, fut);
    const int fd = listener.accept(kEventWait_s);
    ASSERT_GE(fd, 0) << "the driver did not connect";
    peer.adopt(fd);
    auto f = peer.recv_except({0x77F}, kEventWait_s);
    ASSERT_TRUE(f);
    EXPECT_EQ(*f, (RawFrame{0x000, {0x82, 0x01}})) << to_text(*f);
    reply_delay();
    peer.send(0x701, {0x00});
    for (const auto& [req, reply] : boot_script_node1()) {
      auto got = peer.recv_except({0x77F}, kEventWait_s);
      ASSERT_TRUE(got) << "nothing received, expected " << to_text(req);
      ASSERT_EQ(*got, req) << "got " << to_text(*got) << ", expected " << to_text(req);
      reply_delay();
      peer.send(reply.id, reply.data);
    }
    const auto ec = fut.get();
    ASSERT_FALSE(ec) << arm.last_error();
    EXPECT_EQ(arm.state(), DeviceState::kInactive);
  }

  ManualClock clock;
  SeqpacketListener listener;
  CanPeer peer;
};

TEST_F(ArmTest, BootSequenceIsTheContractsFrameByFrame) {
  CanopenArm arm(config());
  scripted_configure(arm);
  const auto info = arm.node_info();
  ASSERT_EQ(info.size(), 1U);
  EXPECT_NE(info[0].find("vendor 0x00000C0D product 0x00000402"), std::string::npos) << info[0];
  // The boot-up and every SDO reply came 1 ms after its request.
  EXPECT_DOUBLE_EQ(arm.stats().boot_time_s,
                   to_seconds(milliseconds(1) * (1 + boot_script_node1().size())));
}

TEST_F(ArmTest, EnablesWithoutMovingThenFollowsClampedCommandsAndHoldsWhenTheyStop) {
  auto cfg = config();
  cfg.joints[0].upper_rad = 1.0;
  CanopenArm arm(cfg);
  scripted_configure(arm);
  TestDrive drive(peer, clock, arm, 1000);
  const auto sync_on = clock.now();  // activate()'s SDO takes no time: SYNC starts now
  ASSERT_FALSE(drive.run([&] { return arm.activate(); })) << arm.last_error();
  EXPECT_EQ(arm.state(), DeviceState::kActive);
  // The walk: shutdown, switch on, enable operation, every target the actual position.
  const auto& cws = drive.controlwords;
  const auto first = std::find(cws.begin(), cws.end(), 0x0006);
  ASSERT_NE(first, cws.end());
  const auto on = std::find(first, cws.end(), 0x0007);
  ASSERT_NE(on, cws.end());
  EXPECT_NE(std::find(on, cws.end(), 0x000F), cws.end());
  for (auto t : drive.targets) EXPECT_EQ(t, 1000);
  // The NMT start came before the walk, and the walk took the SYNC periods it ran.
  ASSERT_FALSE(drive.nmt.empty());
  EXPECT_EQ(drive.nmt[0], (RawFrame{0x000, {0x01, 0x01}}));
  EXPECT_DOUBLE_EQ(arm.stats().enable_time_s,
                   to_seconds(kSyncPeriod * static_cast<int>(drive.syncs)));

  // The set of the last SYNC, stamped when its TPDO1 came.
  JointState js;
  ASSERT_TRUE(arm.read(js));
  EXPECT_NEAR(js.position_rad[0], 1000 * 2 * std::numbers::pi / 131072, 1e-9);
  EXPECT_DOUBLE_EQ(js.t_s, to_seconds(clock.now()));

  // A command inside the limits goes out in counts at the next SYNC.
  JointCommand cmd;
  cmd.count = 1;
  cmd.position_rad[0] = 0.1;
  ASSERT_TRUE(arm.write(cmd));
  drive.cycle();
  EXPECT_EQ(drive.targets.back(), counts_of(0.1));
  EXPECT_EQ(drive.position_counts, counts_of(0.1));
  const auto seq0 = js.seq;
  ASSERT_TRUE(arm.read(js));
  EXPECT_NEAR(js.position_rad[0], 0.1, 1e-4);
  EXPECT_EQ(js.seq, seq0 + 1);  // one TPDO set per SYNC
  // Beyond the upper limit: clamped to 1 rad, at every SYNC that takes the command.
  cmd.position_rad[0] = 2.5;
  const std::int32_t limit = counts_of(1.0);
  ASSERT_TRUE(arm.write(cmd));
  const auto written = clock.now();
  drive.cycle();
  EXPECT_EQ(drive.position_counts, limit);
  EXPECT_EQ(arm.stats().clamped_commands, 1U);
  // No more commands: the SYNCs within stale_command_timeout_s of the write take it (0.8,
  // 1.8 ... 49.8 ms after it); the first one after holds the measured position.
  const auto stale = from_seconds(cfg.stale_command_timeout_s);
  std::uint64_t fresh = 1;
  while (drive.next_sync() - written <= stale) {
    drive.cycle();
    ++fresh;
    ASSERT_EQ(arm.stats().stale_holds, 0U)
        << "held " << seconds_text(clock.now() - written) << " after the write";
  }
  EXPECT_EQ(fresh, 50U);
  EXPECT_EQ(arm.stats().clamped_commands, fresh);
  drive.cycle();
  EXPECT_EQ(arm.stats().stale_holds, 1U);
  EXPECT_EQ(arm.stats().clamped_commands, fresh);  // the hold is no clamped command
  EXPECT_EQ(drive.targets.back(), limit);
  EXPECT_EQ(drive.position_counts, limit);
  for (auto t : drive.targets) EXPECT_LE(t, limit);
  // One SYNC per period since activate() started it, each with a set-point, each answered by
  // a complete TPDO set kReplyDelay later.
  const auto st = arm.stats();
  EXPECT_EQ(st.syncs, static_cast<std::uint64_t>((clock.now() - sync_on) / kSyncPeriod));
  EXPECT_EQ(st.syncs, drive.syncs);
  EXPECT_EQ(drive.targets.size(), drive.syncs);
  EXPECT_EQ(st.tpdo_sets, drive.syncs);
  EXPECT_EQ(drive.tpdos, drive.syncs);
  EXPECT_EQ(st.incomplete_sets, 0U);
  EXPECT_EQ(st.sync_overruns, 0U);
  EXPECT_GT(st.tpdo_sets, 50U);
  EXPECT_DOUBLE_EQ(st.sync_period_p50_s, to_seconds(kSyncPeriod));
  EXPECT_DOUBLE_EQ(st.sync_period_max_s, to_seconds(kSyncPeriod));
  EXPECT_DOUBLE_EQ(st.round_trip_p50_s, to_seconds(kReplyDelay));
  EXPECT_DOUBLE_EQ(st.round_trip_max_s, to_seconds(kReplyDelay));

  ASSERT_FALSE(drive.run([&] { return arm.deactivate(); })) << arm.last_error();
  EXPECT_EQ(arm.state(), DeviceState::kInactive);
  const auto down = drive.controlwords;
  const auto dis = std::find(down.rbegin(), down.rend(), 0x0007);
  EXPECT_NE(dis, down.rend());
  EXPECT_EQ(down.back(), 0x0006);
  EXPECT_EQ(drive.sw, kSwReadyToSwitchOn);
  ASSERT_FALSE(drive.run([&] { return arm.cleanup(); }));
  // Cleanup switched the node's consumer of our heartbeat off and put it pre-operational.
  ASSERT_FALSE(drive.sdo.empty());
  EXPECT_EQ(drive.sdo.back(), (RawFrame{0x601, {0x23, 0x16, 0x10, 0x01, 0x00, 0x00, 0x00, 0x00}}));
  ASSERT_FALSE(drive.nmt.empty());
  EXPECT_EQ(drive.nmt.back(), (RawFrame{0x000, {0x80, 0x01}})) << to_text(drive.nmt.back());
}

TEST_F(ArmTest, EmcyFaultsTheArmNamingTheNodeAndResetWalksBackToOperationEnabled) {
  CanopenArm arm(config());
  scripted_configure(arm);
  TestDrive drive(peer, clock, arm, -5000);
  ASSERT_FALSE(drive.run([&] { return arm.activate(); })) << arm.last_error();
  drive.cycle();
  ASSERT_EQ(arm.state(), DeviceState::kActive);
  drive.fault(0x8611);
  drive.cycle();
  // The EMCY went just before the period's TPDO1: the arm is in fault once that is in.
  ASSERT_EQ(arm.state(), DeviceState::kFault);
  EXPECT_EQ(arm.stats().emcy_received, 1U);
  const std::string e = arm.last_error();
  EXPECT_NE(e.find("node 1 (joint 1): EMCY 0x8611 following error (error register: generic, device "
                   "profile)"),
            std::string::npos)
      << e;
  JointState js;
  EXPECT_FALSE(arm.read(js));
  ASSERT_FALSE(drive.run([&] { return arm.reset(); })) << arm.last_error();
  EXPECT_EQ(arm.state(), DeviceState::kActive);
  EXPECT_EQ(drive.sw, kSwOperationEnabled);
  // The fault reset was a rising edge of bit 7, and no target left the actual position.
  const auto& cws = drive.controlwords;
  EXPECT_NE(std::find(cws.begin(), cws.end(), 0x0080), cws.end());
  for (auto t : drive.targets) EXPECT_EQ(t, -5000);
  EXPECT_TRUE(arm.last_error().empty()) << arm.last_error();
}

TEST_F(ArmTest, ResetRightAfterAMoveHoldsWhereTheJointIsNotWhereItWasEnabled) {
  const auto cfg = config();
  CanopenArm arm(cfg);
  scripted_configure(arm);
  TestDrive drive(peer, clock, arm, 1000);
  ASSERT_FALSE(drive.run([&] { return arm.activate(); })) << arm.last_error();
  std::int32_t moved = 0;
  ASSERT_NO_FATAL_FAILURE(move_to(arm, drive, 0.1, moved));
  const auto last_write = clock.now();
  drive.fault(0x7121);
  drive.cycle();
  ASSERT_EQ(arm.state(), DeviceState::kFault);
  const std::size_t before = drive.targets.size();
  ASSERT_FALSE(drive.run([&] { return arm.reset(); })) << arm.last_error();
  // Within stale_command_timeout_s of the last command, so the stale watchdog did not hold.
  EXPECT_LE(clock.now() - last_write, from_seconds(cfg.stale_command_timeout_s));
  EXPECT_EQ(arm.stats().stale_holds, 0U);
  const auto& targets = drive.targets;
  ASSERT_GT(targets.size(), before);
  for (std::size_t i = before; i < targets.size(); ++i)
    EXPECT_EQ(targets[i], moved) << "target " << i;
}

TEST_F(ArmTest, DeactivateRightAfterAMoveHoldsWhereTheJointIsNotWhereItWasEnabled) {
  const auto cfg = config();
  CanopenArm arm(cfg);
  scripted_configure(arm);
  TestDrive drive(peer, clock, arm, 1000);
  ASSERT_FALSE(drive.run([&] { return arm.activate(); })) << arm.last_error();
  std::int32_t moved = 0;
  ASSERT_NO_FATAL_FAILURE(move_to(arm, drive, 0.1, moved));
  const auto last_write = clock.now();
  const std::size_t before = drive.targets.size();
  ASSERT_FALSE(drive.run([&] { return arm.deactivate(); })) << arm.last_error();
  // Within stale_command_timeout_s of the last command, so the stale watchdog did not hold.
  EXPECT_LE(clock.now() - last_write, from_seconds(cfg.stale_command_timeout_s));
  EXPECT_EQ(arm.stats().stale_holds, 0U);
  const auto& targets = drive.targets;
  ASSERT_GT(targets.size(), before);
  for (std::size_t i = before; i < targets.size(); ++i)
    EXPECT_EQ(targets[i], moved) << "target " << i;
}

TEST_F(ArmTest, FaultStatuswordWithoutEmcyIsAFaultToo) {
  CanopenArm arm(config());
  scripted_configure(arm);
  TestDrive drive(peer, clock, arm, 0);
  ASSERT_FALSE(drive.run([&] { return arm.activate(); })) << arm.last_error();
  drive.cycle();
  ASSERT_EQ(arm.state(), DeviceState::kActive);
  drive.sw = kSwFault;
  drive.cycle();
  // In fault as the first TPDO1 with the Fault statusword is in.
  ASSERT_EQ(arm.state(), DeviceState::kFault);
  EXPECT_EQ(arm.stats().emcy_received, 0U);
  EXPECT_NE(arm.last_error().find("node 1 (joint 1): drive in fault (statusword 0x0218)"),
            std::string::npos)
      << arm.last_error();
}

TEST_F(ArmTest, LostHeartbeatFaultsAndResetBootsTheNodeAgain) {
  auto cfg = config();
  cfg.heartbeat_timeout_s = 0.25;
  CanopenArm arm(cfg);
  scripted_configure(arm);
  TestDrive drive(peer, clock, arm, 300);
  ASSERT_FALSE(drive.run([&] { return arm.activate(); })) << arm.last_error();
  // Heartbeats through for a while (the drive's first went with the walk's first TPDO1).
  while (clock.now() < milliseconds(150)) drive.cycle();
  ASSERT_EQ(arm.state(), DeviceState::kActive);
  drive.heartbeats = false;
  const auto last = drive.last_heartbeat;
  // The master checks every 10 ms from its start at t = 0: the first check at which the
  // last heartbeat is more than heartbeat_timeout_s old faults, in the period of its SYNC.
  const auto check = milliseconds(10);
  const auto lost_at = ((last + from_seconds(cfg.heartbeat_timeout_s)) / check + 1) * check;
  while (drive.next_sync() < lost_at) {
    drive.cycle();
    ASSERT_EQ(arm.state(), DeviceState::kActive)
        << seconds_text(clock.now() - last) << " after the last heartbeat";
  }
  drive.cycle();
  ASSERT_EQ(arm.state(), DeviceState::kFault);
  EXPECT_EQ(arm.last_error(),
            "node 1 (joint 1): heartbeat lost (none for " + seconds_text(lost_at - last) + ")");
  drive.heartbeats = true;
  ASSERT_FALSE(drive.run([&] { return arm.reset(); })) << arm.last_error();
  EXPECT_EQ(arm.state(), DeviceState::kActive);
  // The reset booted the node again: NMT reset communication, then NMT start.
  bool reset_comm = false, start_after = false;
  for (const auto& f : drive.nmt) {
    if (f == RawFrame{0x000, {0x82, 0x01}}) reset_comm = true;
    if (reset_comm && f == RawFrame{0x000, {0x01, 0x01}}) start_after = true;
  }
  EXPECT_TRUE(reset_comm);
  EXPECT_TRUE(start_after);
}

TEST_F(ArmTest, ProfilePositionUsesTheNewSetPointHandshake) {
  auto cfg = config();
  cfg.mode = CanopenMode::kProfilePosition;
  CanopenArm arm(cfg);
  // Boot with the script up to the mode, answered by the drive's object table instead.
  auto configure = std::async(std::launch::async, [&] { return arm.configure(); });
  EndsOnTheClock end(clock, configure);
  const int fd = listener.accept(kEventWait_s);
  ASSERT_GE(fd, 0);
  peer.adopt(fd);
  TestDrive drive(peer, clock, arm, 0);
  drive.profile_position = true;
  ASSERT_FALSE(drive.run(configure)) << arm.last_error();
  ASSERT_FALSE(drive.nmt.empty());
  // Profile parameters and mode 1 were written.
  bool velocity = false, mode1 = false;
  for (const auto& f : drive.sdo) {
    if (f.data[1] == 0x81 && f.data[2] == 0x60) velocity = true;
    if (f == RawFrame{0x601, {0x2F, 0x60, 0x60, 0x00, 0x01, 0, 0, 0}}) mode1 = true;
  }
  EXPECT_TRUE(velocity);
  EXPECT_TRUE(mode1);
  ASSERT_FALSE(drive.run([&] { return arm.activate(); })) << arm.last_error();
  JointCommand cmd;
  cmd.count = 1;
  cmd.position_rad[0] = 0.2;
  const std::int32_t want = counts_of(0.2);
  // The drive moves 500 counts per SYNC once it has the set-point: there within 2 s of SYNCs.
  int periods = 0;
  for (; periods < 2000; ++periods) {
    ASSERT_TRUE(arm.write(cmd));
    drive.cycle();
    if (drive.position_counts == want && arm.drive_status()[0].target_reached) break;
  }
  ASSERT_LT(periods, 2000) << "at " << drive.position_counts << " of " << want << " counts";
  EXPECT_GE(periods + 1, (want + 499) / 500);
  // Controlwords: enable operation with change immediately (0x2F), then bit 4 up (0x3F) until
  // the acknowledge, then down again.
  const auto& cws = drive.controlwords;
  const auto up = std::find(cws.begin(), cws.end(), 0x003F);
  ASSERT_NE(up, cws.end());
  EXPECT_NE(std::find(up, cws.end(), 0x002F), cws.end());
}

TEST(CanopenArmBoot, SilentNodeFailsAfterTheConfiguredAttempts) {
  SeqpacketListener listener(temp_socket("silent"));
  ManualClock clock;
  auto cfg = manual_time_config(listener.path(), clock);
  // 53 ms: no heartbeat check (every 10 ms) or heartbeat (100 ms) of the master falls on an
  // attempt's end (53, 106, 159 ms), so that none is due while the driver stops its master.
  cfg.boot_timeout_s = 0.053;
  cfg.boot_attempts = 3;
  const auto boot_timeout = from_seconds(cfg.boot_timeout_s);
  CanopenArm arm(cfg);
  auto fut = std::async(std::launch::async, [&] { return arm.configure(); });
  CanPeer peer;
  const int fd = listener.accept(kEventWait_s);
  ASSERT_GE(fd, 0);
  peer.adopt(fd);
  for (int attempt = 1; attempt <= 3; ++attempt) {
    const auto f = peer.recv_except({0x77F}, kEventWait_s);
    ASSERT_TRUE(f) << "no NMT reset communication for attempt " << attempt;
    EXPECT_EQ(*f, (RawFrame{0x000, {0x82, 0x01}})) << to_text(*f);
    clock.wait_until_waiting(3);  // the master's heartbeat and check, the boot-up wait
    clock.advance(boot_timeout - nanoseconds(1));
    EXPECT_FALSE(peer.recv_except({0x77F}, 0.0).has_value())
        << "attempt " << attempt << " ended before its " << cfg.boot_timeout_s << " s";
    EXPECT_EQ(fut.wait_for(std::chrono::seconds(0)), std::future_status::timeout);
    clock.advance(nanoseconds(1));
  }
  EXPECT_TRUE(fut.get());
  EXPECT_FALSE(peer.recv_except({0x77F}, 0.0).has_value()) << "a fourth attempt";
  EXPECT_EQ(clock.now(), boot_timeout * 3);
  EXPECT_EQ(arm.last_error(), "node 1: no boot-up after 3 attempts");
  EXPECT_EQ(arm.state(), DeviceState::kUnconfigured);
}

TEST(CanopenArmBoot, SilentSdoFailsTheBootAfterTheSdoTimeoutAndItsRetry) {
  SeqpacketListener listener(temp_socket("sdo"));
  ManualClock clock;
  CanopenArm arm(manual_time_config(listener.path(), clock));
  const auto sdo_timeout = from_seconds(CanopenArmConfig{}.sdo_timeout_s);
  auto fut = std::async(std::launch::async, [&] { return arm.configure(); });
  CanPeer peer;
  const int fd = listener.accept(kEventWait_s);
  ASSERT_GE(fd, 0);
  peer.adopt(fd);
  ASSERT_TRUE(peer.recv_id(0x000, kEventWait_s));
  // The boot-up at 3 ms: the SDO timeouts end at 103 and 203 ms, off the master's heartbeat
  // check (every 10 ms), so that none is due while the driver stops its master.
  clock.advance(milliseconds(3));
  peer.send(0x701, {0x00});
  const RawFrame upload_device_type{0x601, {0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0}};
  for (int attempt = 1; attempt <= 2; ++attempt) {
    const auto f = peer.recv_except({0x77F}, kEventWait_s);
    ASSERT_TRUE(f) << "no upload of 0x1000 in attempt " << attempt;
    EXPECT_EQ(*f, upload_device_type) << to_text(*f);
    clock.wait_until_waiting(3);  // the master's heartbeat and check, the SDO timeout
    clock.advance(sdo_timeout - nanoseconds(1));
    EXPECT_FALSE(peer.recv_except({0x77F}, 0.0).has_value())
        << "attempt " << attempt << " timed out early";
    EXPECT_EQ(fut.wait_for(std::chrono::seconds(0)), std::future_status::timeout);
    clock.advance(nanoseconds(1));
    // The timed-out transfer is aborted: 0x05040000 "SDO protocol timed out" (CiA 301).
    const auto abort = peer.recv_except({0x77F}, kEventWait_s);
    ASSERT_TRUE(abort) << "no abort after attempt " << attempt;
    EXPECT_EQ(*abort, (RawFrame{0x601, {0x80, 0x00, 0x10, 0x00, 0x00, 0x00, 0x04, 0x05}}))
        << to_text(*abort);
  }
  EXPECT_TRUE(fut.get());
  EXPECT_EQ(clock.now(), milliseconds(3) + sdo_timeout * 2);
  EXPECT_NE(arm.last_error().find("no reply within 0.100 s (2 attempts)"), std::string::npos)
      << arm.last_error();
}

TEST(CanopenArmBoot, DeviceThatIsNotACia402DriveIsRefused) {
  SeqpacketListener listener(temp_socket("type"));
  ManualClock clock;  // no SDO timeout while the test thread is descheduled
  CanopenArm arm(manual_time_config(listener.path(), clock));
  auto fut = std::async(std::launch::async, [&] { return arm.configure(); });
  CanPeer peer;
  const int fd = listener.accept(kEventWait_s);
  ASSERT_GE(fd, 0);
  peer.adopt(fd);
  ASSERT_TRUE(peer.recv_id(0x000, kEventWait_s));
  peer.send(0x701, {0x00});
  ASSERT_TRUE(peer.recv_id(0x601, kEventWait_s));
  peer.send(0x581, {0x43, 0x00, 0x10, 0x00, 0x91, 0x01, 0x00, 0x00});  // profile 401 (I/O module)
  EXPECT_TRUE(fut.get());
  EXPECT_EQ(arm.last_error(), "node 1: device type 0x00000191 is not a CiA 402 drive");
}

TEST(CanopenArmConfigTest, ValidateNamesTheBadField) {
  CanopenArmConfig c;
  c.joints = default_canopen_joints(2);
  c.joints[1].node_id = 1;
  try {
    validate(c);
    FAIL() << "repeated node ID accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("joints[1].node_id 1 repeats joints[0]"),
              std::string::npos)
        << e.what();
  }
  c.joints[1].node_id = 0x7F;
  EXPECT_THROW(validate(c), std::invalid_argument);  // the master's ID
  c.joints[1].node_id = 2;
  c.sync_period_s = 0.0015;
  EXPECT_THROW(validate(c), std::invalid_argument);  // not whole ms
  c.sync_period_s = 0.002;
  EXPECT_NO_THROW(validate(c));
}

TEST(CanopenArmConfigTest, CountsAndRadiansFollowTheContractFormula) {
  CanopenJointConfig j;
  j.zero_offset_counts = 1000;
  j.direction = -1;
  j.gear_ratio = 2.0;
  // counts = 1000 - round(0.5 * 2 * 131072 / 2pi) = 1000 - 20861 = -19861
  EXPECT_EQ(rad_to_counts(j, 131072, 0.5), -19861);
  EXPECT_NEAR(counts_to_rad(j, 131072, -19861), 0.5, 1e-4);
  EXPECT_EQ(rad_to_counts(j, 131072, 0.0), 1000);
}

}  // namespace
}  // namespace contourd::drivers::canopen

namespace contourd::drivers::canopen {
namespace {

TEST(CanopenArmSocketCan, AMissingInterfaceOrKernelSupportIsNamedInTheError) {
  CanopenArmConfig c;
  c.bus = "can0";
  c.joints = default_canopen_joints(1);
  CanopenArm arm(c);
  EXPECT_TRUE(arm.configure());
  EXPECT_EQ(arm.state(), DeviceState::kUnconfigured);
  EXPECT_EQ(arm.last_error().rfind("bus can0: SocketCAN can0: ", 0), 0U) << arm.last_error();
}

TEST(CanopenArmSocketCan, SilentVcanBusFailsTheBootLikeTheSeqpacketOne) {
  const int fd = ::socket(PF_CAN, SOCK_RAW, CAN_RAW);
  if (fd < 0)
    GTEST_SKIP() << "needs AF_CAN: socket(PF_CAN, SOCK_RAW, CAN_RAW) failed ("
                 << std::strerror(errno) << ")";
  ::close(fd);
  if (::if_nametoindex("vcan0") == 0)
    GTEST_SKIP() << "needs a vcan0 interface (ip link add vcan0 type vcan)";
  CanopenArmConfig c;
  c.bus = "vcan0";
  c.joints = default_canopen_joints(1);
  c.boot_timeout_s = 0.05;
  CanopenArm arm(c);
  EXPECT_TRUE(arm.configure());
  EXPECT_EQ(arm.last_error(), "node 1: no boot-up after 3 attempts");
}

}  // namespace
}  // namespace contourd::drivers::canopen
