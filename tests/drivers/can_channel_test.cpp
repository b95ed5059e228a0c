// CAN channels: the SOCK_SEQPACKET implementation through a socketpair and through a listening
// "hub" socket; the SocketCAN implementation where the kernel has AF_CAN (skipped otherwise).

#include "contourd/drivers/can/can_channel.hpp"

#include <gtest/gtest.h>
#include <linux/can.h>
#include <linux/can/error.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <boost/asio/io_context.hpp>
#include <cerrno>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <string>
#include <system_error>

#include "contourd/drivers/can/error_frame.hpp"
#include "contourd/drivers/transport_error.hpp"

namespace can = contourd::drivers::can;
using contourd::drivers::TransportErrc;
using namespace std::chrono_literals;

namespace {

struct Pair {
  boost::asio::io_context io;
  std::unique_ptr<can::CanChannel> a;
  int b = -1;  // raw peer end, used like the bus hub would
  Pair() {
    int sv[2];
    if (::socketpair(AF_UNIX, SOCK_SEQPACKET, 0, sv) != 0) throw std::runtime_error("socketpair");
    a = can::adopt_seqpacket(io, sv[0]);
    b = sv[1];
  }
  ~Pair() {
    if (b >= 0) ::close(b);
  }
};

// Runs the io_context until `done` or 2 s.
template <class Pred>
void run_until(boost::asio::io_context& io, Pred done) {
  const auto deadline = std::chrono::steady_clock::now() + 2s;
  while (!done() && std::chrono::steady_clock::now() < deadline) {
    io.run_for(10ms);
    io.restart();
  }
}

}  // namespace

TEST(SeqpacketCanChannel, WritesWholeCanFrameRecords) {
  Pair p;
  const can::Frame f = can::make_frame(0x605, {0x40, 0x41, 0x60, 0x00, 0, 0, 0, 0});
  std::error_code result = make_error_code(TransportErrc::kNotOpen);
  bool done = false;
  p.a->async_write(f, [&](std::error_code ec) {
    result = ec;
    done = true;
  });
  run_until(p.io, [&] { return done; });
  EXPECT_FALSE(result) << result.message();
  alignas(canfd_frame) unsigned char buf[sizeof(canfd_frame)];
  const ssize_t n = ::recv(p.b, buf, sizeof buf, MSG_DONTWAIT);
  ASSERT_EQ(n, static_cast<ssize_t>(sizeof(can_frame)));
  can_frame cf;
  std::memcpy(&cf, buf, sizeof cf);
  EXPECT_EQ(can::from_can_frame(cf), f);
}

TEST(SeqpacketCanChannel, ReadsFramesAndErrorFramesWithATimestamp) {
  Pair p;
  const can::Frame data = can::make_frame(0x185, {0x37, 0x02, 0x10, 0x27, 0x00, 0x00});
  const can::Frame err = can::make_error_frame(CAN_ERR_BUSOFF);
  for (const auto& f : {data, err}) {
    const can_frame cf = can::to_can_frame(f);
    ASSERT_EQ(::send(p.b, &cf, sizeof cf, 0), static_cast<ssize_t>(sizeof cf));
  }
  std::vector<can::TimedFrame> got;
  const auto before = std::chrono::steady_clock::now();
  std::function<void(std::error_code, const can::TimedFrame&)> on_read =
      [&](std::error_code ec, const can::TimedFrame& tf) {
        ASSERT_FALSE(ec) << ec.message();
        got.push_back(tf);
        if (got.size() < 2) p.a->async_read(on_read);
      };
  p.a->async_read(on_read);
  run_until(p.io, [&] { return got.size() == 2; });
  ASSERT_EQ(got.size(), 2u);
  EXPECT_EQ(got[0].frame, data);
  EXPECT_GE(got[0].received, before);
  // SO_TIMESTAMP works on AF_UNIX sockets too: the kernel stamped the record on arrival.
  ASSERT_TRUE(got[0].has_kernel_time);
  const auto age = std::chrono::system_clock::now() - got[0].kernel_time;
  EXPECT_GE(age, 0s);
  EXPECT_LT(age, 5s);
  EXPECT_TRUE(got[1].frame.is_error());
  const auto e = can::decode_error_frame(got[1].frame);
  ASSERT_TRUE(e.has_value());
  EXPECT_EQ(e->state(), can::BusState::kBusOff);
}

