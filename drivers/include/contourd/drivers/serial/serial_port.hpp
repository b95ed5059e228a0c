#pragma once
/// @file
/// Serial transport on Asio's serial_port: path, baud, parity, stop bits, exclusive open, hang-up
/// detection, asynchronous reads of whatever bytes arrive and writes of whole frames. Works on a
/// real tty, a USB adapter and a pseudo-terminal slave (the emulators' side holds the master).
/// A path `unix:PATH` connects a local stream socket instead (an emulator's line, whose bytes do
/// not wait for the kernel's tty worker): the same reads, writes and hang-up, but no line
/// settings (baud, parity, stop bits, character size) and no exclusive lock apply.
/// Reconnect policy and logging belong to the driver that owns the port.

#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <system_error>

namespace boost::asio {
class io_context;
}

namespace contourd::drivers::serial {

/// A path starting with this names a Unix stream socket, not a tty.
inline constexpr std::string_view kUnixPrefix = "unix:";
/// True for `unix:PATH`.
[[nodiscard]] bool is_unix_socket_path(std::string_view path) noexcept;

enum class Parity : std::uint8_t { kNone, kEven, kOdd };

struct SerialConfig {
  std::string path;            ///< e.g. /dev/ttyUSB0, a pty slave, or unix:PATH (a socket)
  std::uint32_t baud = 57600;  ///< a standard termios rate (9600 ... 4000000); not on a socket
  Parity parity = Parity::kNone;
  unsigned stop_bits = 1;  ///< 1 or 2
  unsigned char_size = 8;  ///< 5..8
  /// Refuse to share the port: flock(LOCK_EX) (honoured by every contourd, root included) and
  /// TIOCEXCL (refuses other programs' opens, except root's). Not on a socket.
  bool exclusive = true;
};

/// Checks the configuration; throws std::invalid_argument naming the bad field.
void validate(const SerialConfig& config);

/// An asynchronous serial port. All calls and handlers run on the io_context's thread.
/// Thread: the I/O thread only.
class SerialPort {
 public:
  using ReadHandler = std::function<void(std::error_code, std::size_t)>;
  using WriteHandler = std::function<void(std::error_code)>;

  explicit SerialPort(boost::asio::io_context& io);
  ~SerialPort();
  SerialPort(const SerialPort&) = delete;
  SerialPort& operator=(const SerialPort&) = delete;

  /// Opens and configures the port (raw mode, the given line settings). Throws
  /// std::invalid_argument for a bad configuration and std::runtime_error naming the path and
  /// the reason otherwise; a port held by another process gives "... is in use by another
  /// process (exclusive open refused)".
  void open(const SerialConfig& config);
  /// Same without throwing (for reconnect loops): returns the error and, if `why` is given,
  /// the message open() would have thrown. TransportErrc::kPortBusy for a held port.
  std::error_code try_open(const SerialConfig& config, std::string* why = nullptr) noexcept;
  /// Closes the port; outstanding operations complete with operation_aborted.
  void close() noexcept;
  [[nodiscard]] bool is_open() const noexcept;
  [[nodiscard]] const SerialConfig& config() const noexcept;

  /// Reads at least one byte into `buffer` (which must stay valid until the handler runs).
  /// A vanished device (EIO, EOF) completes with TransportErrc::kHangUp.
  void async_read_some(std::span<std::uint8_t> buffer, ReadHandler handler);
  /// Writes all of `bytes` (which must stay valid until the handler runs). One write at a
  /// time. EIO completes with TransportErrc::kHangUp.
  void async_write(std::span<const std::uint8_t> bytes, WriteHandler handler);
  /// Discards bytes received but not read and bytes written but not sent (tcflush); on a
  /// socket only the bytes received.
  std::error_code flush() noexcept;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace contourd::drivers::serial
