// CANopen master pieces over a SOCK_SEQPACKET socketpair; the test plays the node with byte
// sequences written out from CiA 301 (SDO command specifiers, NMT, heartbeat, EMCY) and the
// canopensolutions.com traces quoted by christiansandberg/canopen test_sdo.py.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <future>
#include <mutex>
#include <thread>

#include "can_test_peer.hpp"
#include "contourd/drivers/can/can_channel.hpp"
#include "contourd/drivers/canopen/master.hpp"

namespace contourd::drivers::canopen {
namespace {

using testing::CanPeer;
using testing::poll_until;
using testing::RawFrame;
using testing::to_text;

struct Events : MasterListener {
  std::mutex m;
  std::vector<Emcy> emcys;
  std::vector<std::pair<std::uint8_t, double>> lost;
  std::vector<std::uint8_t> boots;
  std::vector<can::ErrorFrame> errors;
  std::atomic<int> syncs{0};
  void on_sync(SteadyTimePoint) noexcept override { ++syncs; }
  void on_emcy(const Emcy& e) override {
    std::lock_guard l(m);
    emcys.push_back(e);
  }
  void on_heartbeat_lost(std::uint8_t node, double s) override {
    std::lock_guard l(m);
    lost.emplace_back(node, s);
  }
  void on_boot_up(std::uint8_t node) override {
    std::lock_guard l(m);
    boots.push_back(node);
  }
  void on_error_frame(const can::ErrorFrame& e) override {
    std::lock_guard l(m);
    errors.push_back(e);
  }
};

class MasterTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const int fd = CanPeer::make_pair(peer);
    MasterConfig c;
    c.sdo_timeout_s = 0.05;
    c.sdo_retries = 1;
    c.sync_period_s = 0.001;
    master = std::make_unique<Master>(c, [fd](boost::asio::io_context& io) {
      return can::adopt_seqpacket(io, fd, "socketpair");
    });
    master->start(&events);
  }
  void TearDown() override { master->stop(); }

  /// Expects the next non-heartbeat frame from the master to be exactly `want`.
  void expect_frame(const RawFrame& want, double timeout_s = 1.0) {
    auto f = peer.recv_except({0x77F}, timeout_s);
    ASSERT_TRUE(f.has_value()) << "nothing received, expected " << to_text(want);
    EXPECT_EQ(*f, want) << "got " << to_text(*f) << ", expected " << to_text(want);
  }

  CanPeer peer;
  Events events;
  std::unique_ptr<Master> master;
};

TEST_F(MasterTest, ResetCommunicationIsAnsweredByABootUpThatWaitBootUpSees) {
  const auto since = master->boot_count(3);
  ASSERT_FALSE(master->nmt(NmtCommand::kResetCommunication, 3));
  expect_frame({0x000, {0x82, 0x03}});
  EXPECT_FALSE(master->wait_boot_up(3, since, 0.02));
  peer.send(0x703, {0x00});  // boot-up: heartbeat with state 0
  EXPECT_TRUE(master->wait_boot_up(3, since, 1.0));
  ASSERT_FALSE(master->nmt(NmtCommand::kStart, 3));
  expect_frame({0x000, {0x01, 0x03}});
  peer.send(0x703, {0x05});
  ASSERT_TRUE(poll_until([&] { return master->node_state(3) == NmtState::kOperational; }));
  std::lock_guard l(events.m);
  EXPECT_EQ(events.boots, std::vector<std::uint8_t>{3});
}

TEST_F(MasterTest, ExpeditedUploadReturnsTheFourDataBytes) {
  auto r = std::async(std::launch::async, [&] { return master->sdo_upload(3, 0x1000, 0x00); });
  expect_frame({0x603, {0x40, 0x00, 0x10, 0x00, 0x00, 0x00, 0x00, 0x00}});
  // 0x43: scs 2, e = 1, s = 1, n = 0 (4 bytes). Device type 0x00020192.
  peer.send(0x583, {0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00});
  const SdoResult res = r.get();
  ASSERT_TRUE(res.ok) << res.error;
  EXPECT_EQ(res.u32(), 0x00020192U);
  EXPECT_EQ(res.data.size(), 4U);
}

