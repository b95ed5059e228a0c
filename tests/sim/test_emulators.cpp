// The device emulators on their own: the vendors' example frames (docs/protocols.md,
// from the ROBOTIS e-Manual and the Robotiq manual) sent over the pty get the documented answers,
// the fault switch parser, and `contour-sim emulate` as a program (links, control FIFO, SIGTERM).
#include <fcntl.h>
#include <gtest/gtest.h>
#include <poll.h>
#include <signal.h>
#include <stdlib.h>
#include <sys/wait.h>
#include <termios.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <string>
#include <thread>
#include <vector>

#include "../support/process.hpp"
#include "contourd/drivers/bytes.hpp"
#include "contourd/drivers/dynamixel/arm_driver.hpp"
#include "contourd/drivers/dynamixel/protocol.hpp"
#include "contourd/drivers/ft300/modbus_rtu.hpp"
#include "contourd/drivers/ft300/stream.hpp"
#include "contourd/emulators/emulator.hpp"
#include "contourd/part/part.hpp"
#include "emulate_devices.hpp"

namespace fs = std::filesystem;
namespace dxl = contourd::drivers::dynamixel;
using Bytes = std::vector<std::uint8_t>;
using namespace std::chrono_literals;

namespace {

/// The test's end of an emulated line: the slave opened raw, as a driver would.
class Port {
 public:
  explicit Port(const std::string& path) {
    fd_ = ::open(path.c_str(), O_RDWR | O_NOCTTY | O_NONBLOCK);
    if (fd_ < 0) throw std::runtime_error("cannot open " + path);
    ::termios t{};
    ::tcgetattr(fd_, &t);
    ::cfmakeraw(&t);
    ::tcsetattr(fd_, TCSANOW, &t);
  }
  ~Port() { ::close(fd_); }
  void send(const Bytes& b) {
    ASSERT_EQ(::write(fd_, b.data(), b.size()), static_cast<ssize_t>(b.size()));
  }
  /// Everything that arrives within `quiet` of the last byte (at most `total`).
  Bytes receive(std::chrono::milliseconds quiet = 100ms, std::chrono::milliseconds total = 1000ms) {
    Bytes out;
    const auto end = std::chrono::steady_clock::now() + total;
    while (std::chrono::steady_clock::now() < end) {
      pollfd p{fd_, POLLIN, 0};
      if (::poll(&p, 1, static_cast<int>(quiet.count())) <= 0) break;
      std::uint8_t buf[512];
      const ssize_t n = ::read(fd_, buf, sizeof buf);
      if (n <= 0) break;
      out.insert(out.end(), buf, buf + n);
    }
    return out;
  }

 private:
  int fd_ = -1;
};

std::vector<dxl::Packet> parse_status(const Bytes& b, std::vector<Bytes>& params) {
  dxl::StatusParser p;
  std::vector<dxl::Packet> out;
  std::span<const std::uint8_t> in(b);
  while (!in.empty()) {
    in = in.subspan(p.feed(in));
    dxl::Packet pkt;
    while (p.next(pkt)) {
      params.emplace_back(pkt.params.begin(), pkt.params.end());
      out.push_back(pkt);
    }
  }
  return out;
}

class Emulators : public ::testing::Test {
 protected:
  Emulators() {
    std::string t = (fs::temp_directory_path() / "contourd-emu-XXXXXX").string();
    if (!::mkdtemp(t.data())) throw std::runtime_error("mkdtemp");
    dir = t;
    contourd::sim::EmulatorOptions o;
    o.sim.part = contourd::sim::load_part(fs::path(CONTOURD_PARTS_DIR) / "square-60.json");
    o.arm_link = (dir / "dxl").string();
    o.force_link = (dir / "ft300").string();
    o.force_power_up_stream = false;
    emu = std::make_unique<contourd::sim::CellEmulator>(o);
    emu->start();
  }
  ~Emulators() override {
    emu.reset();
    fs::remove_all(dir);
  }
  fs::path dir;
  std::unique_ptr<contourd::sim::CellEmulator> emu;
};

}  // namespace

TEST_F(Emulators, LinksPointAtThePtySlaves) {
  EXPECT_TRUE(fs::is_symlink(dir / "dxl"));
  EXPECT_EQ(fs::read_symlink(dir / "dxl").string(), emu->arm_slave());
  EXPECT_EQ(emu->force_slave().rfind("/dev/pts/", 0), 0u) << emu->force_slave();
}

