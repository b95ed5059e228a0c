#include "contourd/drivers/dynamixel/arm_driver.hpp"

#include <algorithm>
#include <cmath>
#include <mutex>
#include <numbers>
#include <stdexcept>

#include "../serial_device.hpp"
#include "contourd/drivers/bytes.hpp"
#include "contourd/drivers/dynamixel/control_table.hpp"
#include "contourd/drivers/dynamixel/protocol.hpp"
#include "contourd/rt/triple_buffer.hpp"

namespace contourd::drivers::dynamixel {

namespace {

constexpr double kTwoPi = 2.0 * std::numbers::pi;
/// Present Velocity unit: 0.229 rpm.
constexpr double kVelocityUnitRadS = 0.229 * kTwoPi / 60.0;
/// Present Current unit on the XM430: about 2.69 mA.
constexpr double kCurrentUnitA = 0.00269;
/// Bus Watchdog (98) unit: 20 ms; 1..127 arm it.
constexpr double kBusWatchdogUnitS = 0.020;
/// Bus Watchdog reads -1 once it has tripped.
constexpr std::uint8_t kWatchdogTripped = 0xFF;

/// A clock time as the steady time point RateMeter counts in (the same rate, another epoch).
std::chrono::steady_clock::time_point meter_time(Clock::Duration t) {
  return std::chrono::steady_clock::time_point(t);
}

std::string join_ids(const std::vector<std::uint8_t>& ids) {
  std::string s;
  for (auto id : ids) s += (s.empty() ? "" : ",") + std::to_string(id);
  return s;
}

}  // namespace

void validate(const ArmConfig& c) {
  serial::validate(c.serial);
  if (c.joints.empty()) throw std::invalid_argument("dynamixel arm: joints is empty");
  if (c.joints.size() > kMaxJoints) {
    throw std::invalid_argument("dynamixel arm: " + std::to_string(c.joints.size()) +
                                " joints, at most " + std::to_string(kMaxJoints));
  }
  if (c.counts_per_revolution <= 0) {
    throw std::invalid_argument("dynamixel arm: counts_per_revolution must be > 0");
  }
  for (std::size_t i = 0; i < c.joints.size(); ++i) {
    const auto& j = c.joints[i];
    const std::string at = "dynamixel arm: joints[" + std::to_string(i) + "]";
    if (j.id > kMaxId) throw std::invalid_argument(at + ".id " + std::to_string(j.id) + " > 252");
    for (std::size_t k = 0; k < i; ++k) {
      if (c.joints[k].id == j.id) {
        throw std::invalid_argument(at + ".id " + std::to_string(j.id) + " repeats joints[" +
                                    std::to_string(k) + "]");
      }
    }
    if (j.direction != 1 && j.direction != -1) {
      throw std::invalid_argument(at + ".direction must be +1 or -1");
    }
    if (!(j.gear_ratio > 0.0) || !std::isfinite(j.gear_ratio)) {
      throw std::invalid_argument(at + ".gear_ratio must be > 0");
    }
    if (!(j.lower_rad < j.upper_rad)) {
      throw std::invalid_argument(at + ": lower_rad must be below upper_rad");
    }
    // Position mode (3) accepts 0 .. counts_per_revolution - 1, extended position mode (4)
    // ±1,048,575.
    const auto a = rad_to_counts(j, c.counts_per_revolution, j.lower_rad);
    const auto b = rad_to_counts(j, c.counts_per_revolution, j.upper_rad);
    const std::int32_t lo = c.extended_position ? -xm430::kExtendedPositionLimitCounts : 0;
    const std::int32_t hi =
        c.extended_position ? xm430::kExtendedPositionLimitCounts : c.counts_per_revolution - 1;
    if (std::min(a, b) < lo || std::max(a, b) > hi) {
      throw std::invalid_argument(
          at + ": limits [" + std::to_string(j.lower_rad) + ", " + std::to_string(j.upper_rad) +
          "] rad map to counts " + std::to_string(std::min(a, b)) + ".." +
          std::to_string(std::max(a, b)) + ", outside " +
          (c.extended_position ? "extended position mode's " : "position mode's ") +
          std::to_string(lo) + ".." + std::to_string(hi) +
          (c.extended_position ? "" : " (a geared joint needs extended_position)"));
    }
  }
  if (!(c.transaction_timeout_s > 0.0)) {
    throw std::invalid_argument("dynamixel arm: transaction_timeout_s must be > 0");
  }
  if (c.retries < 0) throw std::invalid_argument("dynamixel arm: retries must be >= 0");
  if (!(c.stale_command_timeout_s > 0.0)) {
    throw std::invalid_argument("dynamixel arm: stale_command_timeout_s must be > 0");
  }
  if (!(c.cycle_period_s >= 0.0)) {
    throw std::invalid_argument("dynamixel arm: cycle_period_s must be >= 0");
  }
  if (c.return_delay_us > 508) {
    throw std::invalid_argument("dynamixel arm: return_delay_us must be <= 508");
  }
  if (!(c.reconnect_initial_s > 0.0) || !(c.reconnect_max_s >= c.reconnect_initial_s)) {
    throw std::invalid_argument(
        "dynamixel arm: reconnect_initial_s must be > 0 and <= reconnect_max_s");
  }
  if (!(c.reboot_wait_s >= 0.0)) throw std::invalid_argument("dynamixel arm: reboot_wait_s < 0");
  if (c.bus_watchdog_s != 0.0 &&
      !(c.bus_watchdog_s >= kBusWatchdogUnitS && c.bus_watchdog_s <= 127 * kBusWatchdogUnitS)) {
    throw std::invalid_argument("dynamixel arm: bus_watchdog_s " +
                                std::to_string(c.bus_watchdog_s) +
                                " must be 0 (off) or 0.02..2.54 s (20 ms units of register 98)");
  }
  if (c.bus_watchdog_s != 0.0 && c.bus_watchdog_s <= c.cycle_period_s + c.transaction_timeout_s) {
    throw std::invalid_argument(
        "dynamixel arm: bus_watchdog_s must exceed cycle_period_s + transaction_timeout_s, or the "
        "servos stop between two cycles");
  }
}

std::int32_t rad_to_counts(const JointConfig& j, std::int32_t cpr, double q_rad) noexcept {
  const double counts = j.zero_offset_counts + j.direction * q_rad * j.gear_ratio * cpr / kTwoPi;
  return static_cast<std::int32_t>(std::lround(counts));
}

double counts_to_rad(const JointConfig& j, std::int32_t cpr, std::int32_t counts) noexcept {
  return j.direction * (counts - j.zero_offset_counts) * kTwoPi / (cpr * j.gear_ratio);
}

// ------------------------------------------------------------------------------------------

struct DynamixelArm::Impl : detail::SerialDevice {
  explicit Impl(ArmConfig c)
      : SerialDevice("dynamixel", c.serial, c.clock, c.log),
        cfg(std::move(c)),
        clock(&link.clock()),
        n(cfg.joints.size()) {
    for (const auto& j : cfg.joints) ids.push_back(j.id);
    link.set_consumer([this](std::span<const std::uint8_t> in) { on_bytes(in); });
  }