TEST_F(MasterTest, ExpeditedUploadOfOneByteSignExtends) {
  auto r = std::async(std::launch::async, [&] { return master->sdo_upload(3, 0x6061, 0x00); });
  expect_frame({0x603, {0x40, 0x61, 0x60, 0x00, 0x00, 0x00, 0x00, 0x00}});
  // 0x4F: e = 1, s = 1, n = 3 (1 byte). -1 as I8.
  peer.send(0x583, {0x4F, 0x61, 0x60, 0x00, 0xFF, 0x00, 0x00, 0x00});
  const SdoResult res = r.get();
  ASSERT_TRUE(res.ok) << res.error;
  EXPECT_EQ(res.data.size(), 1U);
  EXPECT_EQ(res.i32(), -1);
}

TEST_F(MasterTest, ExpeditedDownloadsUseTheCommandByteOfTheirSize) {
  auto a =
      std::async(std::launch::async, [&] { return master->sdo_download_u8(3, 0x1600, 0x00, 2); });
  expect_frame({0x603, {0x2F, 0x00, 0x16, 0x00, 0x02, 0x00, 0x00, 0x00}});
  peer.send(0x583, {0x60, 0x00, 0x16, 0x00, 0x00, 0x00, 0x00, 0x00});
  EXPECT_TRUE(a.get().ok);
  auto b = std::async(std::launch::async,
                      [&] { return master->sdo_download_u16(3, 0x1017, 0x00, 100); });
  expect_frame({0x603, {0x2B, 0x17, 0x10, 0x00, 0x64, 0x00, 0x00, 0x00}});
  peer.send(0x583, {0x60, 0x17, 0x10, 0x00, 0x00, 0x00, 0x00, 0x00});
  EXPECT_TRUE(b.get().ok);
  auto c = std::async(std::launch::async,
                      [&] { return master->sdo_download_u32(3, 0x1400, 0x01, 0x80000203); });
  expect_frame({0x603, {0x23, 0x00, 0x14, 0x01, 0x03, 0x02, 0x00, 0x80}});
  peer.send(0x583, {0x60, 0x00, 0x14, 0x01, 0x00, 0x00, 0x00, 0x00});
  EXPECT_TRUE(c.get().ok);
}

TEST_F(MasterTest, SegmentedUploadFollowsTheCanopensolutionsTrace) {
  // Device name 0x1008 of node 2: "Tiny Node - Mega Domains !" (26 bytes).
  auto r = std::async(std::launch::async, [&] { return master->sdo_upload(2, 0x1008, 0x00); });
  expect_frame({0x602, {0x40, 0x08, 0x10, 0x00, 0x00, 0x00, 0x00, 0x00}});
  peer.send(0x582, {0x41, 0x08, 0x10, 0x00, 0x1A, 0x00, 0x00, 0x00});
  expect_frame({0x602, {0x60, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00}});
  peer.send(0x582, {0x00, 0x54, 0x69, 0x6E, 0x79, 0x20, 0x4E, 0x6F});
  expect_frame({0x602, {0x70, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00}});
  peer.send(0x582, {0x10, 0x64, 0x65, 0x20, 0x2D, 0x20, 0x4D, 0x65});
  expect_frame({0x602, {0x60, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00}});
  peer.send(0x582, {0x00, 0x67, 0x61, 0x20, 0x44, 0x6F, 0x6D, 0x61});
  expect_frame({0x602, {0x70, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00}});
  peer.send(0x582, {0x15, 0x69, 0x6E, 0x73, 0x20, 0x21, 0x00, 0x00});
  const SdoResult res = r.get();
  ASSERT_TRUE(res.ok) << res.error;
  EXPECT_EQ(std::string(res.data.begin(), res.data.end()), "Tiny Node - Mega Domains !");
}

TEST_F(MasterTest, SegmentedDownloadSendsSevenByteSegmentsWithAlternatingToggle) {
  const std::string text = "A long string";  // 13 bytes: 7 + 6
  auto r = std::async(std::launch::async, [&] {
    return master->sdo_download(2, 0x2000, 0x00,
                                std::vector<std::uint8_t>(text.begin(), text.end()));
  });
  // 0x21: ccs 1, s = 1 (size in bytes 4..7), e = 0.
  expect_frame({0x602, {0x21, 0x00, 0x20, 0x00, 0x0D, 0x00, 0x00, 0x00}});
  peer.send(0x582, {0x60, 0x00, 0x20, 0x00, 0x00, 0x00, 0x00, 0x00});
  // Segment 1: t = 0, n = 0, c = 0.
  expect_frame({0x602, {0x00, 'A', ' ', 'l', 'o', 'n', 'g', ' '}});
  peer.send(0x582, {0x20, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00});
  // Segment 2: t = 1, n = 1 (one byte unused), c = 1 -> 0x13.
  expect_frame({0x602, {0x13, 's', 't', 'r', 'i', 'n', 'g', 0x00}});
  peer.send(0x582, {0x30, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00});
  const SdoResult res = r.get();
  EXPECT_TRUE(res.ok) << res.error;
}