TEST_F(Emulators, DynamixelAnswersTheEManualExamples) {
  Port port((dir / "dxl").string());
  // Ping ID 1 (e-Manual): the reply carries model 1020 (XM430-W350) and the firmware.
  port.send({0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01, 0x19, 0x4E});
  std::vector<Bytes> params;
  auto pk = parse_status(port.receive(), params);
  ASSERT_EQ(pk.size(), 1u);
  EXPECT_EQ(pk[0].id, 1);
  EXPECT_EQ(pk[0].error, 0);
  EXPECT_EQ(params[0], (Bytes{0xFC, 0x03, 46}));

  // Write 512 to Goal Position (116) of ID 1: the e-Manual's OK reply, byte for byte.
  port.send({0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x09, 0x00, 0x03, 0x74, 0x00, 0x00, 0x02, 0x00, 0x00,
             0xCA, 0x89});
  EXPECT_EQ(port.receive(),
            (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x04, 0x00, 0x55, 0x00, 0xA1, 0x0C}));

  // Sync Read of Present Position (132, 4 bytes) for IDs 1 and 2: one status each, in order,
  // with the ODE arm's motor angles in counts.
  port.send({0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0x09, 0x00, 0x82, 0x84, 0x00, 0x04, 0x00, 0x01, 0x02,
             0xCE, 0xFA});
  params.clear();
  pk = parse_status(port.receive(), params);
  ASSERT_EQ(pk.size(), 2u);
  EXPECT_EQ(pk[0].id, 1);
  EXPECT_EQ(pk[1].id, 2);
  const auto q = emu->joint_positions_rad();
  for (int i = 0; i < 2; ++i) {
    dxl::JointConfig j;
    ASSERT_EQ(params[i].size(), 4u);
    EXPECT_NEAR(contourd::drivers::bytes::get_i32_le(params[i]), dxl::rad_to_counts(j, 4096, q[i]),
                1);
  }

  // Torque on (generated vector), then Operating Mode (EEPROM) is refused: access error 7.
  port.send({0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x06, 0x00, 0x03, 0x40, 0x00, 0x01, 0xDB, 0x66});
  EXPECT_EQ(port.receive(),
            (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x04, 0x00, 0x55, 0x00, 0xA1, 0x0C}));
  port.send({0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x06, 0x00, 0x03, 0x0B, 0x00, 0x03, 0x48, 0xE3});
  params.clear();
  pk = parse_status(port.receive(), params);
  ASSERT_EQ(pk.size(), 1u);
  EXPECT_EQ(pk[0].error, 0x07);

  // A hardware error sets the alert bit and shows in Hardware Error Status (70, read vector).
  emu->apply_fault("servo-error=1:overload");
  std::this_thread::sleep_for(20ms);
  const Bytes read70{0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00,
                     0x02, 0x46, 0x00, 0x01, 0x00, 0x3C, 0xA3};
  port.send(read70);
  params.clear();
  pk = parse_status(port.receive(), params);
  ASSERT_EQ(pk.size(), 1u);
  EXPECT_EQ(pk[0].error, 0x80);
  EXPECT_EQ(params[0], Bytes{0x20});
  // Reboot (e-Manual vector): answered before the restart (still alerting), then cleared.
  port.send({0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x08, 0x2F, 0x4E});
  params.clear();
  pk = parse_status(port.receive(), params);
  ASSERT_EQ(pk.size(), 1u);
  EXPECT_EQ(pk[0].error, 0x80);
  port.send(read70);
  params.clear();
  pk = parse_status(port.receive(), params);
  ASSERT_EQ(pk.size(), 1u);
  EXPECT_EQ(pk[0].error, 0x00);
  EXPECT_EQ(params[0], Bytes{0x00});
  EXPECT_EQ(emu->stats().reboots, 1u);
}