TEST(SeqpacketCanChannel, SkipsRecordsThatAreNotCanFrames) {
  Pair p;
  canfd_frame fd{};
  fd.can_id = 0x123;
  fd.len = 12;
  ASSERT_EQ(::send(p.b, &fd, sizeof fd, 0), static_cast<ssize_t>(sizeof fd));  // 72-byte record
  const unsigned char junk[5] = {1, 2, 3, 4, 5};
  ASSERT_EQ(::send(p.b, junk, sizeof junk, 0), 5);
  const can_frame cf = can::to_can_frame(can::make_frame(0x701, {0x05}));
  ASSERT_EQ(::send(p.b, &cf, sizeof cf, 0), static_cast<ssize_t>(sizeof cf));
  bool done = false;
  can::Frame got;
  p.a->async_read([&](std::error_code ec, const can::TimedFrame& tf) {
    EXPECT_FALSE(ec);
    got = tf.frame;
    done = true;
  });
  run_until(p.io, [&] { return done; });
  ASSERT_TRUE(done);
  EXPECT_EQ(got, can::make_frame(0x701, {0x05}));
  EXPECT_EQ(p.a->malformed_records(), 2u);
}

TEST(SeqpacketCanChannel, ReportsLinkLossWhenThePeerCloses) {
  Pair p;
  std::error_code got;
  bool done = false;
  p.a->async_read([&](std::error_code ec, const can::TimedFrame&) {
    got = ec;
    done = true;
  });
  p.io.run_for(20ms);
  p.io.restart();
  EXPECT_FALSE(done);
  ::close(p.b);
  p.b = -1;
  run_until(p.io, [&] { return done; });
  ASSERT_TRUE(done);
  EXPECT_EQ(got, make_error_code(TransportErrc::kLinkLost));
  EXPECT_EQ(p.a->try_write(can::make_frame(0x080, {})), make_error_code(TransportErrc::kLinkLost));
}

TEST(SeqpacketCanChannel, KeepsWriteOrderAndTryWriteDoesNotJumpTheQueue) {
  Pair p;
  int completed = 0;
  for (std::uint8_t i = 0; i < 20; ++i) {
    p.a->async_write(can::make_frame(0x200 + i, {i}), [&](std::error_code ec) {
      EXPECT_FALSE(ec);
      ++completed;
    });
  }
  EXPECT_EQ(p.a->try_write(can::make_frame(0x080, {})),
            std::make_error_code(std::errc::operation_would_block));
  run_until(p.io, [&] { return completed == 20; });
  ASSERT_EQ(completed, 20);
  EXPECT_FALSE(p.a->try_write(can::make_frame(0x080, {})));
  for (std::uint32_t i = 0; i < 21; ++i) {
    can_frame cf;
    ASSERT_EQ(::recv(p.b, &cf, sizeof cf, MSG_DONTWAIT), static_cast<ssize_t>(sizeof cf));
    EXPECT_EQ(cf.can_id, i < 20 ? 0x200 + i : 0x080u);
  }
}