  /// A command as the tracker wrote it, stamped on the driver's clock.
  struct TimedCommand {
    JointCommand cmd;
    Clock::Duration t{};
  };

  /// Why a transaction failed (kStopped: stop_thread() cut its wait short).
  enum class TxResult { kOk, kTimeout, kLinkDown, kStopped };

  ArmConfig cfg;
  const Clock* clock;
  StatusParser parser;
  std::vector<std::uint8_t> ids;
  std::size_t n;

  // Lifecycle (state, error, link, I/O thread: SerialDevice).
  std::vector<bool> faulted = std::vector<bool>(kMaxJoints, false);
  std::vector<std::string> info;

  // Tracker <-> I/O thread.
  rt::TripleBuffer<JointState> measured;
  rt::TripleBuffer<TimedCommand> commanded;
  JointState tracker_view;  // tracker thread only
  std::atomic<Clock::Duration> active_since{};

  // I/O thread.
  std::array<std::int32_t, kMaxJoints> goal_counts{};
  std::array<std::int32_t, kMaxJoints> present_counts{};
  std::array<double, kMaxJoints> present_velocity_rad_s{};
  std::array<double, kMaxJoints> present_current_a{};
  TimedCommand latest{};
  bool have_command = false;
  bool holding = true;
  // The bus watchdog's view: when the last instruction went out, and the longest silence of
  // half its time or more not yet asked about (zero: none).
  Clock::Duration last_instruction{};
  bool sent_any = false;
  Clock::Duration watchdog_silence{};
  std::uint64_t seq = 0;

  // Reply collection for the transaction in flight (I/O side, filled by on_bytes()).
  std::uint32_t want_mask = 0;
  std::uint32_t got_mask = 0;
  std::size_t want_params = 0;
  std::array<std::uint8_t, kMaxJoints> reply_error{};
  std::array<std::array<std::uint8_t, 16>, kMaxJoints> reply_data{};

