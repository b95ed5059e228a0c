#pragma once
/// @file
/// XM430-W350 control table (Protocol 2.0 X-series), from the ROBOTIS e-Manual
/// (docs/protocols.md §1.6). Each entry is an address and a size in bytes.
/// EEPROM entries (address < 64) are writable only while Torque Enable is 0.
/// Signed entries (goal/present current, velocity, position, PWM) are two's complement,
/// little-endian, in the entry's size (ROBOTIS in DynamixelSDK issues #533 and #382): read them
/// with bytes::get_i16_le / get_i32_le.

#include <cstdint>
#include <optional>

namespace contourd::drivers::dynamixel::xm430 {

struct Entry {
  std::uint16_t address;
  std::uint8_t size;  ///< bytes
  bool read_only;
};

// EEPROM
inline constexpr Entry kModelNumber{0, 2, true};  ///< XM430-W350: 1020
inline constexpr Entry kModelInformation{2, 4, true};
inline constexpr Entry kFirmwareVersion{6, 1, true};
inline constexpr Entry kId{7, 1, false};
inline constexpr Entry kBaudRate{8, 1, false};         ///< code, see baud_rate_bps()
inline constexpr Entry kReturnDelayTime{9, 1, false};  ///< 2 us units, default 250
inline constexpr Entry kDriveMode{10, 1, false};
inline constexpr Entry kOperatingMode{11, 1, false};  ///< see OperatingMode
inline constexpr Entry kSecondaryId{12, 1, false};
inline constexpr Entry kProtocolType{13, 1, false};
inline constexpr Entry kHomingOffset{20, 4, false};
inline constexpr Entry kMovingThreshold{24, 4, false};
inline constexpr Entry kTemperatureLimit{31, 1, false};
inline constexpr Entry kMaxVoltageLimit{32, 2, false};
inline constexpr Entry kMinVoltageLimit{34, 2, false};
inline constexpr Entry kPwmLimit{36, 2, false};
inline constexpr Entry kCurrentLimit{38, 2, false};
inline constexpr Entry kAccelerationLimit{40, 4, false};
inline constexpr Entry kVelocityLimit{44, 4, false};
inline constexpr Entry kMaxPositionLimit{48, 4, false};
inline constexpr Entry kMinPositionLimit{52, 4, false};
inline constexpr Entry kShutdown{63, 1, false};  ///< HardwareErrorBit mask, default 0x34
// RAM
inline constexpr Entry kTorqueEnable{64, 1, false};
inline constexpr Entry kLed{65, 1, false};
inline constexpr Entry kStatusReturnLevel{68, 1, false};  ///< 0 ping only, 1 +read, 2 all
inline constexpr Entry kRegisteredInstruction{69, 1, true};
inline constexpr Entry kHardwareErrorStatus{70, 1, true};
inline constexpr Entry kVelocityIGain{76, 2, false};
inline constexpr Entry kVelocityPGain{78, 2, false};
inline constexpr Entry kPositionDGain{80, 2, false};
inline constexpr Entry kPositionIGain{82, 2, false};
inline constexpr Entry kPositionPGain{84, 2, false};
inline constexpr Entry kFeedforward2ndGain{88, 2, false};
inline constexpr Entry kFeedforward1stGain{90, 2, false};
inline constexpr Entry kBusWatchdog{98, 1, false};
inline constexpr Entry kGoalPwm{100, 2, false};
inline constexpr Entry kGoalCurrent{102, 2, false};
inline constexpr Entry kGoalVelocity{104, 4, false};  ///< 0.229 rpm units
inline constexpr Entry kProfileAcceleration{108, 4, false};
inline constexpr Entry kProfileVelocity{112, 4, false};
inline constexpr Entry kGoalPosition{116, 4, false};
inline constexpr Entry kRealtimeTick{120, 2, true};  ///< ms
inline constexpr Entry kMoving{122, 1, true};
inline constexpr Entry kMovingStatus{123, 1, true};
inline constexpr Entry kPresentPwm{124, 2, true};
inline constexpr Entry kPresentCurrent{126, 2, true};  ///< about 2.69 mA units
inline constexpr Entry kPresentVelocity{128, 4, true};
inline constexpr Entry kPresentPosition{132, 4, true};
inline constexpr Entry kVelocityTrajectory{136, 4, true};
inline constexpr Entry kPositionTrajectory{140, 4, true};
inline constexpr Entry kPresentInputVoltage{144, 2, true};
inline constexpr Entry kPresentTemperature{146, 1, true};
inline constexpr Entry kIndirectAddress1{168, 2, false};  ///< 1..28 at 168 + 2 (n - 1)
inline constexpr Entry kIndirectData1{224, 1, false};     ///< 1..28 at 224 + (n - 1)

inline constexpr std::uint16_t kModelNumberXm430W350 = 1020;
/// Counts per revolution in position mode (0..4095; 0.088 deg per count, CCW increasing).
inline constexpr std::int32_t kCountsPerRevolution = 4096;
/// Goal position range in extended / current-based position modes.
inline constexpr std::int32_t kExtendedPositionLimitCounts = 1'048'575;

enum class OperatingMode : std::uint8_t {
  kCurrent = 0,
  kVelocity = 1,
  kPosition = 3,
  kExtendedPosition = 4,
  kCurrentBasedPosition = 5,
  kPwm = 16,
};

/// Baud Rate (8) code to bits per second (X430/X540); nullopt for codes above 7.
constexpr std::optional<std::uint32_t> baud_rate_bps(std::uint8_t code) noexcept {
  constexpr std::uint32_t kRates[] = {9600,    57600,   115200,  1000000,
                                      2000000, 3000000, 4000000, 4500000};
  if (code >= 8) return std::nullopt;
  return kRates[code];
}

}  // namespace contourd::drivers::dynamixel::xm430
