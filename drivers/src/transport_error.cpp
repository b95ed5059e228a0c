#include "contourd/drivers/transport_error.hpp"

namespace contourd::drivers {
namespace {

class TransportCategory final : public std::error_category {
 public:
  const char* name() const noexcept override { return "contourd.transport"; }
  std::string message(int ev) const override {
    switch (static_cast<TransportErrc>(ev)) {
      case TransportErrc::kHangUp:
        return "serial device hung up (unplugged or closed)";
      case TransportErrc::kLinkLost:
        return "CAN link lost (peer closed the socket)";
      case TransportErrc::kPortBusy:
        return "port is in use by another process";
      case TransportErrc::kNotOpen:
        return "transport is not open";
      case TransportErrc::kMalformedRecord:
        return "CAN record of unexpected size";
    }
    return "unknown transport error";
  }
};

}  // namespace

const std::error_category& transport_category() noexcept {
  static const TransportCategory category;
  return category;
}

}  // namespace contourd::drivers
