// Configuration checks and counts <-> radians for the CiA 402 arm driver.
#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>
#include <string>

#include "contourd/drivers/canopen/arm_driver.hpp"
#include "contourd/drivers/canopen/canopen.hpp"

namespace contourd::drivers::canopen {

namespace {
constexpr double kTwoPi = 2.0 * std::numbers::pi;

std::int32_t effective_cpr(const CanopenArmConfig& c, const CanopenJointConfig& j) {
  return j.counts_per_revolution > 0 ? j.counts_per_revolution : c.counts_per_revolution;
}

void positive(double v, const char* name) {
  if (!(v > 0.0) || !std::isfinite(v)) {
    throw std::invalid_argument(std::string("canopen arm: ") + name + " must be > 0 (is " +
                                std::to_string(v) + ")");
  }
}
}  // namespace

const char* to_string(CanopenMode m) noexcept {
  switch (m) {
    case CanopenMode::kCyclicSyncPosition:
      return "csp";
    case CanopenMode::kProfilePosition:
      return "profile position";
  }
  return "?";
}

std::vector<CanopenJointConfig> default_canopen_joints(std::size_t n) {
  std::vector<CanopenJointConfig> joints(n);
  for (std::size_t i = 0; i < n; ++i) joints[i].node_id = static_cast<std::uint8_t>(1 + i);
  return joints;
}

std::int32_t rad_to_counts(const CanopenJointConfig& j, std::int32_t cpr, double q_rad) noexcept {
  const double c = static_cast<double>(j.zero_offset_counts) +
                   j.direction * std::round(q_rad * j.gear_ratio * cpr / kTwoPi);
  if (!(c == c)) return j.zero_offset_counts;  // NaN
  constexpr double kLo = std::numeric_limits<std::int32_t>::min();
  constexpr double kHi = std::numeric_limits<std::int32_t>::max();
  return static_cast<std::int32_t>(c < kLo ? kLo : (c > kHi ? kHi : c));
}

double counts_to_rad(const CanopenJointConfig& j, std::int32_t cpr, std::int32_t counts) noexcept {
  const double d = static_cast<double>(counts) - static_cast<double>(j.zero_offset_counts);
  return j.direction * d * kTwoPi / (static_cast<double>(cpr) * j.gear_ratio);
}

void validate(const CanopenArmConfig& c) {
  if (c.bus.empty())
    throw std::invalid_argument("canopen arm: bus is empty (\"can0\" or \"unix:PATH\")");
  if (c.joints.empty()) throw std::invalid_argument("canopen arm: joints is empty");
  if (c.joints.size() > kMaxJoints) {
    throw std::invalid_argument("canopen arm: " + std::to_string(c.joints.size()) +
                                " joints, at most " + std::to_string(kMaxJoints));
  }
  if (c.counts_per_revolution <= 0) {
    throw std::invalid_argument("canopen arm: counts_per_revolution must be > 0");
  }
  if (!valid_node_id(c.master_node_id)) {
    throw std::invalid_argument("canopen arm: master_node_id " + std::to_string(c.master_node_id) +
                                " is not a CANopen node ID 1..127");
  }
  for (std::size_t i = 0; i < c.joints.size(); ++i) {
    const auto& j = c.joints[i];
    const std::string at = "canopen arm: joints[" + std::to_string(i) + "]";
    if (!valid_node_id(j.node_id)) {
      throw std::invalid_argument(at + ".node_id " + std::to_string(j.node_id) +
                                  " is not a CANopen node ID 1..127");
    }
    if (j.node_id == c.master_node_id) {
      throw std::invalid_argument(at + ".node_id " + std::to_string(j.node_id) +
                                  " is the master's node ID");
    }
    for (std::size_t k = 0; k < i; ++k) {
      if (c.joints[k].node_id == j.node_id) {
        throw std::invalid_argument(at + ".node_id " + std::to_string(j.node_id) +
                                    " repeats joints[" + std::to_string(k) + "]");
      }
    }
    if (j.direction != 1 && j.direction != -1) {
      throw std::invalid_argument(at + ".direction must be +1 or -1");
    }
    if (!(j.gear_ratio > 0.0) || !std::isfinite(j.gear_ratio)) {
      throw std::invalid_argument(at + ".gear_ratio must be > 0");
    }
    if (j.counts_per_revolution < 0) {
      throw std::invalid_argument(at + ".counts_per_revolution must be >= 0 (0: the arm's)");
    }
    if (!(j.lower_rad < j.upper_rad) || !std::isfinite(j.lower_rad) ||
        !std::isfinite(j.upper_rad)) {
      throw std::invalid_argument(at + ": lower_rad must be below upper_rad (both finite)");
    }
    const double span = std::max(std::abs(j.lower_rad), std::abs(j.upper_rad)) * j.gear_ratio *
                        effective_cpr(c, j) / kTwoPi;
    if (span + std::abs(static_cast<double>(j.zero_offset_counts)) > 2147483647.0) {
      throw std::invalid_argument(at + ": the limits do not fit 32-bit position counts");
    }
  }
  positive(c.sync_period_s, "sync_period_s");
  const double ms = c.sync_period_s * 1e3;
  if (std::abs(ms - std::round(ms)) > 1e-9 || std::round(ms) < 1 || std::round(ms) > 255) {
    throw std::invalid_argument("canopen arm: sync_period_s " + std::to_string(c.sync_period_s) +
                                " must be a whole number of ms, 1..255 (0x60C2 is U8 ms)");
  }
  positive(c.node_heartbeat_period_s, "node_heartbeat_period_s");
  positive(c.heartbeat_timeout_s, "heartbeat_timeout_s");
  if (c.heartbeat_timeout_s <= c.node_heartbeat_period_s) {
    throw std::invalid_argument(
        "canopen arm: heartbeat_timeout_s must exceed node_heartbeat_period_s");
  }
  if (c.node_heartbeat_period_s > 65.535) {
    throw std::invalid_argument(
        "canopen arm: node_heartbeat_period_s must be <= 65.535 s (0x1017 is U16 ms)");
  }
  positive(c.master_heartbeat_period_s, "master_heartbeat_period_s");
  if (c.node_heartbeat_consumer_s < 0.0 || c.node_heartbeat_consumer_s > 65.535) {
    throw std::invalid_argument(
        "canopen arm: node_heartbeat_consumer_s must be 0..65.535 s (0 = off)");
  }
  if (c.node_heartbeat_consumer_s > 0.0 &&
      c.node_heartbeat_consumer_s <= c.master_heartbeat_period_s) {
    throw std::invalid_argument(
        "canopen arm: node_heartbeat_consumer_s must exceed master_heartbeat_period_s");
  }
  positive(c.boot_timeout_s, "boot_timeout_s");
  if (c.boot_attempts < 1) throw std::invalid_argument("canopen arm: boot_attempts must be >= 1");
  positive(c.sdo_timeout_s, "sdo_timeout_s");
  if (c.sdo_retries < 0) throw std::invalid_argument("canopen arm: sdo_retries must be >= 0");
  positive(c.state_step_timeout_s, "state_step_timeout_s");
  if (!(c.following_error_window_rad >= 0.0)) {
    throw std::invalid_argument("canopen arm: following_error_window_rad must be >= 0 (0 = off)");
  }
  positive(c.stale_command_timeout_s, "stale_command_timeout_s");
  positive(c.stale_state_timeout_s, "stale_state_timeout_s");
  if (c.io_thread_rt_priority < 0 || c.io_thread_rt_priority > 99) {
    throw std::invalid_argument(
        "canopen arm: io_thread_rt_priority must be 0..99 (0 = normal scheduling)");
  }
}

}  // namespace contourd::drivers::canopen