  // Stats (written by whichever thread does the I/O, read by anyone).
  std::atomic<std::uint64_t> cycles{0}, retries{0}, clamped{0}, stale_holds{0};
  std::atomic<std::uint64_t> crc_errors{0}, dropped_bytes{0};
  RateMeter cycle_rate;
  std::atomic<double> round_trip_s{0.0}, max_round_trip_s{0.0};
  std::atomic<double> round_trip_sum_s{0.0};
  std::atomic<std::uint64_t> round_trips{0};

  // ---- logging and errors ----
  void fault(const std::string& e) {
    set_error(e);
    state = DeviceState::kFault;
    log(kLogError, "fault: " + e);
  }
  std::string servo_name(std::size_t j) const {
    return "servo " + std::to_string(ids[j]) + " (joint " + std::to_string(j + 1) + ")";
  }

  // ---- transactions ----
  void on_bytes(std::span<const std::uint8_t> in) {
    while (!in.empty()) {
      in = in.subspan(parser.feed(in));
      Packet p;
      while (parser.next(p)) {
        for (std::size_t j = 0; j < n; ++j) {
          const std::uint32_t bit = 1u << j;
          if (ids[j] != p.id || (want_mask & bit) == 0 || (got_mask & bit) != 0) continue;
          // A reply of the wrong size belongs to another transaction (a late one); a status
          // error reply carries no data, so accept it with any size.
          if (p.params.size() != want_params && (p.error & 0x7F) == 0) break;
          reply_error[j] = p.error;
          std::copy_n(p.params.begin(), std::min<std::size_t>(p.params.size(), 16),
                      reply_data[j].begin());
          got_mask |= bit;
          break;
        }
      }
    }
  }

  /// Sends `packet` and collects one status packet of `params` bytes from each joint in `want`,
  /// with the retries. `got_mask` tells who answered.
  /// Called as each instruction goes out: a silence since the last one of half the bus
  /// watchdog's time (the I/O thread stalled, wherever it was) is kept for cyclic() to ask about.
  void note_silence() {
    keep_silence();
    last_instruction = link.now();
    sent_any = true;
  }

  /// Keeps the silence since the last instruction (up to now) if it is half the watchdog or more.
  void keep_silence() {
    const auto silence = link.now() - last_instruction;
    if (watchdog_units() != 0 && sent_any && silence >= from_seconds(0.5 * cfg.bus_watchdog_s) &&
        silence > watchdog_silence)
      watchdog_silence = silence;
  }

  TxResult transact(std::span<const std::uint8_t> packet, std::uint32_t want, std::size_t params) {
    for (int attempt = 0; attempt <= cfg.retries; ++attempt) {
      if (link.aborted()) return TxResult::kStopped;
      if (attempt > 0) retries.fetch_add(1, std::memory_order_relaxed);
      link.poll();  // take in anything late before clearing
      parser.clear();
      want_mask = want;
      got_mask = 0;
      want_params = params;
      reply_error.fill(0);
      const auto deadline = link.after_s(cfg.transaction_timeout_s);
      note_silence();
      if (link.write(packet, deadline)) return TxResult::kLinkDown;
      if (want == 0) return TxResult::kOk;
      link.run_until(deadline, [&] { return got_mask == want_mask; });
      crc_errors.store(parser.crc_errors(), std::memory_order_relaxed);
      dropped_bytes.store(parser.dropped_bytes(), std::memory_order_relaxed);
      if (link.link_down()) return TxResult::kLinkDown;
      if (got_mask == want) return TxResult::kOk;
      if (link.aborted()) return TxResult::kStopped;
    }
    return TxResult::kTimeout;
  }

  /// Describes a transaction that timed out, naming the silent servos.
  std::string timeout_message(std::uint32_t want, const char* what) const {
    std::vector<std::uint8_t> silent;
    for (std::size_t j = 0; j < n; ++j) {
      if ((want & (1u << j)) && !(got_mask & (1u << j))) silent.push_back(ids[j]);
    }
    const std::string tries = std::to_string(cfg.retries + 1) + " tries";
    const std::string crc = parser.crc_errors() || parser.dropped_bytes()
                                ? "; " + std::to_string(parser.crc_errors()) + " CRC errors, " +
                                      std::to_string(parser.dropped_bytes()) +
                                      " bytes dropped so far"
                                : std::string();
    if (got_mask == 0 && silent.size() > 1) {
      return "timeout: no status from servos " + join_ids(silent) + " after " + tries + " (" +
             what + crc + ")";
    }
    std::string s;
    for (std::size_t j = 0; j < n; ++j) {
      if ((want & (1u << j)) && !(got_mask & (1u << j))) {
        s += (s.empty() ? "" : "; ") + servo_name(j) + ": lost: no status after " + tries + " (" +
             what + crc + ")";
      }
    }
    return s;
  }

