// The ATI Net F/T CAN driver against a box played by the test over a Unix SOCK_SEQPACKET socket.
// Reply bytes are written out by hand from the ATI manual §15 (short format: base + 5 carries
// Fx Tx Fy Ty, base + 6 Fz Tz status sample, little-endian int16; the manual's example 56 02 is
// 0x0256).
#include <gtest/gtest.h>

#include <atomic>
#include <filesystem>
#include <future>
#include <mutex>
#include <thread>

#include "can_test_peer.hpp"
#include "contourd/drivers/ati/force_driver.hpp"

namespace contourd::drivers::ati {
namespace {

using testing::CanPeer;
using testing::poll_until;
using testing::RawFrame;
using testing::SeqpacketListener;

std::string temp_socket(const char* name) {
  return (std::filesystem::temp_directory_path() /
          (std::string("contourd-ati-") + name + "-" + std::to_string(::getpid()) + ".sock"))
      .string();
}

/// The box: answers each request short at 0x010 with the two replies; counts 1 sample per ms.
class TestBox {
 public:
  explicit TestBox(CanPeer& peer) : peer_(peer) {}
  ~TestBox() { stop(); }
  void start() {
    running_ = true;
    t0_ = std::chrono::steady_clock::now();
    thread_ = std::thread([this] { run(); });
  }
  void stop() {
    running_ = false;
    if (thread_.joinable()) thread_.join();
  }
  std::atomic<bool> answer{true};
  std::atomic<bool> fz_saturated{false};
  std::atomic<std::uint16_t> status{0};
  std::atomic<int> sample_offset{0};
  std::atomic<int> requests{0};
  std::atomic<int> biases{0};

 private:
  void run() {
    while (running_) {
      auto f = peer_.recv(0.005);
      if (!f || f->id != 0x010 || f->data.size() != 1) continue;
      if (f->data[0] == 0x04) {
        ++biases;
        continue;
      }
      if (f->data[0] != 0x02) continue;
      ++requests;
      if (!answer) continue;
      const auto ms = std::chrono::duration_cast<std::chrono::milliseconds>(
                          std::chrono::steady_clock::now() - t0_)
                          .count();
      const auto sample = static_cast<std::uint16_t>(ms + sample_offset);
      const std::uint16_t st = status;
      // Fx = 1234 (12.34 N), Tx = -500 (-0.5 N m), Fy = -100 (-1 N), Ty = 250 (0.25 N m)
      peer_.send(0x015, {0xD2, 0x04, 0x0C, 0xFE, 0x9C, 0xFF, 0xFA, 0x00});
      // Fz = 0x0256 = 598 (5.98 N) or 32767 (saturated), Tz = 1000 (1 N m), status, sample
      const bool sat = fz_saturated;
      peer_.send(0x016, {static_cast<std::uint8_t>(sat ? 0xFF : 0x56),
                         static_cast<std::uint8_t>(sat ? 0x7F : 0x02), 0xE8, 0x03,
                         static_cast<std::uint8_t>(st & 0xFF), static_cast<std::uint8_t>(st >> 8),
                         static_cast<std::uint8_t>(sample & 0xFF),
                         static_cast<std::uint8_t>(sample >> 8)});
    }
  }
  CanPeer& peer_;
  std::atomic<bool> running_{false};
  std::thread thread_;
  std::chrono::steady_clock::time_point t0_;
};

class AtiTest : public ::testing::Test {
 protected:
  AtiTest() : listener(temp_socket("box")), box(peer) {}
  void TearDown() override { box.stop(); }

  AtiCanConfig config() {
    AtiCanConfig c;
    c.bus = "unix:" + listener.path();
    c.log = [this](int, std::string line) {
      std::lock_guard l(log_mutex);
      log.push_back(std::move(line));
    };
    return c;
  }
  /// configure() with the box answering.
  void connect(AtiCanSensor& s) {
    auto fut = std::async(std::launch::async, [&] { return s.configure(); });
    const int fd = listener.accept(2.0);
    ASSERT_GE(fd, 0);
    peer.adopt(fd);
    box.start();
    ASSERT_FALSE(fut.get()) << s.last_error();
  }
  bool logged(const std::string& s) {
    std::lock_guard l(log_mutex);
    for (const auto& x : log) {
      if (x.find(s) != std::string::npos) return true;
    }
    return false;
  }

