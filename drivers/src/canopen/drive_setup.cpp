#include "contourd/drivers/canopen/drive_setup.hpp"

#include <cmath>
#include <cstdio>

#include "contourd/drivers/canopen/canopen.hpp"
#include "hex_text.hpp"

namespace contourd::drivers::canopen {

namespace {

std::string node_text(std::uint8_t node) { return "node " + std::to_string(node); }

std::uint32_t ms(double s) { return static_cast<std::uint32_t>(std::lround(s * 1e3)); }

}  // namespace

cia402::Mode drive_mode(CanopenMode mode) noexcept {
  return mode == CanopenMode::kCyclicSyncPosition ? cia402::Mode::kCyclicSyncPosition
                                                  : cia402::Mode::kProfilePosition;
}

std::string check_device_type(std::uint8_t node, std::uint32_t device_type) {
  if ((device_type & 0xFFFF) == cia402::kDeviceProfile) return {};
  return node_text(node) + ": device type " + hex(device_type, 8) + " is not a CiA 402 drive";
}

std::string check_drive_modes(std::uint8_t node, std::uint32_t supported_modes, cia402::Mode mode) {
  if (cia402::mode_supported(supported_modes, mode)) return {};
  return node_text(node) + ": supported drive modes " + hex(supported_modes, 8) +
         " do not include " + cia402::to_string(mode);
}

std::string check_mode_display(std::uint8_t node, std::uint32_t display, cia402::Mode mode) {
  const auto shown = static_cast<std::int8_t>(display & 0xFF);
  if (shown == static_cast<std::int8_t>(mode)) return {};
  return node_text(node) + ": modes of operation display " +
         std::to_string(static_cast<int>(shown)) + " after writing " +
         std::to_string(static_cast<int>(mode));
}

std::vector<SdoWrite> drive_setup_writes(const CanopenArmConfig& cfg, std::uint8_t node) {
  const std::uint32_t rpdo = cob_id(Function::kRpdo1, node);
  const std::uint32_t tpdo = cob_id(Function::kTpdo1, node);
  const auto mode = drive_mode(cfg.mode);
  std::vector<SdoWrite> w = {
      {kRpdoCommunicationBase, 1, 4, kPdoCobIdInvalid | rpdo},
      {kRpdoMappingBase, 0, 1, 0},
      {kRpdoMappingBase, 1, 4, pdo_mapping_entry(cia402::kControlword, 0, 16)},
      {kRpdoMappingBase, 2, 4, pdo_mapping_entry(cia402::kTargetPosition, 0, 32)},
      {kRpdoMappingBase, 0, 1, 2},
      {kRpdoCommunicationBase, 2, 1, kPdoSynchronous},
      {kRpdoCommunicationBase, 1, 4, rpdo},
      {kTpdoCommunicationBase, 1, 4, kPdoCobIdInvalid | kPdoCobIdNoRtr | tpdo},
      {kTpdoMappingBase, 0, 1, 0},
      {kTpdoMappingBase, 1, 4, pdo_mapping_entry(cia402::kStatusword, 0, 16)},
      {kTpdoMappingBase, 2, 4, pdo_mapping_entry(cia402::kPositionActualValue, 0, 32)},
      {kTpdoMappingBase, 0, 1, 2},
      {kTpdoCommunicationBase, 2, 1, kPdoSynchronous},
      {kTpdoCommunicationBase, 1, 4, kPdoCobIdNoRtr | tpdo},
      {kObjProducerHeartbeatTime, 0, 2, ms(cfg.node_heartbeat_period_s)},
      {kObjConsumerHeartbeatTime, 1, 4,
       heartbeat_consumer_entry(cfg.master_node_id,
                                static_cast<std::uint16_t>(ms(cfg.node_heartbeat_consumer_s)))},
      {cia402::kInterpolationTimePeriod, 2, 1,
       static_cast<std::uint8_t>(static_cast<std::int8_t>(-3))},
      {cia402::kInterpolationTimePeriod, 1, 1, ms(cfg.sync_period_s)},
  };
  if (cfg.following_error_window_counts > 0) {
    w.push_back({cia402::kFollowingErrorWindow, 0, 4, cfg.following_error_window_counts});
    w.push_back({cia402::kFollowingErrorTimeOut, 0, 2, cfg.following_error_time_ms});
  }
  if (cfg.mode == CanopenMode::kProfilePosition) {
    if (cfg.profile_velocity_counts_s > 0) {
      w.push_back({cia402::kProfileVelocity, 0, 4, cfg.profile_velocity_counts_s});
    }
    if (cfg.profile_acceleration_counts_s2 > 0) {
      w.push_back({cia402::kProfileAcceleration, 0, 4, cfg.profile_acceleration_counts_s2});
      w.push_back({cia402::kProfileDeceleration, 0, 4, cfg.profile_acceleration_counts_s2});
    }
    if (cfg.position_window_counts > 0)
      w.push_back({cia402::kPositionWindow, 0, 4, cfg.position_window_counts});
  }
  w.push_back(
      {cia402::kModesOfOperation, 0, 1, static_cast<std::uint8_t>(static_cast<std::int8_t>(mode))});
  return w;
}

}  // namespace contourd::drivers::canopen