  /// Marks the servos of a failed transaction and returns the message (empty: no failure).
  std::string check_replies(TxResult r, std::uint32_t want, const char* what) {
    if (r == TxResult::kLinkDown) return link_message();
    if (r == TxResult::kStopped) return "stopped";
    if (r == TxResult::kTimeout) {
      for (std::size_t j = 0; j < n; ++j) {
        if ((want & (1u << j)) && !(got_mask & (1u << j))) faulted[j] = true;
      }
      return timeout_message(want, what);
    }
    std::string s;
    for (std::size_t j = 0; j < n; ++j) {
      if (!(want & (1u << j))) continue;
      const auto e = decode_status_error(reply_error[j]);
      if (e.number != 0) {
        faulted[j] = true;
        s += (s.empty() ? "" : "; ") + servo_name(j) +
             ": status error: " + error_number_meaning(e.number) + " (" + what + ")";
      }
    }
    // Alerts: read each alerting servo's Hardware Error Status (after the loop, since the read
    // reuses the reply buffers).
    const auto errors = reply_error;
    for (std::size_t j = 0; j < n; ++j) {
      if (!(want & (1u << j)) || !decode_status_error(errors[j]).alert) continue;
      faulted[j] = true;
      std::array<std::uint8_t, 16> pkt{};
      const auto len = build_read(ids[j], xm430::kHardwareErrorStatus.address, 1, pkt);
      const auto rr = transact(std::span(pkt.data(), len), 1u << j, 1);
      std::string meaning = "hardware error status unreadable";
      if (rr == TxResult::kOk) meaning = describe_hardware_error(reply_data[j][0]);
      s += (s.empty() ? "" : "; ") + servo_name(j) + ": hardware error: " + meaning;
    }
    return s;
  }

  /// Writes `value` (size bytes) at `address` of every servo, one by one with replies.
  std::string write_all(const xm430::Entry& e, std::uint32_t value, const char* what) {
    for (std::size_t j = 0; j < n; ++j) {
      std::array<std::uint8_t, 4> data{};
      bytes::put_u32_le(data, value);
      std::array<std::uint8_t, 32> pkt{};
      const auto len = build_write(ids[j], e.address, std::span(data.data(), e.size), pkt);
      const auto r = transact(std::span(pkt.data(), len), 1u << j, 0);
      if (auto s = check_replies(r, 1u << j, what); !s.empty()) return s;
    }
    return {};
  }

  std::uint32_t all_mask() const { return n >= 32 ? ~0u : (1u << n) - 1; }

  /// Pings every servo, checks the models; fills `info`. Empty string: success.
  std::string ping_all() {
    info.clear();
    for (std::size_t j = 0; j < n; ++j) {
      std::array<std::uint8_t, 16> pkt{};
      const auto len = build_ping(ids[j], pkt);
      const auto r = transact(std::span(pkt.data(), len), 1u << j, 3);
      if (auto s = check_replies(r, 1u << j, "ping"); !s.empty()) return s;
      const std::uint16_t model = bytes::get_u16_le(reply_data[j]);
      const unsigned firmware = reply_data[j][2];
      if (cfg.expected_model != 0 && model != cfg.expected_model) {
        faulted[j] = true;
        return servo_name(j) + ": model number " + std::to_string(model) + ", expected " +
               std::to_string(cfg.expected_model);
      }
      info.push_back(servo_name(j) + ": model " + std::to_string(model) + ", firmware " +
                     std::to_string(firmware));
    }
    return {};
  }

  /// Writes `value` at `e` of servo `j` (with its reply). Empty: success.
  std::string write_one(std::size_t j, const xm430::Entry& e, std::uint32_t value,
                        const char* what) {
    std::array<std::uint8_t, 4> data{};
    bytes::put_u32_le(data, value);
    std::array<std::uint8_t, 32> pkt{};
    const auto len = build_write(ids[j], e.address, std::span(data.data(), e.size), pkt);
    const auto r = transact(std::span(pkt.data(), len), 1u << j, 0);
    return check_replies(r, 1u << j, what);
  }

