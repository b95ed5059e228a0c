// SerialPort over a pseudo-terminal pair: the test holds the master in raw mode, the port opens
// the slave path as a driver would open /dev/ttyUSB0.

#include "contourd/drivers/serial/serial_port.hpp"

#include <fcntl.h>
#include <gtest/gtest.h>
#include <poll.h>
#include <pty.h>
#include <termios.h>
#include <unistd.h>

#include <array>
#include <boost/asio/io_context.hpp>
#include <chrono>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "contourd/drivers/transport_error.hpp"

namespace serial = contourd::drivers::serial;
using contourd::drivers::TransportErrc;
using namespace std::chrono_literals;

namespace {

class Pty {
 public:
  Pty() {
    char name[256];
    if (::openpty(&master_, &slave_, name, nullptr, nullptr) != 0) {
      throw std::runtime_error("openpty failed");
    }
    path_ = name;
    ::termios t{};
    ::tcgetattr(master_, &t);
    ::cfmakeraw(&t);
    ::tcsetattr(master_, TCSANOW, &t);
    // Keep the slave open until the port has opened it, so the pty is not hung up before use.
  }
  ~Pty() {
    close_master();
    if (slave_ >= 0) ::close(slave_);
  }
  void release_slave() {
    if (slave_ >= 0) ::close(slave_);
    slave_ = -1;
  }
  void close_master() {
    if (master_ >= 0) ::close(master_);
    master_ = -1;
  }
  int master() const { return master_; }
  const std::string& path() const { return path_; }

  // Reads exactly n bytes from the master, waiting up to 2 s.
  std::vector<std::uint8_t> read_master(std::size_t n) {
    std::vector<std::uint8_t> out;
    const auto deadline = std::chrono::steady_clock::now() + 2s;
    while (out.size() < n && std::chrono::steady_clock::now() < deadline) {
      ::pollfd p{master_, POLLIN, 0};
      if (::poll(&p, 1, 50) <= 0) continue;
      std::uint8_t buf[256];
      const ssize_t r = ::read(master_, buf, std::min(sizeof buf, n - out.size()));
      if (r > 0) out.insert(out.end(), buf, buf + r);
    }
    return out;
  }

 private:
  int master_ = -1;
  int slave_ = -1;
  std::string path_;
};

serial::SerialConfig config_for(const Pty& pty) {
  serial::SerialConfig c;
  c.path = pty.path();
  c.baud = 1000000;
  return c;
}

}  // namespace

TEST(SerialPort, WritesWholeFramesAndReadsWhatArrives) {
  Pty pty;
  boost::asio::io_context io;
  serial::SerialPort port(io);
  port.open(config_for(pty));
  pty.release_slave();
  ASSERT_TRUE(port.is_open());

  const std::vector<std::uint8_t> frame = {0xFF, 0xFF, 0xFD, 0x00, 0x01,
                                           0x03, 0x00, 0x01, 0x19, 0x4E};
  std::error_code write_ec = make_error_code(TransportErrc::kNotOpen);
  port.async_write(frame, [&](std::error_code ec) { write_ec = ec; });
  io.run_for(500ms);
  io.restart();
  EXPECT_FALSE(write_ec) << write_ec.message();
  EXPECT_EQ(pty.read_master(frame.size()), frame);  // raw mode: no byte altered (0x0D, 0xFF...)

  const std::vector<std::uint8_t> reply = {0x0D, 0x0A, 0x11, 0x13, 0x7F, 0x00, 0xFF, 0x03};
  ASSERT_EQ(::write(pty.master(), reply.data(), reply.size()), static_cast<ssize_t>(reply.size()));
  std::vector<std::uint8_t> got;
  std::array<std::uint8_t, 64> buf{};
  std::function<void(std::error_code, std::size_t)> on_read = [&](std::error_code ec,
                                                                  std::size_t n) {
    ASSERT_FALSE(ec) << ec.message();
    got.insert(got.end(), buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(n));
    if (got.size() < reply.size()) port.async_read_some(buf, on_read);
  };
  port.async_read_some(buf, on_read);
  io.run_for(1s);
  EXPECT_EQ(got, reply);
}

TEST(SerialPort, RefusesASecondOpenOfTheSamePortWithAClearMessage) {
  Pty pty;
  boost::asio::io_context io;
  serial::SerialPort first(io);
  first.open(config_for(pty));
  serial::SerialPort second(io);
  try {
    second.open(config_for(pty));
    FAIL() << "second open succeeded";
  } catch (const std::runtime_error& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find(pty.path()), std::string::npos) << what;
    EXPECT_NE(what.find("in use by another process"), std::string::npos) << what;
  }
  std::string why;
  EXPECT_EQ(second.try_open(config_for(pty), &why), make_error_code(TransportErrc::kPortBusy));
  EXPECT_FALSE(second.is_open());
  first.close();
  EXPECT_FALSE(second.try_open(config_for(pty), &why)) << why;  // free again once closed
}

