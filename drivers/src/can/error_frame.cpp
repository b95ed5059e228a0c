#include "contourd/drivers/can/error_frame.hpp"

#include <linux/can/error.h>

namespace contourd::drivers::can {

const char* to_string(BusState s) noexcept {
  switch (s) {
    case BusState::kErrorActive:
      return "error active";
    case BusState::kErrorWarning:
      return "error warning";
    case BusState::kErrorPassive:
      return "error passive";
    case BusState::kBusOff:
      return "bus-off";
  }
  return "unknown";
}

std::optional<BusState> ErrorFrame::state() const noexcept {
  if (bus_off) return BusState::kBusOff;
  if (controller) {
    if (controller_status & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE)) {
      return BusState::kErrorPassive;
    }
    if (controller_status & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING)) {
      return BusState::kErrorWarning;
    }
    if (controller_status & CAN_ERR_CRTL_ACTIVE) return BusState::kErrorActive;
  }
  if (restarted) return BusState::kErrorActive;
  return std::nullopt;
}

bool ErrorFrame::is_fault() const noexcept {
  return bus_off || tx_timeout ||
         (controller &&
          (controller_status & (CAN_ERR_CRTL_RX_OVERFLOW | CAN_ERR_CRTL_TX_OVERFLOW)) != 0);
}

std::optional<ErrorFrame> decode_error_frame(const Frame& f) noexcept {
  if (!f.is_error()) return std::nullopt;
  ErrorFrame e;
  e.classes = f.id & CAN_ERR_MASK;
  e.tx_timeout = (e.classes & CAN_ERR_TX_TIMEOUT) != 0;
  e.lost_arbitration = (e.classes & CAN_ERR_LOSTARB) != 0;
  e.controller = (e.classes & CAN_ERR_CRTL) != 0;
  e.protocol = (e.classes & CAN_ERR_PROT) != 0;
  e.transceiver = (e.classes & CAN_ERR_TRX) != 0;
  e.no_ack = (e.classes & CAN_ERR_ACK) != 0;
  e.bus_off = (e.classes & CAN_ERR_BUSOFF) != 0;
  e.bus_error = (e.classes & CAN_ERR_BUSERROR) != 0;
  e.restarted = (e.classes & CAN_ERR_RESTARTED) != 0;
  e.counters = (e.classes & CAN_ERR_CNT) != 0;
  // Bytes past len are zero in a Frame, so short error frames decode as "unspecified".
  e.lost_arbitration_bit = f.data[0];
  e.controller_status = f.data[1];
  e.protocol_type = f.data[2];
  e.protocol_location = f.data[3];
  e.transceiver_status = f.data[4];
  e.tx_error_count = f.data[6];
  e.rx_error_count = f.data[7];
  return e;
}

namespace {

void add(std::string& s, const char* part) {
  if (!s.empty()) s += "; ";
  s += part;
}

void add_list(std::string& s, const char* item, bool& first) {
  s += first ? " " : ", ";
  s += item;
  first = false;
}

}  // namespace

std::string describe(const ErrorFrame& e) {
  std::string s;
  if (e.bus_off) add(s, "bus-off");
  if (e.restarted) add(s, "controller restarted");
  if (e.tx_timeout) add(s, "TX timeout");
  if (e.no_ack) add(s, "no ACK on transmission");
  if (e.bus_error) add(s, "bus error");
  if (e.lost_arbitration) {
    add(s, "lost arbitration");
    if (e.lost_arbitration_bit != 0) {
      s += " at bit ";
      s += std::to_string(e.lost_arbitration_bit);
    }
  }
  if (e.controller) {
    add(s, "controller:");
    bool first = true;
    const std::uint8_t c = e.controller_status;
    if (c & CAN_ERR_CRTL_RX_OVERFLOW) add_list(s, "RX buffer overflow", first);
    if (c & CAN_ERR_CRTL_TX_OVERFLOW) add_list(s, "TX buffer overflow", first);
    if (c & CAN_ERR_CRTL_RX_WARNING) add_list(s, "RX error warning", first);
    if (c & CAN_ERR_CRTL_TX_WARNING) add_list(s, "TX error warning", first);
    if (c & CAN_ERR_CRTL_RX_PASSIVE) add_list(s, "RX error passive", first);
    if (c & CAN_ERR_CRTL_TX_PASSIVE) add_list(s, "TX error passive", first);
    if (c & CAN_ERR_CRTL_ACTIVE) add_list(s, "back to error active", first);
    if (first) s += " unspecified";
  }
  if (e.protocol) {
    add(s, "protocol violation:");
    bool first = true;
    const std::uint8_t p = e.protocol_type;
    if (p & CAN_ERR_PROT_BIT) add_list(s, "bit error", first);
    if (p & CAN_ERR_PROT_FORM) add_list(s, "form error", first);
    if (p & CAN_ERR_PROT_STUFF) add_list(s, "stuff error", first);
    if (p & CAN_ERR_PROT_BIT0) add_list(s, "cannot send dominant bit", first);
    if (p & CAN_ERR_PROT_BIT1) add_list(s, "cannot send recessive bit", first);
    if (p & CAN_ERR_PROT_OVERLOAD) add_list(s, "bus overload", first);
    if (p & CAN_ERR_PROT_ACTIVE) add_list(s, "active error announcement", first);
    if (p & CAN_ERR_PROT_TX) add_list(s, "on transmission", first);
    if (first) s += " unspecified";
    if (e.protocol_location != CAN_ERR_PROT_LOC_UNSPEC) {
      s += " (location ";
      s += std::to_string(e.protocol_location);
      s += ')';
    }
  }
  if (e.transceiver) {
    add(s, "transceiver status ");
    s += std::to_string(e.transceiver_status);
  }
  if (e.counters) {
    add(s, "counters tx ");
    s += std::to_string(e.tx_error_count);
    s += " rx ";
    s += std::to_string(e.rx_error_count);
  }
  if (s.empty()) s = "error frame without class";
  return s;
}

Frame make_error_frame(std::uint32_t classes, std::uint8_t controller_status,
                       std::uint8_t tx_errors, std::uint8_t rx_errors) noexcept {
  Frame f;
  f.id = kErrFlag | (classes & CAN_ERR_MASK);
  f.len = CAN_ERR_DLC;
  f.data[1] = controller_status;
  f.data[6] = tx_errors;
  f.data[7] = rx_errors;
  return f;
}

}  // namespace contourd::drivers::can