  /// Reads `e` (1 byte) of every servo into `out`. Empty: success.
  std::string read_all_u8(const xm430::Entry& e, std::array<std::uint8_t, kMaxJoints>& out,
                          const char* what) {
    for (std::size_t j = 0; j < n; ++j) {
      std::array<std::uint8_t, 16> pkt{};
      const auto len = build_read(ids[j], e.address, 1, pkt);
      const auto r = transact(std::span(pkt.data(), len), 1u << j, 1);
      if (auto s = check_replies(r, 1u << j, what); !s.empty()) return s;
      out[j] = reply_data[j][0];
    }
    return {};
  }

  /// Bus Watchdog (98) in its 20 ms units; 0: off.
  std::uint32_t watchdog_units() const {
    return static_cast<std::uint32_t>(std::lround(cfg.bus_watchdog_s / kBusWatchdogUnitS));
  }

  /// Holds the arm where it is: a servo whose torque is already on (a restart after a crash)
  /// keeps it, so the arm never goes limp; only a servo whose torque is off gets its EEPROM
  /// settings (return delay, operating mode). Then the profile, the goals seeded from the present
  /// positions, torque on where it was off, and the bus watchdog armed. Empty: success.
  std::string bring_up() {
    // A tripped watchdog (the previous run stopped talking) blocks goal writes until cleared.
    if (auto s = write_all(xm430::kBusWatchdog, 0, "bus watchdog clear"); !s.empty()) return s;
    std::array<std::uint8_t, kMaxJoints> torque{}, mode_now{}, delay_now{};
    if (auto s = read_all_u8(xm430::kTorqueEnable, torque, "torque enable"); !s.empty()) return s;
    if (auto s = read_all_u8(xm430::kOperatingMode, mode_now, "operating mode"); !s.empty())
      return s;
    if (auto s = read_all_u8(xm430::kReturnDelayTime, delay_now, "return delay"); !s.empty())
      return s;
    const auto mode =
        static_cast<std::uint8_t>(cfg.extended_position ? xm430::OperatingMode::kExtendedPosition
                                                        : xm430::OperatingMode::kPosition);
    const bool set_delay = cfg.return_delay_us >= 0;
    const auto delay = static_cast<std::uint8_t>(set_delay ? cfg.return_delay_us / 2 : 0);
    for (std::size_t j = 0; j < n; ++j) {
      const bool settings_ok = mode_now[j] == mode && (!set_delay || delay_now[j] == delay);
      if (torque[j] != 0 && !settings_ok) {
        // EEPROM is writable only with the torque off: the one case that lets the joint go.
        log(kLogWarning, servo_name(j) + ": torque on in operating mode " +
                             std::to_string(mode_now[j]) + " (return delay " +
                             std::to_string(delay_now[j]) +
                             "): torque off to change its settings; the joint is unheld briefly");
        if (auto s = write_one(j, xm430::kTorqueEnable, 0, "torque off"); !s.empty()) return s;
        torque[j] = 0;
      }
      if (torque[j] != 0) {
        log(kLogInfo, servo_name(j) + ": torque already on: holding its present position");
        continue;
      }
      if (set_delay && delay_now[j] != delay) {
        if (auto s = write_one(j, xm430::kReturnDelayTime, delay, "return delay"); !s.empty())
          return s;
      }
      if (mode_now[j] != mode) {
        if (auto s = write_one(j, xm430::kOperatingMode, mode, "operating mode"); !s.empty())
          return s;
      }
    }
    if (auto s = read_present(); !s.empty()) return s;
    for (std::size_t j = 0; j < n; ++j) {
      goal_counts[j] = present_counts[j];
      const double q = counts_to_rad(cfg.joints[j], cfg.counts_per_revolution, present_counts[j]);
      if (q < cfg.joints[j].lower_rad || q > cfg.joints[j].upper_rad) {
        log(kLogWarning, servo_name(j) + " is at " + std::to_string(q) +
                             " rad, outside its limits; the first command will move it inside");
      }
    }
    if (auto s = sync_write_goals(); !s.empty()) return s;
    if (auto s = write_all(xm430::kProfileAcceleration, cfg.profile_acceleration,
                           "profile acceleration");
        !s.empty())
      return s;
    if (auto s = write_all(xm430::kProfileVelocity, cfg.profile_velocity, "profile velocity");
        !s.empty())
      return s;
    for (std::size_t j = 0; j < n; ++j) {
      if (torque[j] != 0) continue;
      if (auto s = write_one(j, xm430::kTorqueEnable, 1, "torque on"); !s.empty()) return s;
    }
    if (watchdog_units() != 0) {
      if (auto s = write_all(xm430::kBusWatchdog, watchdog_units(), "bus watchdog"); !s.empty())
        return s;
    }
    holding = true;
    have_command = false;
    // The watchdog was cleared and armed afresh just now: a silence before it is no question.
    watchdog_silence = Clock::Duration::zero();
    active_since = clock->now();
    publish_measurement();
    return {};
  }