TEST_F(MasterTest, AbortFromTheServerIsReportedWithItsMeaning) {
  auto r = std::async(std::launch::async, [&] { return master->sdo_upload(3, 0x1000, 0x05); });
  expect_frame({0x603, {0x40, 0x00, 0x10, 0x05, 0x00, 0x00, 0x00, 0x00}});
  // Abort 0x06090011: sub-index does not exist.
  peer.send(0x583, {0x80, 0x00, 0x10, 0x05, 0x11, 0x00, 0x09, 0x06});
  const SdoResult res = r.get();
  EXPECT_FALSE(res.ok);
  EXPECT_FALSE(res.timed_out);
  EXPECT_EQ(res.abort_code, 0x06090011U);
  EXPECT_NE(res.error.find("node 3: SDO upload 0x1000:05: abort 0x06090011"), std::string::npos)
      << res.error;
  EXPECT_NE(res.error.find("sub-index"), std::string::npos) << res.error;
  EXPECT_EQ(res.attempts, 1);
}

TEST_F(MasterTest, SilentServerTimesOutWithAnAbortAndOneRetry) {
  const auto t0 = std::chrono::steady_clock::now();
  auto r = std::async(std::launch::async, [&] { return master->sdo_upload(4, 0x6064, 0x00); });
  const RawFrame req{0x604, {0x40, 0x64, 0x60, 0x00, 0x00, 0x00, 0x00, 0x00}};
  // Abort 0x05040000 "SDO protocol timed out" after each silent attempt.
  const RawFrame abort{0x604, {0x80, 0x64, 0x60, 0x00, 0x00, 0x00, 0x04, 0x05}};
  expect_frame(req);
  expect_frame(abort);
  expect_frame(req);
  expect_frame(abort);
  const SdoResult res = r.get();
  const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_FALSE(res.ok);
  EXPECT_TRUE(res.timed_out);
  EXPECT_EQ(res.attempts, 2);
  EXPECT_GE(took, 0.1);
  EXPECT_NE(res.error.find("node 4: SDO upload 0x6064:00: no reply within 0.050 s (2 attempts)"),
            std::string::npos)
      << res.error;
}

TEST_F(MasterTest, LateReplyToAnotherObjectIsIgnored) {
  auto r = std::async(std::launch::async, [&] { return master->sdo_upload(3, 0x6064, 0x00); });
  expect_frame({0x603, {0x40, 0x64, 0x60, 0x00, 0x00, 0x00, 0x00, 0x00}});
  peer.send(0x583, {0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00});  // 0x1000: not ours
  peer.send(0x583, {0x43, 0x64, 0x60, 0x00, 0xE8, 0x03, 0x00, 0x00});  // 1000 counts
  const SdoResult res = r.get();
  ASSERT_TRUE(res.ok) << res.error;
  EXPECT_EQ(res.i32(), 1000);
}

TEST_F(MasterTest, SyncHoldsItsPeriodOnAbsoluteDeadlines) {
  const auto t_on = std::chrono::steady_clock::now();
  master->set_sync(true);
  std::vector<double> t;
  const auto end = std::chrono::steady_clock::now() + std::chrono::milliseconds(500);
  while (std::chrono::steady_clock::now() < end) {
    auto f = peer.recv(0.1);
    if (!f) continue;
    if (f->id == 0x080) {
      EXPECT_TRUE(f->data.empty()) << "SYNC without counter has DLC 0";
      t.push_back(std::chrono::duration<double>(f->t.time_since_epoch()).count());
    }
  }
  master->set_sync(false);
  const double on_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t_on).count();
  ASSERT_GT(t.size(), 100U);  // 500 nominal; a starved thread skips deadlines (checked below)
  std::vector<double> periods;
  for (std::size_t i = 1; i < t.size(); ++i) periods.push_back(t[i] - t[i - 1]);
  const double median = percentile(periods, 0.5);
  const double mean = (t.back() - t.front()) / static_cast<double>(t.size() - 1);
  EXPECT_NEAR(median, 0.001, 0.0002);
  const SyncStats s = master->sync_stats();
  // Absolute deadlines: every deadline of the grid was either served or counted as skipped,
  // so late wake-ups (a loaded machine) do not make the SYNC drift.
  EXPECT_NEAR(static_cast<double>(s.syncs + s.overruns), on_s / 0.001, 5.0);
  EXPECT_GE(s.syncs, t.size());
  EXPECT_NEAR(s.p50_s, 0.001, 0.0002);
  EXPECT_GE(events.syncs.load(), static_cast<int>(t.size()));
  std::printf(
      "[ figures ] SYNC over the socketpair: %zu periods, median %.1f us, mean %.1f us, "
      "p99 %.1f us, max %.1f us, jitter p99 %.1f us, late p50 %.1f us p99 %.1f us, overruns %llu\n",
      periods.size(), median * 1e6, mean * 1e6, percentile(periods, 0.99) * 1e6,
      *std::max_element(periods.begin(), periods.end()) * 1e6, s.jitter_p99_s * 1e6,
      s.late_p50_s * 1e6, s.late_p99_s * 1e6, static_cast<unsigned long long>(s.overruns));
}

