#pragma once
/// @file
/// SocketCAN error frames (linux/can/error.h): can_id = CAN_ERR_FLAG | class bits, DLC 8, details
/// in the data bytes. They reach a raw socket only if CAN_RAW_ERR_FILTER selects their classes.

#include <cstdint>
#include <optional>
#include <string>

#include "contourd/drivers/can/frame.hpp"

namespace contourd::drivers::can {

/// Controller error state, from the least to the most severe.
enum class BusState : std::uint8_t { kErrorActive, kErrorWarning, kErrorPassive, kBusOff };
const char* to_string(BusState s) noexcept;

struct ErrorFrame {
  std::uint32_t classes = 0;  ///< can_id & CAN_ERR_MASK (CAN_ERR_TX_TIMEOUT, ...)
  bool tx_timeout = false;
  bool lost_arbitration = false;
  bool controller = false;
  bool protocol = false;
  bool transceiver = false;
  bool no_ack = false;
  bool bus_off = false;
  bool bus_error = false;
  bool restarted = false;
  bool counters = false;                  ///< tx/rx_error_count valid (CAN_ERR_CNT)
  std::uint8_t lost_arbitration_bit = 0;  ///< data[0], 0 = unspecified
  std::uint8_t controller_status = 0;     ///< data[1], CAN_ERR_CRTL_*
  std::uint8_t protocol_type = 0;         ///< data[2], CAN_ERR_PROT_*
  std::uint8_t protocol_location = 0;     ///< data[3], CAN_ERR_PROT_LOC_*
  std::uint8_t transceiver_status = 0;    ///< data[4], CAN_ERR_TRX_*
  std::uint8_t tx_error_count = 0;        ///< data[6]
  std::uint8_t rx_error_count = 0;        ///< data[7]

  /// The controller state this frame announces, if it announces one: bus-off, error passive
  /// or warning (controller bits), back to error active (CAN_ERR_CRTL_ACTIVE or restarted).
  [[nodiscard]] std::optional<BusState> state() const noexcept;
  /// True for the conditions a driver must treat as link faults: bus-off, TX timeout,
  /// controller RX/TX overflow.
  [[nodiscard]] bool is_fault() const noexcept;
};

/// nullopt unless `f` carries CAN_ERR_FLAG.
std::optional<ErrorFrame> decode_error_frame(const Frame& f) noexcept;

/// One line in words: "bus-off; controller: TX error passive; counters tx 130 rx 0".
std::string describe(const ErrorFrame& e);

/// Builds an error frame (tests and the CAN bus emulator).
Frame make_error_frame(std::uint32_t classes, std::uint8_t controller_status = 0,
                       std::uint8_t tx_errors = 0, std::uint8_t rx_errors = 0) noexcept;

}  // namespace contourd::drivers::can