  /// Turns the bus watchdog off before the driver stops talking on purpose (the servos hold
  /// their goal without a watchdog error).
  void disarm_watchdog() {
    if (watchdog_units() == 0 || !link.is_open() || link.link_down()) return;
    if (auto s = write_all(xm430::kBusWatchdog, 0, "bus watchdog off"); !s.empty())
      log(kLogWarning, s);
  }

  /// After a silence on the bus long enough to matter (the I/O thread stalled), asks every
  /// servo whether its bus watchdog tripped: a tripped servo stopped where it was and refuses
  /// every goal, and Sync Write has no reply to say so. `silent_s`: the silence, for the message.
  /// Empty: none tripped.
  std::string check_watchdogs(double silent_s) {
    std::array<std::uint8_t, 64> pkt{};
    const auto len = build_sync_read(xm430::kBusWatchdog.address, 1, ids, pkt);
    const auto r = transact(std::span(pkt.data(), len), all_mask(), 1);
    if (auto s = check_replies(r, all_mask(), "bus watchdog read"); !s.empty()) return s;
    std::string s;
    for (std::size_t j = 0; j < n; ++j) {
      if (reply_data[j][0] != kWatchdogTripped) continue;
      faulted[j] = true;
      s += (s.empty() ? "" : "; ") + servo_name(j) + ": bus watchdog tripped: no instruction for " +
           std::to_string(std::lround(silent_s * 1e3)) + " ms, its limit " +
           std::to_string(std::lround(cfg.bus_watchdog_s * 1e3)) +
           " ms (bus_watchdog_s): it stopped where it was and refuses goals; reset() clears it "
           "and brings up again";
    }
    return s;
  }

  std::string sync_write_goals() {
    std::array<std::uint8_t, 4 * kMaxJoints> data{};
    for (std::size_t j = 0; j < n; ++j) {
      bytes::put_u32_le(std::span(data).subspan(4 * j), static_cast<std::uint32_t>(goal_counts[j]));
    }
    std::array<std::uint8_t, 128> pkt{};
    const auto len =
        build_sync_write(xm430::kGoalPosition.address, 4, ids, std::span(data.data(), 4 * n), pkt);
    const auto r = transact(std::span(pkt.data(), len), 0, 0);
    if (r == TxResult::kLinkDown) return link_message();
    return {};
  }

  /// Sync Read of present current + velocity + position (10 bytes at 126) or position alone.
  std::string read_present() {
    const bool all = cfg.read_current_and_velocity;
    const std::uint16_t address =
        all ? xm430::kPresentCurrent.address : xm430::kPresentPosition.address;
    const std::uint16_t length = all ? 10 : 4;
    std::array<std::uint8_t, 64> pkt{};
    const auto len = build_sync_read(address, length, ids, pkt);
    const auto t0 = link.now();
    const auto r = transact(std::span(pkt.data(), len), all_mask(), length);
    if (auto s = check_replies(r, all_mask(), "sync read"); !s.empty()) return s;
    const double last_s = to_seconds(link.now() - t0);
    round_trip_s.store(last_s, std::memory_order_relaxed);
    round_trip_sum_s.store(round_trip_sum_s.load(std::memory_order_relaxed) + last_s,
                           std::memory_order_relaxed);
    round_trips.fetch_add(1, std::memory_order_relaxed);
    if (last_s > max_round_trip_s.load(std::memory_order_relaxed)) {
      max_round_trip_s.store(last_s, std::memory_order_relaxed);
    }
    for (std::size_t j = 0; j < n; ++j) {
      const std::span<const std::uint8_t> d(reply_data[j]);
      const auto& jc = cfg.joints[j];
      if (all) {
        present_current_a[j] = bytes::get_i16_le(d) * kCurrentUnitA;
        present_velocity_rad_s[j] =
            jc.direction * bytes::get_i32_le(d.subspan(2)) * kVelocityUnitRadS / jc.gear_ratio;
        present_counts[j] = bytes::get_i32_le(d.subspan(6));
      } else {
        present_counts[j] = bytes::get_i32_le(d);
      }
    }
    return {};
  }