  SeqpacketListener listener;
  CanPeer peer;
  TestBox box;
  std::mutex log_mutex;
  std::vector<std::string> log;
};

TEST_F(AtiTest, RepliesAreScaledByCountsPerForceAndTorque) {
  AtiCanSensor s(config());
  connect(s);
  ASSERT_FALSE(s.activate());
  ForceReading r;
  ASSERT_TRUE(poll_until([&] { return s.read(r); }));
  EXPECT_DOUBLE_EQ(r.fx_n, 12.34);
  EXPECT_DOUBLE_EQ(r.fy_n, -1.0);
  EXPECT_DOUBLE_EQ(r.fz_n, 5.98);
  EXPECT_DOUBLE_EQ(r.tx_nm, -0.5);
  EXPECT_DOUBLE_EQ(r.ty_nm, 0.25);
  EXPECT_DOUBLE_EQ(r.tz_nm, 1.0);
  EXPECT_TRUE(s.last_error().empty()) << s.last_error();
}

TEST_F(AtiTest, FrameMatrixMapsTheSensorAxesToTheTable) {
  auto c = config();
  c.xy_matrix = {0.0, -1.0, 1.0, 0.0};  // sensor turned 90 degrees
  c.z_sign = -1.0;
  AtiCanSensor s(c);
  connect(s);
  ASSERT_FALSE(s.activate());
  ForceReading r;
  ASSERT_TRUE(poll_until([&] { return s.read(r); }));
  EXPECT_DOUBLE_EQ(r.fx_n, 1.0);    // -fy
  EXPECT_DOUBLE_EQ(r.fy_n, 12.34);  // fx
  EXPECT_DOUBLE_EQ(r.fz_n, -5.98);
  EXPECT_DOUBLE_EQ(r.tx_nm, -0.25);  // -ty
  EXPECT_DOUBLE_EQ(r.tz_nm, -1.0);
}

TEST_F(AtiTest, PollsAtThePollPeriodAndCountsNoGapsThePeriodExplains) {
  AtiCanSensor s(config());
  connect(s);
  ASSERT_FALSE(s.activate());
  const int r0 = box.requests;
  const auto st0 = s.stats();
  std::this_thread::sleep_for(std::chrono::milliseconds(400));
  const int polls = box.requests - r0;
  const auto st = s.stats();
  EXPECT_GT(polls, 150);  // 200 nominal at 2 ms
  EXPECT_LE(polls, 202);
  EXPECT_GE(st.samples - st0.samples, static_cast<std::uint64_t>(polls * 0.9));
  EXPECT_EQ(st.sample_gaps, 0U);
  EXPECT_GT(st.round_trip_p50_s, 0.0);
  std::printf(
      "[ figures ] ATI poll over the socketpair: %d requests in 0.4 s, reply p50 %.1f us, max %.1f "
      "us\n",
      polls, st.round_trip_p50_s * 1e6, st.round_trip_max_s * 1e6);
}

TEST_F(AtiTest, SampleNumberJumpIsCountedAndLoggedNotAFault) {
  AtiCanSensor s(config());
  connect(s);
  ASSERT_FALSE(s.activate());
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  box.sample_offset = 50;
  ASSERT_TRUE(poll_until([&] { return s.stats().sample_gaps >= 40; }));
  EXPECT_LE(s.stats().sample_gaps, 55U);
  EXPECT_TRUE(poll_until([&] { return logged("sample number jumped"); }));
  ForceReading r;
  EXPECT_TRUE(poll_until([&] { return s.read(r); }));
  EXPECT_EQ(s.state(), DeviceState::kActive);
}

TEST_F(AtiTest, SaturatedChannelMakesTheReadingNotOkAndIsNamed) {
  AtiCanSensor s(config());
  connect(s);
  ASSERT_FALSE(s.activate());
  box.fz_saturated = true;
  ForceReading r;
  ASSERT_TRUE(poll_until([&] { return !s.read(r) && r.seq > 0 && r.fz_n > 300.0; }));
  EXPECT_EQ(s.last_error(), "ATI 0x010: saturated Fz");
  EXPECT_EQ(s.force_fault(), ForceFault::kSaturated);
  box.fz_saturated = false;
  ASSERT_TRUE(poll_until([&] { return s.read(r); }));
  EXPECT_TRUE(s.last_error().empty());
  EXPECT_EQ(s.force_fault(), ForceFault::kNone);
}

TEST_F(AtiTest, NonZeroStatusNamesItsBits) {
  AtiCanSensor s(config());
  connect(s);
  ASSERT_FALSE(s.activate());
  box.status = 0x8001;
  ForceReading r;
  ASSERT_TRUE(poll_until([&] { return !s.read(r) && r.seq > 0; }));
  EXPECT_EQ(s.stats().last_status, 0x8001);
  EXPECT_EQ(s.last_error(), "ATI 0x010: status 0x8001: bit 15 any error, bit 0");
  EXPECT_EQ(s.state(), DeviceState::kActive);
}

TEST_F(AtiTest, SilentBoxFaultsAfterTheStaleTimeoutAndResetResumes) {
  AtiCanSensor s(config());
  connect(s);
  ASSERT_FALSE(s.activate());
  box.answer = false;
  const auto t0 = std::chrono::steady_clock::now();
  ASSERT_TRUE(poll_until([&] { return s.state() == DeviceState::kFault; }));
  const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_GE(took, 0.015);
  EXPECT_LT(took, 0.2);
  EXPECT_EQ(s.last_error(), "ATI 0x010 on unix:" + listener.path() + ": no reply for 0.020 s");
  ForceReading r;
  EXPECT_FALSE(s.read(r));
  box.answer = true;
  ASSERT_FALSE(s.reset()) << s.last_error();
  EXPECT_EQ(s.state(), DeviceState::kActive);
  EXPECT_TRUE(poll_until([&] { return s.read(r); }));
}

TEST_F(AtiTest, BiasSendsTheBiasCommand) {
  auto c = config();
  c.bias_on_activate = true;
  AtiCanSensor s(c);
  connect(s);
  EXPECT_EQ(box.biases, 0);
  ASSERT_FALSE(s.activate());
  EXPECT_TRUE(poll_until([&] { return box.biases == 1; }));
  ASSERT_FALSE(s.bias());
  EXPECT_TRUE(poll_until([&] { return box.biases == 2; }));
}

TEST(AtiConfigure, NoBoxOnTheBusFailsConfigure) {
  SeqpacketListener listener(temp_socket("none"));
  AtiCanConfig c;
  c.bus = "unix:" + listener.path();
  AtiCanSensor s(c);
  auto fut = std::async(std::launch::async, [&] { return s.configure(); });
  CanPeer peer;
  peer.adopt(listener.accept(2.0));
  int requests = 0;
  while (auto f = peer.recv(0.3)) {
    if (*f == RawFrame{0x010, {0x02}}) ++requests;
  }
  EXPECT_TRUE(fut.get());
  EXPECT_GT(requests, 10);
  EXPECT_NE(s.last_error().find("ATI 0x010 on unix:"), std::string::npos);
  EXPECT_NE(s.last_error().find("no reply to short requests within 0.500 s"), std::string::npos)
      << s.last_error();
}

TEST(AtiConfigure, ValidateRefusesABaseIdWithoutRoomForTheReplies) {
  AtiCanConfig c;
  c.base_id = 0x7FA;
  EXPECT_THROW(validate(c), std::invalid_argument);
  c.base_id = 0x7F9;
  EXPECT_NO_THROW(validate(c));
  c.stale_timeout_s = c.poll_period_s;
  EXPECT_THROW(validate(c), std::invalid_argument);
}

}  // namespace
}  // namespace contourd::drivers::ati
