// SerialPort over a pseudo-terminal pair: the test holds the master in raw mode, the port opens
// the slave path as a driver would open /dev/ttyUSB0. And over a Unix stream socket (path
// unix:PATH), the test holding the listening end as the emulated cell does.

#include "contourd/drivers/serial/serial_port.hpp"

#include <fcntl.h>
#include <gtest/gtest.h>
#include <poll.h>
#include <pty.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <termios.h>
#include <unistd.h>

#include <array>
#include <boost/asio/io_context.hpp>
#include <chrono>
#include <cstdio>
#include <functional>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "../../drivers/src/serial_link.hpp"
#include "contourd/drivers/manual_clock.hpp"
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

namespace {

// The emulator's side of a `unix:PATH` line: a listening Unix stream socket in a fresh directory.
class SocketPeer {
 public:
  SocketPeer() {
    char dir[] = "/tmp/serial-port-test-XXXXXX";
    if (::mkdtemp(dir) == nullptr) throw std::runtime_error("mkdtemp failed");
    dir_ = dir;
    path_ = dir_ + "/line.sock";
    listener_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    ::sockaddr_un addr{};
    addr.sun_family = AF_UNIX;
    std::snprintf(addr.sun_path, sizeof addr.sun_path, "%s", path_.c_str());
    if (::bind(listener_, reinterpret_cast<const ::sockaddr*>(&addr), sizeof addr) != 0 ||
        ::listen(listener_, 1) != 0) {
      throw std::runtime_error("cannot listen on " + path_);
    }
  }
  ~SocketPeer() {
    close_peer();
    ::close(listener_);
    ::unlink(path_.c_str());
    ::rmdir(dir_.c_str());
  }
  // Takes the port's connection (connect() has completed by then: it queued on the backlog).
  void accept() { peer_ = ::accept(listener_, nullptr, nullptr); }
  void close_peer() {
    if (peer_ >= 0) ::close(peer_);
    peer_ = -1;
  }
  int peer() const { return peer_; }
  std::string config_path() const { return "unix:" + path_; }

  std::vector<std::uint8_t> read_peer(std::size_t n) {
    std::vector<std::uint8_t> out;
    const auto deadline = std::chrono::steady_clock::now() + 5s;
    while (out.size() < n && std::chrono::steady_clock::now() < deadline) {
      ::pollfd p{peer_, POLLIN, 0};
      if (::poll(&p, 1, 50) <= 0) continue;
      std::uint8_t buf[256];
      const ssize_t r = ::read(peer_, buf, std::min(sizeof buf, n - out.size()));
      if (r <= 0) break;
      out.insert(out.end(), buf, buf + r);
    }
    return out;
  }

 private:
  std::string dir_, path_;
  int listener_ = -1;
  int peer_ = -1;
};

// Turns the io_context until `done()` (the bound only ends a broken test; nothing is timed).
template <typename Pred>
void run_until(boost::asio::io_context& io, Pred done) {
  const auto deadline = std::chrono::steady_clock::now() + 10s;
  while (!done() && std::chrono::steady_clock::now() < deadline) {
    io.restart();
    io.run_for(10ms);
  }
}

}  // namespace

TEST(SerialPort, UnixPathConnectsASocketAndCarriesBytesBothWaysUnaltered) {
  SocketPeer peer;
  boost::asio::io_context io;
  serial::SerialPort port(io);
  serial::SerialConfig c;
  c.path = peer.config_path();
  c.baud = 1000000;  // no line settings on a socket: accepted and not applied
  c.parity = serial::Parity::kEven;
  port.open(c);
  peer.accept();
  ASSERT_GE(peer.peer(), 0);
  ASSERT_TRUE(port.is_open());
  EXPECT_EQ(port.config().path, c.path);

  const std::vector<std::uint8_t> frame = {0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x0D, 0x0A};
  bool wrote = false;
  std::error_code write_ec = make_error_code(TransportErrc::kNotOpen);
  port.async_write(frame, [&](std::error_code ec) {
    write_ec = ec;
    wrote = true;
  });
  run_until(io, [&] { return wrote; });
  EXPECT_FALSE(write_ec) << write_ec.message();
  EXPECT_EQ(peer.read_peer(frame.size()), frame);

  // Bytes that arrived before a flush are discarded; those after it are read.
  const std::vector<std::uint8_t> stale = {0x11, 0x13};
  ASSERT_EQ(::write(peer.peer(), stale.data(), stale.size()), 2);
  // A Unix socket's write() has put the bytes in the reader's buffer when it returns.
  EXPECT_FALSE(port.flush());
  const std::vector<std::uint8_t> reply = {0x0D, 0x0A, 0x7F, 0x00, 0xFF, 0x03};
  ASSERT_EQ(::write(peer.peer(), reply.data(), reply.size()), static_cast<ssize_t>(reply.size()));
  std::vector<std::uint8_t> got;
  std::array<std::uint8_t, 64> buf{};
  std::function<void(std::error_code, std::size_t)> on_read = [&](std::error_code ec,
                                                                  std::size_t n) {
    ASSERT_FALSE(ec) << ec.message();
    got.insert(got.end(), buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(n));
    if (got.size() < reply.size()) port.async_read_some(buf, on_read);
  };
  port.async_read_some(buf, on_read);
  run_until(io, [&] { return got.size() >= reply.size(); });
  EXPECT_EQ(got, reply);
}