// The stream's pacing on emulated time: the server alone, ticked every millisecond as the
// cell's loop does, sends one frame per 10 ms period.
TEST(Ft300Server, StreamsOneFramePerPeriodAtOneHundredHertzOnEmulatedTime) {
  contourd::sim::detail::Ft300Server server(true, 100.0);
  std::vector<std::uint8_t> out;
  contourd::drivers::ft300::StreamParser parser;
  std::vector<int> at_ms;
  for (int ms = 0; ms < 500; ++ms) {
    out.clear();
    server.tick(ms * 0.001, out);
    std::span<const std::uint8_t> in(out);
    while (!in.empty()) {
      in = in.subspan(parser.feed(in));
      contourd::drivers::ft300::StreamFrame f;
      while (parser.next(f)) at_ms.push_back(ms);
    }
  }
  // The next frame's time adds 0.01 s in floating point, so a frame due on a tick can go out
  // on the next one: each frame within a tick of its period, none lost or doubled.
  ASSERT_EQ(at_ms.size(), 50u);
  for (std::size_t i = 0; i < at_ms.size(); ++i) {
    EXPECT_GE(at_ms[i], 10 * static_cast<int>(i));
    EXPECT_LE(at_ms[i], 10 * static_cast<int>(i) + 1);
  }
  EXPECT_EQ(server.frames, 50u);
  EXPECT_EQ(parser.crc_errors(), 0u);
}

TEST_F(Emulators, Ft300AnswersTheManualsFramesAndStreamsAtOneHundredHertz) {
  namespace mb = contourd::drivers::modbus;
  Port port((dir / "ft300").string());
  // Read Fx (Robotiq manual): 09 03 02 hi lo CRC, the table's fx in hundredths of a newton.
  port.send({0x09, 0x03, 0x00, 0xB4, 0x00, 0x01, 0xC5, 0x64});
  const Bytes reply = port.receive();
  std::uint16_t fx = 0;
  const auto r = mb::decode_read_reply(reply, 9, 1, std::span(&fx, 1));
  ASSERT_EQ(r.status, mb::ReplyStatus::kOk);
  EXPECT_NEAR(static_cast<std::int16_t>(fx) / 100.0, emu->table_force_n().x, 0.2);

  // Start the stream: the echo, then 16-byte frames at 100 Hz.
  port.send({0x09, 0x10, 0x01, 0x9A, 0x00, 0x01, 0x02, 0x02, 0x00, 0xCD, 0xCA});
  const auto t0 = std::chrono::steady_clock::now();
  Bytes stream;
  while (std::chrono::steady_clock::now() - t0 < 500ms) {
    const Bytes b = port.receive(20ms, 100ms);
    stream.insert(stream.end(), b.begin(), b.end());
  }
  ASSERT_GE(stream.size(), 8u);
  EXPECT_EQ(Bytes(stream.begin(), stream.begin() + 8),
            (Bytes{0x09, 0x10, 0x01, 0x9A, 0x00, 0x01, 0x21, 0x52}));
  contourd::drivers::ft300::StreamParser parser;
  std::span<const std::uint8_t> in(stream);
  std::size_t frames = 0;
  while (!in.empty()) {
    in = in.subspan(parser.feed(in));
    contourd::drivers::ft300::StreamFrame f;
    while (parser.next(f)) ++frames;
  }
  // Frames flow, whole and with good CRCs; their rate over the pty is wall time (the server's
  // pacing, exactly 100 Hz, is Ft300Server.StreamsOneFramePerPeriod... above).
  EXPECT_GT(frames, 0u);
  EXPECT_EQ(parser.crc_errors(), 0u);

  // 50 x 0xFF stops it.
  port.send(Bytes(50, 0xFF));
  std::this_thread::sleep_for(50ms);
  (void)port.receive(20ms, 100ms);
  EXPECT_TRUE(port.receive(50ms, 200ms).empty());
  EXPECT_EQ(emu->stats().stream_stops, 1u);
}