TEST(SerialPort, ReportsHangUpWhenTheOtherEndGoesAway) {
  Pty pty;
  boost::asio::io_context io;
  serial::SerialPort port(io);
  port.open(config_for(pty));
  pty.release_slave();
  std::error_code got;
  bool done = false;
  std::array<std::uint8_t, 16> buf{};
  port.async_read_some(buf, [&](std::error_code ec, std::size_t) {
    got = ec;
    done = true;
  });
  io.run_for(50ms);
  io.restart();
  EXPECT_FALSE(done);
  pty.close_master();  // the "USB adapter" is unplugged
  io.run_for(1s);
  ASSERT_TRUE(done);
  EXPECT_EQ(got, make_error_code(TransportErrc::kHangUp)) << got.message();
}

TEST(SerialPort, ThrowsNamingThePathWhenItCannotOpen) {
  boost::asio::io_context io;
  serial::SerialPort port(io);
  serial::SerialConfig c;
  c.path = "/nonexistent/ttyUSB9";
  try {
    port.open(c);
    FAIL() << "opened a nonexistent path";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/ttyUSB9"), std::string::npos) << e.what();
  }
}

TEST(SerialPort, ValidatesLineSettings) {
  serial::SerialConfig c;
  c.path = "/dev/null";
  c.stop_bits = 3;
  EXPECT_THROW(serial::validate(c), std::invalid_argument);
  c.stop_bits = 2;
  c.char_size = 9;
  EXPECT_THROW(serial::validate(c), std::invalid_argument);
  c.char_size = 8;
  c.path.clear();
  EXPECT_THROW(serial::validate(c), std::invalid_argument);
}

TEST(SerialPort, AcceptsParityAndTwoStopBits) {
  Pty pty;
  boost::asio::io_context io;
  serial::SerialPort port(io);
  auto c = config_for(pty);
  c.baud = 19200;
  c.parity = serial::Parity::kEven;
  c.stop_bits = 2;
  port.open(c);
  ::termios t{};
  ASSERT_EQ(::tcgetattr(pty.master(), &t), 0);
  // Linux's pty driver clears PARENB and forces CS8 whatever is asked (pty_set_termios), so
  // parity cannot be observed here; stop bits and speed are kept.
  EXPECT_TRUE(t.c_cflag & CSTOPB);
  EXPECT_EQ(::cfgetospeed(&t), static_cast<speed_t>(B19200));
}

TEST(SerialPort, ReportsNotOpenForIoOnAClosedPort) {
  boost::asio::io_context io;
  serial::SerialPort port(io);
  std::error_code got;
  std::array<std::uint8_t, 4> buf{};
  port.async_read_some(buf, [&](std::error_code ec, std::size_t) { got = ec; });
  io.run_for(100ms);
  EXPECT_EQ(got, make_error_code(TransportErrc::kNotOpen));
}

TEST(SerialPort, CloseAbortsAPendingReadWithoutCallingItAHangUp) {
  Pty pty;
  boost::asio::io_context io;
  serial::SerialPort port(io);
  port.open(config_for(pty));
  std::error_code got;
  bool done = false;
  std::array<std::uint8_t, 16> buf{};
  port.async_read_some(buf, [&](std::error_code ec, std::size_t) {
    got = ec;
    done = true;
  });
  port.close();
  io.run_for(500ms);
  ASSERT_TRUE(done);
  EXPECT_TRUE(got);
  EXPECT_NE(got, make_error_code(TransportErrc::kHangUp)) << got.message();
  EXPECT_FALSE(port.is_open());
}

TEST(SerialPort, ReopensOnANewDeviceAfterAHangUp) {
  boost::asio::io_context io;
  serial::SerialPort port(io);
  auto first = std::make_unique<Pty>();
  port.open(config_for(*first));
  first.reset();  // unplugged
  Pty second;     // plugged back in (a new device node, as USB re-enumeration gives)
  std::string why;
  ASSERT_FALSE(port.try_open(config_for(second), &why)) << why;
  const std::vector<std::uint8_t> bytes = {0x09, 0x03, 0x00, 0xB4, 0x00, 0x01, 0xC5, 0x64};
  std::error_code ec = make_error_code(TransportErrc::kNotOpen);
  port.async_write(bytes, [&](std::error_code e) { ec = e; });
  io.run_for(300ms);
  EXPECT_FALSE(ec) << ec.message();
  EXPECT_EQ(second.read_master(bytes.size()), bytes);
}