  void publish_measurement() {
    JointState s;
    s.count = n;
    for (std::size_t j = 0; j < n; ++j) {
      s.position_rad[j] =
          counts_to_rad(cfg.joints[j], cfg.counts_per_revolution, present_counts[j]);
      s.velocity_rad_s[j] = present_velocity_rad_s[j];
    }
    s.t_s = to_seconds(clock->now());
    s.seq = ++seq;
    s.ok = true;
    measured.publish(s);
  }

  void publish_invalid() {
    // Not valid, but keep the last measured positions: a reader that holds "the measured
    // position" on a fault must not be handed zeros (the arm would jump there after a reset).
    JointState s;
    s.count = n;
    for (std::size_t j = 0; j < n; ++j) {
      s.position_rad[j] =
          counts_to_rad(cfg.joints[j], cfg.counts_per_revolution, present_counts[j]);
    }
    s.t_s = to_seconds(clock->now());
    s.seq = ++seq;
    s.ok = false;
    measured.publish(s);
  }

  /// Goals for this cycle: the tracker's command clamped into the limits, or the hold position.
  void choose_goals() {
    TimedCommand c;
    if (commanded.take(c)) {
      latest = c;
      have_command = latest.t >= active_since.load();
    }
    const bool fresh =
        have_command && clock->now() - latest.t <= from_seconds(cfg.stale_command_timeout_s);
    if (fresh) {
      holding = false;
      for (std::size_t j = 0; j < n; ++j) {
        const auto& jc = cfg.joints[j];
        const double q = latest.cmd.position_rad[j];
        const double qc = std::clamp(q, jc.lower_rad, jc.upper_rad);
        if (qc != q) clamped.fetch_add(1, std::memory_order_relaxed);
        goal_counts[j] = rad_to_counts(jc, cfg.counts_per_revolution, qc);
      }
    } else if (!holding) {
      holding = true;
      stale_holds.fetch_add(1, std::memory_order_relaxed);
      goal_counts = present_counts;
      log(kLogWarning, "no command for " + std::to_string(cfg.stale_command_timeout_s * 1e3) +
                           " ms: holding the last measured position");
    }
  }

  /// After a hang-up: reopen with back-off and run the bring-up again. Returns false if stopped.
  bool reconnect() {
    publish_invalid();
    return SerialDevice::reconnect(
        cfg.reconnect_initial_s, cfg.reconnect_max_s,
        [this] {
          std::string err = ping_all();
          if (err.empty()) err = bring_up();
          if (err.empty()) std::fill(faulted.begin(), faulted.end(), false);
          return err;
        },
        "reconnected; bring-up done, holding the present position");
  }

  void cyclic() {
    const auto period = from_seconds(cfg.cycle_period_s);
    cycle_rate.restart(meter_time(link.now()));
    auto next = link.now();
    while (!stop) {
      if (link.link_down()) {
        if (!reconnect()) return;
        continue;
      }
      choose_goals();
      std::string err;
      // Before any goal: a servo whose watchdog tripped in a silence takes none. The silence
      // may be before this cycle (the thread slept late) or inside the last one (a reply waited
      // for too long: note_silence() kept it).
      keep_silence();
      if (watchdog_silence > Clock::Duration::zero()) {
        err = check_watchdogs(to_seconds(watchdog_silence));
        watchdog_silence = Clock::Duration::zero();  // the check's own instruction saw it too
      }
      if (err.empty()) err = sync_write_goals();
      if (err.empty()) err = read_present();
      if (!err.empty()) {
        if (stop) return;                // cut short by stop_thread(): no fault
        if (link.link_down()) continue;  // reconnect at the top
        publish_invalid();
        fault(err);
        return;
      }
      publish_measurement();
      cycles.fetch_add(1, std::memory_order_relaxed);
      const auto now = link.now();
      cycle_rate.tick(meter_time(now));
      if (period > Clock::Duration::zero()) {
        next += period;
        if (next < now) next = now;  // overran: do not try to catch up
        if (!link.sleep_until(next)) return;
      }
    }
  }

  void start_thread() {
    SerialDevice::start_thread([this] { cyclic(); });
  }

  // ---- lifecycle hooks (lifecycle thread, I/O thread not running) ----
  std::error_code on_configure() override {
    if (auto ec = open_link()) return ec;
    if (auto s = ping_all(); !s.empty()) {
      set_error(s);
      log(kLogError, "configure: " + s);
      return link.link_down() ? link.link_error() : std::make_error_code(std::errc::no_such_device);
    }
    for (const auto& line : info) log(kLogInfo, line);
    set_error({});
    return {};
  }

