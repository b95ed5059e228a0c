#pragma once
/// @file
/// A CAN bus in memory: channels attached to one MemoryCanBus see each other's frames (not
/// their own, as a raw socket without CAN_RAW_RECV_OWN_MSGS), with no socket or kernel in
/// between, and the test injects what a real bus does to a driver: lost frames, error frames,
/// bus-off (writes refused until restart()), link loss. Frames are delivered through the
/// io_context of each node, so handlers run on its thread as the CanChannel contract says.
/// Thread: each channel on its io_context's thread; attach() and the fault calls from any.

#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "contourd/drivers/can/can_channel.hpp"
#include "contourd/drivers/can/frame.hpp"

namespace contourd::drivers::can {

class MemoryCanBus {
 public:
  explicit MemoryCanBus(boost::asio::io_context& io);
  ~MemoryCanBus();
  MemoryCanBus(const MemoryCanBus&) = delete;
  MemoryCanBus& operator=(const MemoryCanBus&) = delete;

  /// A new node on the bus, named "memory:NAME". The channel may outlive the bus (it then
  /// reads link loss).
  std::unique_ptr<CanChannel> attach(const std::string& name = "node");
  /// As attach(), with the node's handlers on `io` (a driver's own I/O thread, say).
  std::unique_ptr<CanChannel> attach(boost::asio::io_context& io, const std::string& name);

  /// The next `n` frames written by any node are lost (counted in dropped()).
  void drop_next(std::size_t n);
  /// Every node reads `frame` (a peer's frame or an error frame) as if it came off the wire.
  void inject(const Frame& frame);
  /// Bus-off: every node reads a CAN_ERR_BUSOFF error frame and writes are refused
  /// (network_down) until restart().
  void bus_off();
  /// The controller restarted (CAN_ERR_RESTARTED to every node); writes flow again.
  void restart();
  /// The link is gone: every node's outstanding and later reads complete with kLinkLost and
  /// writes fail.
  void lose_link();

  /// Frames carried to the other nodes, and frames lost by drop_next().
  [[nodiscard]] std::uint64_t delivered() const;
  [[nodiscard]] std::uint64_t dropped() const;

  struct Shared;

 private:
  std::shared_ptr<Shared> shared_;
};

}  // namespace contourd::drivers::can