TEST_F(MasterTest, HeartbeatProducerSendsOperationalEveryPeriod) {
  master->set_heartbeat_producer(true);
  std::vector<RawFrame> hb;
  const auto end = std::chrono::steady_clock::now() + std::chrono::milliseconds(450);
  while (std::chrono::steady_clock::now() < end) {
    auto f = peer.recv(0.1);
    if (f && f->id == 0x77F) hb.push_back(*f);
  }
  master->set_heartbeat_producer(false);
  ASSERT_GE(hb.size(), 4U);
  ASSERT_LE(hb.size(), 6U);
  for (const auto& f : hb) EXPECT_EQ(f.data, std::vector<std::uint8_t>{0x05});
  const double period = std::chrono::duration<double>(hb.back().t - hb.front().t).count() /
                        static_cast<double>(hb.size() - 1);
  EXPECT_NEAR(period, 0.100, 0.02);
  EXPECT_FALSE(peer.recv_id(0x77F, 0.25).has_value()) << "heartbeat still sent after stopping it";
}

TEST_F(MasterTest, HeartbeatConsumerReportsALostNodeOnceAfterItsTimeout) {
  master->watch_heartbeat(5, 0.08);
  auto t_last = std::chrono::steady_clock::now();
  for (int i = 0; i < 10; ++i) {
    peer.send(0x705, {0x05});
    t_last = std::chrono::steady_clock::now();
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  {
    std::lock_guard l(events.m);
    EXPECT_TRUE(events.lost.empty()) << "a node sending every 20 ms was called lost";
  }
  ASSERT_TRUE(poll_until([&] {
    std::lock_guard l(events.m);
    return !events.lost.empty();
  }));
  const double after =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t_last).count();
  EXPECT_GE(after, 0.07);
  EXPECT_LT(after, 0.3);
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  std::lock_guard l(events.m);
  ASSERT_EQ(events.lost.size(), 1U);
  EXPECT_EQ(events.lost[0].first, 5);
  EXPECT_GT(events.lost[0].second, 0.08);
}

TEST_F(MasterTest, EmcyIsDecodedWithCodeAndErrorRegister) {
  // 0x8611 following error, error register 0x21 (generic + device profile).
  peer.send(0x082, {0x11, 0x86, 0x21, 0x00, 0x00, 0x00, 0x00, 0x00});
  peer.send(0x082, {0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00});  // error reset
  ASSERT_TRUE(poll_until([&] {
    std::lock_guard l(events.m);
    return events.emcys.size() == 2;
  }));
  std::lock_guard l(events.m);
  EXPECT_EQ(events.emcys[0].node, 2);
  EXPECT_EQ(events.emcys[0].error_code, 0x8611);
  EXPECT_EQ(events.emcys[0].error_register, 0x21);
  EXPECT_TRUE(events.emcys[1].is_reset());
}

TEST_F(MasterTest, BusOffAndRestartedErrorFramesReachTheListener) {
  // linux/can/error.h: CAN_ERR_FLAG 0x20000000, CAN_ERR_BUSOFF 0x40, CAN_ERR_RESTARTED 0x100.
  peer.send(0x20000040, {0, 0, 0, 0, 0, 0, 0, 0});
  peer.send(0x20000100, {0, 0, 0, 0, 0, 0, 0, 0});
  ASSERT_TRUE(poll_until([&] {
    std::lock_guard l(events.m);
    return events.errors.size() == 2;
  }));
  std::lock_guard l(events.m);
  EXPECT_TRUE(events.errors[0].bus_off);
  EXPECT_TRUE(events.errors[1].restarted);
  EXPECT_EQ(master->error_frames(), 2U);
}

}  // namespace
}  // namespace contourd::drivers::canopen