TEST(SerialPort, UnixPathReportsHangUpWhenThePeerCloses) {
  SocketPeer peer;
  boost::asio::io_context io;
  serial::SerialPort port(io);
  serial::SerialConfig c;
  c.path = peer.config_path();
  port.open(c);
  peer.accept();
  std::error_code got;
  bool done = false;
  std::array<std::uint8_t, 16> buf{};
  port.async_read_some(buf, [&](std::error_code ec, std::size_t) {
    got = ec;
    done = true;
  });
  io.poll();
  EXPECT_FALSE(done);
  peer.close_peer();  // the emulated line hung up
  run_until(io, [&] { return done; });
  ASSERT_TRUE(done);
  EXPECT_EQ(got, make_error_code(TransportErrc::kHangUp)) << got.message();
  // Reconnecting works as reopening a tty does.
  std::string why;
  EXPECT_FALSE(port.try_open(c, &why)) << why;
}

TEST(SerialPort, UnixPathWithoutAListenerFailsNamingThePath) {
  boost::asio::io_context io;
  serial::SerialPort port(io);
  serial::SerialConfig c;
  c.path = "unix:/nonexistent/dxl.sock";
  try {
    port.open(c);
    FAIL() << "connected to a nonexistent socket";
  } catch (const std::runtime_error& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("unix:/nonexistent/dxl.sock: cannot connect"), std::string::npos) << what;
  }
  std::string why;
  EXPECT_TRUE(port.try_open(c, &why));
  EXPECT_FALSE(port.is_open());
  c.path = "unix:";
  EXPECT_THROW(serial::validate(c), std::invalid_argument);
  c.path = "unix:/" + std::string(120, 'x');
  EXPECT_THROW(serial::validate(c), std::invalid_argument);
}

TEST(SerialLink, AReplyThatArrivedBeforeALateWaitCountsAsInTime) {
  // The driver's thread was descheduled past its deadline (the clock is moved past it before
  // the wait starts): the reply already in the socket is the device's answer in time, not a
  // timeout. A wait with nothing arrived still times out.
  SocketPeer peer;
  contourd::drivers::ManualClock clock;
  serial::SerialConfig c;
  c.path = peer.config_path();
  contourd::drivers::detail::SerialLink link(c, clock);
  std::vector<std::uint8_t> got;
  link.set_consumer(
      [&](std::span<const std::uint8_t> b) { got.insert(got.end(), b.begin(), b.end()); });
  std::string why;
  ASSERT_FALSE(link.open(&why)) << why;
  peer.accept();
  const auto silent_deadline = link.after_s(0.010);
  clock.advance(std::chrono::milliseconds(20));
  EXPECT_FALSE(link.run_until(silent_deadline, [&] { return !got.empty(); }));

  const std::vector<std::uint8_t> reply = {0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x04, 0x00, 0x55};
  const auto deadline = link.after_s(0.010);
  ASSERT_EQ(::write(peer.peer(), reply.data(), reply.size()), static_cast<ssize_t>(reply.size()));
  clock.advance(std::chrono::milliseconds(200));  // the thread ran 200 ms late
  EXPECT_TRUE(link.run_until(deadline, [&] { return got.size() >= reply.size(); }));
  EXPECT_EQ(got, reply);
}
