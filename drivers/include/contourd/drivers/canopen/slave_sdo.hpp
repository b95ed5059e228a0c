#pragma once
/// @file
/// Device side of CiA 301 SDO: a server over a node's object dictionary (slave_od.hpp) taking
/// expedited and segmented upload and download, 8-byte frames only. Block transfer and unknown
/// command specifiers abort (invalid command), a wrong toggle aborts (toggle not alternated), a
/// missing object or sub-index, a write to a read-only entry and a wrong size abort with their
/// SdoAbort codes. The device decides what a write means (its side effects and the values it
/// refuses) through a hook. Pure: frames in, frames out. The client side is sdo.hpp.

#include <array>
#include <cstdint>
#include <functional>
#include <vector>

#include "contourd/drivers/can/frame.hpp"
#include "contourd/drivers/canopen/slave_od.hpp"

namespace contourd::drivers::canopen {

class SdoServer {
 public:
  /// What serve() did with a frame.
  enum class Outcome : std::uint8_t { kIgnored, kAnswered, kAborted };

  struct Hooks {
    /// Before an upload: the device brings its live values into the dictionary.
    std::function<void()> refresh;
    /// A download to a writable entry of the right size: validates and stores `value` with its
    /// side effects; returns the abort code (0: done).
    std::function<std::uint32_t(OdEntry& entry, std::uint32_t value)> write;
  };

  /// One request frame for node `node` (COB-ID 0x600 + node); the reply goes to `out`.
  Outcome serve(std::uint8_t node, ObjectDictionary& od, const can::Frame& f,
                std::vector<can::Frame>& out, const Hooks& hooks);
  /// Ends a transfer in progress (NMT stop, reset).
  void reset() noexcept { state_ = State::kIdle; }

 private:
  enum class State : std::uint8_t { kIdle, kUpload, kDownload };
  State state_ = State::kIdle;
  std::uint16_t index_ = 0;
  std::uint8_t sub_ = 0;
  bool toggle_ = false;
  std::array<std::uint8_t, 64> buf_{};
  std::size_t len_ = 0;  // upload: total; download: received
  std::size_t pos_ = 0;
  std::size_t expected_ = 0;
};

}  // namespace contourd::drivers::canopen
