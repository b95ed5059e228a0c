#pragma once
/// @file
/// A CAN channel: reads and writes whole classic CAN frames (error frames included), each read
/// stamped with the time it arrived. Two implementations share one code path above the socket:
/// - SocketCanChannel: a PF_CAN raw socket on a network interface (can0), with receive filters,
///   an error-frame mask and kernel timestamps (SO_TIMESTAMP);
/// - SeqpacketCanChannel: a Unix SOCK_SEQPACKET socket carrying 16-byte struct can_frame
///   records ("unix:PATH" connects to a bus hub; a socketpair end works too). EOF is link loss,
///   which a real CAN socket never reports.
/// Records are read into a canfd_frame-sized buffer so that an oversized record is seen whole
/// and skipped (TransportErrc::kMalformedRecord is counted, not returned).

#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <system_error>
#include <vector>

#include "contourd/drivers/can/frame.hpp"

namespace boost::asio {
class io_context;
}

namespace contourd::drivers::can {

struct TimedFrame {
  Frame frame;
  /// When the read completed on our side (steady clock, for staleness and rates).
  std::chrono::steady_clock::time_point received{};
  /// The kernel's receive time (SO_TIMESTAMP, system clock); has_kernel_time says if valid.
  std::chrono::system_clock::time_point kernel_time{};
  bool has_kernel_time = false;
};

/// Interface shared by the transports. All calls and handlers run on the io_context's thread.
/// Thread: the I/O thread only.
class CanChannel {
 public:
  using ReadHandler = std::function<void(std::error_code, const TimedFrame&)>;
  using WriteHandler = std::function<void(std::error_code)>;

  virtual ~CanChannel() = default;
  /// Delivers the next frame (data, remote or error frame). One read outstanding at a time.
  /// Link loss completes with TransportErrc::kLinkLost; close() with operation_aborted.
  virtual void async_read(ReadHandler handler) = 0;
  /// Queues one frame for sending (copied); frames leave in the order queued.
  virtual void async_write(const Frame& frame, WriteHandler handler) = 0;
  /// Sends now if the socket accepts it, without queueing or allocating: would_block when the
  /// socket is full (or earlier frames are still queued). RT-safe: yes.
  virtual std::error_code try_write(const Frame& frame) noexcept = 0;
  virtual void close() noexcept = 0;
  [[nodiscard]] virtual bool is_open() const noexcept = 0;
  /// "can0" or "unix:/run/contour/bus.sock".
  [[nodiscard]] virtual std::string name() const = 0;
  /// Records skipped because their size was not that of a can_frame (e.g. CAN FD records).
  [[nodiscard]] virtual std::uint64_t malformed_records() const noexcept = 0;
};

/// Opens a channel whose handlers run on the given io_context (a driver's I/O thread).
using ChannelFactory = std::function<std::unique_ptr<CanChannel>(boost::asio::io_context&)>;

/// A receive filter: a frame passes when (id & mask) == (filter.id & mask).
struct CanFilter {
  std::uint32_t id = 0;
  std::uint32_t mask = 0;
};

/// Filters that pass exactly the frames a CANopen master needs from `nodes` (EMCY, TPDO1..4,
/// SDO replies, heartbeat) plus, if `extra_ids` is non-empty, those 11-bit IDs exactly.
std::vector<CanFilter> canopen_master_filters(const std::vector<std::uint8_t>& nodes,
                                              const std::vector<std::uint32_t>& extra_ids = {});

struct SocketCanConfig {
  std::string interface = "can0";
  std::vector<CanFilter> filters;  ///< empty: receive everything
  /// Error classes to receive (CAN_ERR_* bits); default: all of them.
  std::uint32_t error_mask = 0x1FFFFFFFU;
  bool receive_own_messages = false;
};

/// Opens a PF_CAN raw socket. Throws std::system_error (code EAFNOSUPPORT when the kernel has
/// no CAN support, ENODEV for an unknown interface) with a message naming the interface.
std::unique_ptr<CanChannel> open_socketcan(boost::asio::io_context& io,
                                           const SocketCanConfig& config);

/// Connects to a bus hub listening on a Unix SOCK_SEQPACKET socket at `path`. Throws
/// std::system_error naming the path.
std::unique_ptr<CanChannel> connect_seqpacket(boost::asio::io_context& io, const std::string& path);
/// Wraps a connected SOCK_SEQPACKET descriptor (e.g. one end of a socketpair); takes ownership.
std::unique_ptr<CanChannel> adopt_seqpacket(boost::asio::io_context& io, int fd,
                                            const std::string& name = "socketpair");

/// "unix:PATH" -> connect_seqpacket(PATH); anything else is a SocketCAN interface name.
std::unique_ptr<CanChannel> open_can_channel(boost::asio::io_context& io, const std::string& spec,
                                             const SocketCanConfig& socketcan = {});

}  // namespace contourd::drivers::can
