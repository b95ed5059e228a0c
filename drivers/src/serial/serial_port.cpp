#include "contourd/drivers/serial/serial_port.hpp"

#include <sys/file.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <termios.h>

#include <boost/asio/io_context.hpp>
#include <boost/asio/local/stream_protocol.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/serial_port.hpp>
#include <boost/asio/write.hpp>
#include <cerrno>
#include <stdexcept>
#include <string_view>

#include "contourd/drivers/transport_error.hpp"

namespace contourd::drivers::serial {

namespace asio = boost::asio;

bool is_unix_socket_path(std::string_view path) noexcept { return path.rfind(kUnixPrefix, 0) == 0; }

void validate(const SerialConfig& c) {
  if (c.path.empty()) throw std::invalid_argument("serial: path is empty");
  if (is_unix_socket_path(c.path)) {
    const auto socket_path = c.path.substr(kUnixPrefix.size());
    if (socket_path.empty()) {
      throw std::invalid_argument("serial " + c.path +
                                  ": empty socket path (write unix:PATH, e.g. unix:/tmp/dxl.sock)");
    }
    // sockaddr_un::sun_path holds 108 bytes with the terminating NUL.
    if (socket_path.size() >= 108) {
      throw std::invalid_argument("serial " + c.path +
                                  ": socket path longer than 107 bytes; use a shorter directory");
    }
  }
  if (c.baud == 0) throw std::invalid_argument("serial " + c.path + ": baud must be > 0");
  if (c.stop_bits != 1 && c.stop_bits != 2) {
    throw std::invalid_argument("serial " + c.path + ": stop_bits must be 1 or 2, not " +
                                std::to_string(c.stop_bits));
  }
  if (c.char_size < 5 || c.char_size > 8) {
    throw std::invalid_argument("serial " + c.path + ": char_size must be 5..8, not " +
                                std::to_string(c.char_size));
  }
}

namespace {

// EIO is what a tty read gives once its device is gone; EOF what a hung-up tty gives; a socket
// whose peer went away gives EOF on a read and EPIPE / ECONNRESET on a write.
std::error_code map_error(const boost::system::error_code& ec) {
  if (ec == asio::error::eof || ec == boost::system::errc::io_error ||
      ec == boost::system::errc::broken_pipe || ec == boost::system::errc::connection_reset) {
    return make_error_code(TransportErrc::kHangUp);
  }
  return ec;
}

}  // namespace

// One of the two is open at a time: the tty, or (path unix:PATH) the local stream socket.
struct SerialPort::Impl {
  explicit Impl(asio::io_context& io) : port(io), socket(io) {}
  asio::serial_port port;
  asio::local::stream_protocol::socket socket;
  bool on_socket = false;
  SerialConfig config;

  std::error_code connect(const SerialConfig& c) {
    boost::system::error_code ec;
    const asio::local::stream_protocol::endpoint ep(c.path.substr(kUnixPrefix.size()));
    socket.connect(ep, ec);
    if (!ec) socket.non_blocking(true, ec);
    return ec;
  }