  std::error_code on_activate() override {
    if (auto s = bring_up(); !s.empty()) {
      fault(s);
      return std::make_error_code(std::errc::io_error);
    }
    set_error({});
    return {};
  }
  void on_active() override {
    log(kLogInfo, "active: torque on, holding the present position");
    start_thread();
  }

  std::error_code on_deactivate() override {
    stop_thread();
    disarm_watchdog();
    publish_invalid();
    return {};
  }
  void on_inactive() override { log(kLogInfo, "inactive: servos hold their last goal"); }

  void on_cleanup() override {
    stop_thread();
    publish_invalid();
    if (state == DeviceState::kActive || state == DeviceState::kInactive) disarm_watchdog();
    if (cfg.torque_off_on_cleanup && link.is_open() && !link.link_down() &&
        state != DeviceState::kUnconfigured) {
      (void)write_all(xm430::kTorqueEnable, 0, "torque off");
      log(kLogInfo, "torque off");
    }
    link.close();
  }

  std::error_code on_reset(bool reactivate) override {
    stop_thread();
    if (auto ec = reopen_if_down()) return ec;
    bool rebooted = false;
    for (std::size_t j = 0; j < n; ++j) {
      if (!faulted[j]) continue;
      std::array<std::uint8_t, 16> pkt{};
      const auto len = build_reboot(ids[j], pkt);
      (void)transact(std::span(pkt.data(), len), 1u << j, 0);  // the reply may not come
      log(kLogNotice, "reboot sent to " + servo_name(j));
      rebooted = true;
    }
    if (rebooted) (void)sleep_s(cfg.reboot_wait_s);
    std::fill(faulted.begin(), faulted.end(), false);
    if (auto s = ping_all(); !s.empty()) {
      set_error(s);
      return std::make_error_code(std::errc::no_such_device);
    }
    state = DeviceState::kInactive;
    if (reactivate) return enter_active();
    set_error({});
    return {};
  }
};

// ------------------------------------------------------------------------------------------

DynamixelArm::DynamixelArm(ArmConfig config) {
  validate(config);
  impl_ = std::make_unique<Impl>(std::move(config));
}

DynamixelArm::~DynamixelArm() {
  impl_->stop_thread();
  impl_->link.close();
}

std::error_code DynamixelArm::configure() { return impl_->configure(); }
std::error_code DynamixelArm::activate() { return impl_->activate(); }
std::error_code DynamixelArm::deactivate() { return impl_->deactivate(); }
std::error_code DynamixelArm::cleanup() { return impl_->cleanup(); }
std::error_code DynamixelArm::reset() { return impl_->reset(); }

DeviceState DynamixelArm::state() const noexcept { return impl_->state; }
std::string DynamixelArm::last_error() const { return impl_->last_error(); }
std::size_t DynamixelArm::joint_count() const noexcept { return impl_->n; }

bool DynamixelArm::read(JointState& out) noexcept {
  auto& d = *impl_;
  (void)d.measured.take(d.tracker_view);
  out = d.tracker_view;
  if (d.state != DeviceState::kActive) out.ok = false;
  return out.ok;
}

bool DynamixelArm::write(const JointCommand& cmd) noexcept {
  auto& d = *impl_;
  if (d.state != DeviceState::kActive || cmd.count != d.n) return false;
  for (std::size_t j = 0; j < d.n; ++j) {
    if (!std::isfinite(cmd.position_rad[j])) return false;
  }
  d.commanded.publish(Impl::TimedCommand{cmd, d.clock->now()});
  return true;
}

ArmStats DynamixelArm::stats() const noexcept {
  const auto& d = *impl_;
  ArmStats s;
  s.cycles = d.cycles.load();
  s.retries = d.retries.load();
  s.crc_errors = d.crc_errors.load();
  s.dropped_bytes = d.dropped_bytes.load();
  s.clamped_commands = d.clamped.load();
  s.stale_holds = d.stale_holds.load();
  s.reconnects = d.reconnects.load();
  s.cycle_rate_hz = d.cycle_rate.rate_hz();
  s.round_trip_s = d.round_trip_s.load();
  s.max_round_trip_s = d.max_round_trip_s.load();
  const auto k = d.round_trips.load();
  s.mean_round_trip_s = k ? d.round_trip_sum_s.load() / static_cast<double>(k) : 0.0;
  return s;
}

std::vector<std::string> DynamixelArm::servo_info() const { return impl_->info; }

std::unique_ptr<Arm> make_dynamixel_arm(ArmConfig config) {
  return std::make_unique<DynamixelArm>(std::move(config));
}

}  // namespace contourd::drivers::dynamixel