TEST(SeqpacketCanChannel, ConnectsToAHubByUnixPath) {
  const auto dir =
      std::filesystem::temp_directory_path() / ("contourd-can-" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  const std::string path = (dir / "bus.sock").string();
  const int hub = ::socket(AF_UNIX, SOCK_SEQPACKET, 0);
  ASSERT_GE(hub, 0);
  sockaddr_un addr{};
  addr.sun_family = AF_UNIX;
  std::strncpy(addr.sun_path, path.c_str(), sizeof addr.sun_path - 1);
  ASSERT_EQ(::bind(hub, reinterpret_cast<sockaddr*>(&addr), sizeof addr), 0);
  ASSERT_EQ(::listen(hub, 4), 0);

  boost::asio::io_context io;
  auto ch = can::open_can_channel(io, "unix:" + path);
  EXPECT_EQ(ch->name(), "unix:" + path);
  const int peer = ::accept(hub, nullptr, nullptr);
  ASSERT_GE(peer, 0);
  const can_frame cf = can::to_can_frame(can::make_frame(0x77F, {0x7F}));
  ASSERT_EQ(::send(peer, &cf, sizeof cf, 0), static_cast<ssize_t>(sizeof cf));
  bool done = false;
  ch->async_read([&](std::error_code ec, const can::TimedFrame& tf) {
    EXPECT_FALSE(ec);
    EXPECT_EQ(tf.frame, can::make_frame(0x77F, {0x7F}));
    done = true;
  });
  run_until(io, [&] { return done; });
  EXPECT_TRUE(done);
  ::close(peer);
  ::close(hub);
  std::filesystem::remove_all(dir);
}

TEST(SeqpacketCanChannel, ThrowsNamingThePathWhenNoHubListens) {
  boost::asio::io_context io;
  try {
    (void)can::open_can_channel(io, "unix:/nonexistent/contourd-bus.sock");
    FAIL() << "connected to nothing";
  } catch (const std::system_error& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/contourd-bus.sock"), std::string::npos);
  }
}

TEST(SeqpacketCanChannel, CloseAbortsAPendingRead) {
  Pair p;
  std::error_code got;
  bool done = false;
  p.a->async_read([&](std::error_code ec, const can::TimedFrame&) {
    got = ec;
    done = true;
  });
  p.a->close();
  run_until(p.io, [&] { return done; });
  ASSERT_TRUE(done);
  EXPECT_TRUE(got);
  EXPECT_FALSE(p.a->is_open());
}

TEST(CanFilters, PassOnlyTheMastersFramesFromConfiguredNodes) {
  const auto f = can::canopen_master_filters({1, 5}, {0x105, 0x106});  // + ATI replies
  ASSERT_EQ(f.size(), 16u);
  auto passes = [&](std::uint32_t id) {
    for (const auto& x : f) {
      if ((id & x.mask) == (x.id & x.mask)) return true;
    }
    return false;
  };
  EXPECT_TRUE(passes(0x585));
  EXPECT_TRUE(passes(0x185));
  EXPECT_TRUE(passes(0x701));
  EXPECT_TRUE(passes(0x081));
  EXPECT_TRUE(passes(0x105));
  EXPECT_FALSE(passes(0x100));
  EXPECT_FALSE(passes(0x586));
  EXPECT_FALSE(passes(0x605));  // our own SDO requests
  EXPECT_FALSE(passes(0x585 | CAN_RTR_FLAG));
  EXPECT_THROW(can::canopen_master_filters({0}), std::invalid_argument);
  EXPECT_THROW(can::canopen_master_filters({}, {0x800}), std::invalid_argument);
}

TEST(SocketCanChannel, OpensARawSocketWhereTheKernelHasCan) {
  boost::asio::io_context io;
  can::SocketCanConfig c;
  c.interface = "vcan0";
  try {
    auto ch = can::open_socketcan(io, c);
    EXPECT_EQ(ch->name(), "vcan0");
    EXPECT_TRUE(ch->is_open());
  } catch (const std::system_error& e) {
    if (e.code().value() == EAFNOSUPPORT) {
      GTEST_SKIP() << "no AF_CAN on this kernel: " << e.what();
    }
    if (e.code().value() == ENODEV) GTEST_SKIP() << "no vcan0 interface: " << e.what();
    FAIL() << e.what();
  }
}

TEST(SocketCanChannel, RefusesAnOverlongInterfaceName) {
  boost::asio::io_context io;
  can::SocketCanConfig c;
  c.interface = "an-interface-name-too-long";
  EXPECT_THROW(can::open_socketcan(io, c), std::invalid_argument);
}