  void close_all() noexcept {
    boost::system::error_code ignored;
    if (port.is_open()) {
      // Closing the descriptor drops the flock and the TIOCEXCL with it.
      port.cancel(ignored);
      port.close(ignored);
    }
    if (socket.is_open()) {
      socket.cancel(ignored);
      socket.close(ignored);
    }
  }
};

SerialPort::SerialPort(asio::io_context& io) : impl_(std::make_unique<Impl>(io)) {}
SerialPort::~SerialPort() { close(); }

void SerialPort::open(const SerialConfig& config) {
  validate(config);
  std::string why;
  if (const auto ec = try_open(config, &why)) throw std::runtime_error(why);
}

std::error_code SerialPort::try_open(const SerialConfig& config, std::string* why) noexcept {
  auto fail = [&](std::error_code ec, const std::string& what) {
    impl_->close_all();
    if (why) {
      try {
        *why = "serial " + config.path + ": " + what;
        if (ec.category() != transport_category()) *why += ": " + ec.message();
      } catch (...) {
      }
    }
    return ec;
  };
  try {
    validate(config);
  } catch (const std::invalid_argument& e) {
    if (why) *why = e.what();
    return std::make_error_code(std::errc::invalid_argument);
  }
  close();
  boost::system::error_code ec;
  impl_->on_socket = is_unix_socket_path(config.path);
  if (impl_->on_socket) {
    // A socket has no line settings and no lock: the peer (an emulator) serves one connection.
    if (const auto cec = impl_->connect(config)) return fail(cec, "cannot connect");
    try {
      impl_->config = config;
    } catch (...) {
      return fail(std::make_error_code(std::errc::not_enough_memory), "out of memory");
    }
    return {};
  }
  impl_->port.open(config.path, ec);  // O_RDWR | O_NOCTTY | O_NONBLOCK, raw mode
  if (ec) return fail(ec, "cannot open");
  const int fd = impl_->port.native_handle();
  if (config.exclusive) {
    if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
      const int err = errno;
      if (err == EWOULDBLOCK) {
        return fail(make_error_code(TransportErrc::kPortBusy),
                    "is in use by another process (exclusive open refused)");
      }
      return fail(std::error_code(err, std::generic_category()), "flock failed");
    }
    // Refuse further opens by other programs too; root bypasses this, hence the flock.
    if (::ioctl(fd, TIOCEXCL) != 0) {
      return fail(std::error_code(errno, std::generic_category()), "TIOCEXCL failed");
    }
  }
  using base = asio::serial_port_base;
  impl_->port.set_option(base::baud_rate(config.baud), ec);
  if (ec) return fail(ec, "cannot set baud " + std::to_string(config.baud));
  impl_->port.set_option(base::character_size(config.char_size), ec);
  if (ec) return fail(ec, "cannot set character size");
  const auto parity = config.parity == Parity::kNone   ? base::parity::none
                      : config.parity == Parity::kEven ? base::parity::even
                                                       : base::parity::odd;
  impl_->port.set_option(base::parity(parity), ec);
  if (ec) return fail(ec, "cannot set parity");
  impl_->port.set_option(
      base::stop_bits(config.stop_bits == 2 ? base::stop_bits::two : base::stop_bits::one), ec);
  if (ec) return fail(ec, "cannot set stop bits");
  impl_->port.set_option(base::flow_control(base::flow_control::none), ec);
  if (ec) return fail(ec, "cannot set flow control");
  try {
    impl_->config = config;
  } catch (...) {
    return fail(std::make_error_code(std::errc::not_enough_memory), "out of memory");
  }
  return {};
}

void SerialPort::close() noexcept { impl_->close_all(); }

bool SerialPort::is_open() const noexcept {
  return impl_->port.is_open() || impl_->socket.is_open();
}
const SerialConfig& SerialPort::config() const noexcept { return impl_->config; }

void SerialPort::async_read_some(std::span<std::uint8_t> buffer, ReadHandler handler) {
  if (!is_open()) {
    asio::post(impl_->port.get_executor(),
               [h = std::move(handler)] { h(make_error_code(TransportErrc::kNotOpen), 0); });
    return;
  }
  auto done = [h = std::move(handler)](const boost::system::error_code& ec, std::size_t n) {
    // A read of 0 bytes without error is how a hung-up tty reports EOF.
    if (!ec && n == 0) {
      h(make_error_code(TransportErrc::kHangUp), 0);
      return;
    }
    h(ec ? map_error(ec) : std::error_code{}, n);
  };
  const auto b = asio::buffer(buffer.data(), buffer.size());
  if (impl_->on_socket) {
    impl_->socket.async_read_some(b, std::move(done));
  } else {
    impl_->port.async_read_some(b, std::move(done));
  }
}

void SerialPort::async_write(std::span<const std::uint8_t> bytes, WriteHandler handler) {
  if (!is_open()) {
    asio::post(impl_->port.get_executor(),
               [h = std::move(handler)] { h(make_error_code(TransportErrc::kNotOpen)); });
    return;
  }
  auto done = [h = std::move(handler)](const boost::system::error_code& ec, std::size_t) {
    h(ec ? map_error(ec) : std::error_code{});
  };
  const auto b = asio::buffer(bytes.data(), bytes.size());
  if (impl_->on_socket) {
    asio::async_write(impl_->socket, b, std::move(done));
  } else {
    asio::async_write(impl_->port, b, std::move(done));
  }
}

std::error_code SerialPort::flush() noexcept {
  if (!is_open()) return make_error_code(TransportErrc::kNotOpen);
  if (impl_->on_socket) {
    // Discards what has arrived; bytes already written are in the peer's buffer, out of reach.
    std::uint8_t sink[256];
    while (::recv(impl_->socket.native_handle(), sink, sizeof sink, MSG_DONTWAIT) > 0) {
    }
    return {};
  }
  if (::tcflush(impl_->port.native_handle(), TCIOFLUSH) != 0) {
    return {errno, std::generic_category()};
  }
  return {};
}

}  // namespace contourd::drivers::serial
