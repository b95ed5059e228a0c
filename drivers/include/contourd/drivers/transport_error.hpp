#pragma once
/// @file
/// Error codes the transports report through std::error_code (category "contourd.transport"),
/// so that drivers can tell a lost link from an ordinary I/O error.

#include <string>
#include <system_error>

namespace contourd::drivers {

enum class TransportErrc {
  kHangUp = 1,       ///< serial device gone (EIO or EOF: a USB adapter unplugged, pty closed)
  kLinkLost,         ///< CAN link gone: seqpacket peer closed (EOF / EPIPE), or the CAN
                     ///< interface went down or away (ENETDOWN / ENODEV)
  kPortBusy,         ///< the serial port is held by another process (exclusive open refused)
  kNotOpen,          ///< operation on a closed transport
  kMalformedRecord,  ///< a CAN record of unexpected size (not a 16-byte can_frame)
};

const std::error_category& transport_category() noexcept;

inline std::error_code make_error_code(TransportErrc e) noexcept {
  return {static_cast<int>(e), transport_category()};
}

}  // namespace contourd::drivers

template <>
struct std::is_error_code_enum<contourd::drivers::TransportErrc> : std::true_type {};