TEST_F(Emulators, RejectsUnknownFaultSwitchesAndBadValues) {
  auto message = [&](const std::string& line) {
    try {
      emu->apply_fault(line);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  EXPECT_NE(message("melt").find("unknown fault switch 'melt'"), std::string::npos);
  EXPECT_NE(message("arm-drop=2").find("probability must be 0..1"), std::string::npos);
  EXPECT_NE(message("servo-error=3:melting").find("unknown hardware error 'melting'"),
            std::string::npos);
  EXPECT_NE(message("servo-error=300:overload").find("servo ID must be 0..252"), std::string::npos);
  EXPECT_NE(message("force-offset=1,2").find("expected FX,FY,FZ"), std::string::npos);
  EXPECT_EQ(message("force-offset=1,2,3"), "accepted");
  EXPECT_EQ(message("clear"), "accepted");
}

TEST_F(Emulators, HangUpRemovesTheLinkAndComesBackOnANewPty) {
  Port port((dir / "dxl").string());
  emu->apply_fault("arm-hangup=0.2");
  ASSERT_TRUE([&] {
    for (int i = 0; i < 200; ++i) {
      if (!fs::exists(fs::symlink_status(dir / "dxl"))) return true;
      std::this_thread::sleep_for(1ms);
    }
    return false;
  }());
  // The old slave reads EIO (or end of file): the device is gone.
  std::this_thread::sleep_for(600ms);
  EXPECT_TRUE(fs::is_symlink(dir / "dxl"));
  EXPECT_EQ(emu->stats().arm_links, 2u);
  Port again((dir / "dxl").string());
  again.send({0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01, 0x19, 0x4E});
  std::vector<Bytes> params;
  EXPECT_EQ(parse_status(again.receive(), params).size(), 1u);
}

TEST(ContourSimEmulate, ServesUntilSigtermAndRemovesItsLinks) {
  std::string t = (fs::temp_directory_path() / "contourd-emu-XXXXXX").string();
  ASSERT_TRUE(::mkdtemp(t.data()));
  const fs::path dir = t;
  int out[2];
  ASSERT_EQ(::pipe(out), 0);
  const std::string part = std::string(CONTOURD_PARTS_DIR) + "/square-60.json";
  const std::string arm = "dynamixel:" + (dir / "dxl").string();
  const std::string force = "ft300:" + (dir / "ft300").string();
  const std::string fifo = (dir / "control").string();
  const pid_t parent = ::getpid();
  const pid_t pid = ::fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    contourd::test::die_with_parent(parent);
    ::dup2(out[1], 1);
    ::close(out[0]);
    ::execl(CONTOUR_SIM_PATH, "contour-sim", "emulate", "--part", part.c_str(), "--arm",
            arm.c_str(), "--force", force.c_str(), "--control", fifo.c_str(), "--seed", "3",
            static_cast<char*>(nullptr));
    ::_exit(127);
  }
  ::close(out[1]);
  std::string text;
  const auto end = std::chrono::steady_clock::now() + 10s;
  while (text.find("ready\n") == std::string::npos && std::chrono::steady_clock::now() < end) {
    pollfd p{out[0], POLLIN, 0};
    if (::poll(&p, 1, 100) <= 0) continue;
    char buf[256];
    const ssize_t n = ::read(out[0], buf, sizeof buf);
    if (n <= 0) break;
    text.append(buf, static_cast<std::size_t>(n));
  }
  EXPECT_NE(text.find("arm: " + arm + " -> /dev/pts/"), std::string::npos) << text;
  EXPECT_NE(text.find("ready"), std::string::npos) << text;
  EXPECT_TRUE(fs::is_symlink(dir / "dxl"));
  EXPECT_TRUE(fs::is_symlink(dir / "ft300"));
  // A fault line through the control FIFO: the servo chain goes silent.
  {
    const int f = ::open(fifo.c_str(), O_WRONLY | O_NONBLOCK);
    ASSERT_GE(f, 0);
    const std::string line = "arm-silent\n";
    ASSERT_EQ(::write(f, line.data(), line.size()), static_cast<ssize_t>(line.size()));
    ::close(f);
    std::this_thread::sleep_for(50ms);
    Port port((dir / "dxl").string());
    port.send({0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01, 0x19, 0x4E});
    EXPECT_TRUE(port.receive(50ms, 200ms).empty());
  }
  ::kill(pid, SIGTERM);
  int status = 0;
  ASSERT_EQ(::waitpid(pid, &status, 0), pid);
  ::close(out[0]);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << status;
  EXPECT_FALSE(fs::exists(fs::symlink_status(dir / "dxl")));
  EXPECT_FALSE(fs::exists(fs::symlink_status(dir / "ft300")));
  EXPECT_FALSE(fs::exists(fs::symlink_status(fifo)));
  fs::remove_all(dir);
}
