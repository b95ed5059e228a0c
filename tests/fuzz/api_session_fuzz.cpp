// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
// Fuzz target: bytes from a client connection, read by a real api::Session (its framing, its
// reader and writer) over a socketpair, with the daemon's RequestHandler behind it on a
// temporary store and a tracker link whose far end refuses every command (no tracker thread,
// no motion). The input's first byte picks the write chunking; the rest is the stream.
// Invariants: every server frame decodes and parses as ServerMessage; every request frame gets
// exactly one Response, in order, carrying its request_id (a frame that is not a Request gets
// MALFORMED_FRAME); a bad length prefix gets one error and ends the stream.

#include <spdlog/spdlog.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <boost/asio/co_spawn.hpp>
#include <boost/asio/detached.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/read.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <boost/asio/write.hpp>
#include <cstdlib>
#include <filesystem>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "contour/v1/framing.hpp"
#include "contourd/daemon/api/lease.hpp"
#include "contourd/daemon/api/request_handler.hpp"
#include "contourd/daemon/api/session.hpp"
#include "contourd/daemon/arm_models.hpp"
#include "contourd/daemon/device_health.hpp"
#include "contourd/daemon/notify.hpp"
#include "contourd/daemon/store.hpp"
#include "contourd/daemon/tracker_link.hpp"
#include "contourd/daemon/tracker_thread.hpp"
#include "contourd/tracker/arm_model.hpp"
#include "fuzz_target.hpp"
#include "scratch_dir.hpp"

namespace {

namespace asio = boost::asio;
namespace v1 = contour::v1;
namespace dr = contourd::drivers;
using namespace contourd::daemon;
using api::Socket;

/// A device that is always active and does nothing.
template <class Base>
class Idle : public Base {
 public:
  std::error_code configure() override { return {}; }
  std::error_code activate() override { return {}; }
  std::error_code deactivate() override { return {}; }
  std::error_code cleanup() override { return {}; }
  std::error_code reset() override { return {}; }
  dr::DeviceState state() const noexcept override { return dr::DeviceState::kActive; }
  std::string last_error() const override { return {}; }
};

class StillArm final : public Idle<dr::Arm> {
 public:
  std::size_t joint_count() const noexcept override { return 3; }
  bool read(dr::JointState& out) noexcept override {
    out = {};
    out.count = 3;
    out.ok = true;
    return true;
  }
  bool write(const dr::JointCommand&) noexcept override { return true; }
};

class QuietForce final : public Idle<dr::ForceSensor> {
 public:
  dr::ForceFault force_fault() const override { return dr::ForceFault::kNone; }
  bool read(dr::ForceReading& out) noexcept override {
    out = {};
    out.ok = true;
    return true;
  }
};

class ZeroClock final : public dr::Clock {
 public:
  Duration now() const noexcept override { return Duration::zero(); }
};

class StillBackend final : public dr::Backend {
 public:
  dr::Arm& arm() noexcept override { return arm_; }
  dr::ForceSensor& force_sensor() noexcept override { return force_; }
  const dr::Clock& clock() const noexcept override { return clock_; }
  std::string name() const override { return "fuzz"; }

 private:
  StillArm arm_;
  QuietForce force_;
  ZeroClock clock_;
};

std::string temp_dir() {
  std::string t = (contourd::fuzz::scratch_dir() / "contourd-fuzz-api-XXXXXX").string();
  if (::mkdtemp(t.data()) == nullptr) std::abort();
  return t;
}

/// The daemon's I/O side without its tracker thread; one per process (inputs share its store
/// and lease, as clients of one daemon do).
struct Rig {
  Rig()
      : dir(temp_dir()),
        store(dir + "/contours.db"),
        writer(store, ring, 256, 0.05),
        tracker(backend, kin,
                std::make_unique<contourd::tracker::Tracker>(kin, config.trace.params), ring,
                TrackerThread::Options{}),
        link(io, tracker.channel(), {}),
        health(io, backend, "", ""),
        handler(api::RequestHandler::Parts{config,
                                           models,
                                           {"fuzz", "", ""},
                                           link,
                                           tracker,
                                           store,
                                           writer,
                                           health,
                                           lease,
                                           sessions,
                                           notifier,
                                           [] { return false; },
                                           nullptr}) {
    link.start();
  }
  ~Rig() {
    writer.stop();
    std::error_code ec;
    std::filesystem::remove_all(dir, ec);
  }

  std::string dir;
  Config config;
  contourd::tracker::Kinematics kin{contourd::tracker::default_arm()};
  contourd::daemon::ArmModels models{contourd::tracker::default_arm()};
  asio::io_context io;
  StillBackend backend;
  Store store;
  contourd::rt::SpscRing<StoreRecord> ring{1024};
  StoreWriter writer;
  TrackerThread tracker;
  TrackerLink link;
  DeviceHealth health;
  api::Lease lease;
  api::Sessions sessions;
  Notifier notifier;
  api::RequestHandler handler;
  std::uint64_t next_session = 1;
};

Rig& rig() {
  static Rig* r = [] {
    spdlog::set_level(spdlog::level::off);
    return new Rig;  // never destroyed: its store outlives every input
  }();
  return *r;
}

/// What the server must answer: one Response per frame (request_id, or 0 for a frame that is
/// not a Request), plus one error if the stream loses sync.
struct Expected {
  std::vector<std::uint64_t> ids;  ///< answered in this order...
  std::multiset<std::uint64_t>
      estops;  ///< ... and these at any point: EStop goes ahead of the queue
  bool sync_error = false;
};

Expected expected_answers(const std::uint8_t* data, std::size_t size, std::size_t max_frame) {
  Expected e;
  contourd::wire::FrameDecoder d(max_frame);
  d.append(reinterpret_cast<const char*>(data), size);
  for (;;) {
    const auto r = d.next();
    if (r == contourd::wire::FrameDecoder::Result::kNeedMore) break;
    if (r != contourd::wire::FrameDecoder::Result::kFrame) {
      e.sync_error = true;
      break;
    }
    v1::Request req;
    const auto f = d.frame();
    const bool parsed = req.ParseFromArray(f.data(), static_cast<int>(f.size()));
    if (parsed && req.body_case() == v1::Request::kEstop)
      e.estops.insert(req.request_id());
    else
      e.ids.push_back(parsed ? req.request_id() : 0);
  }
  return e;
}

/// The fake tracker end: refuses each command as it arrives, until `done`.
asio::awaitable<void> refuse_commands(Rig& r, const bool& done) {
  while (!done) {
    TrackerCommand c;
    bool any = false;
    while (r.tracker.channel().take_command(c)) {
      CommandReply reply;
      reply.id = c.id;
      reply.ok = false;
      reply.message = "refused by the fuzz tracker end";
      r.tracker.channel().put_reply(std::move(reply));
      any = true;
    }
    if (any) r.tracker.channel().wake_io();
    co_await asio::post(r.io, asio::use_awaitable);
  }
}

asio::awaitable<void> write_client(Socket& s, const std::uint8_t* data, std::size_t size,
                                   std::size_t chunk) {
  try {
    for (std::size_t off = 0; off < size; off += chunk) {
      const std::size_t n = std::min(chunk, size - off);
      co_await asio::async_write(s, asio::buffer(data + off, n), asio::use_awaitable);
      co_await asio::post(s.get_executor(), asio::use_awaitable);  // let the session read it
    }
  } catch (const boost::system::system_error&) {
    // The session closed after a sync error: what it did not read is not its to answer.
  }
  boost::system::error_code ec;
  s.shutdown(Socket::shutdown_send, ec);
}

asio::awaitable<void> read_server(Socket& s, std::vector<v1::ServerMessage>& got, bool& eof) {
  contourd::wire::FrameDecoder d(64U << 20);
  std::vector<char> buf(65536);
  try {
    for (;;) {
      const std::size_t n = co_await s.async_read_some(asio::buffer(buf), asio::use_awaitable);
      d.append(buf.data(), n);
      for (;;) {
        const auto r = d.next();
        if (r == contourd::wire::FrameDecoder::Result::kNeedMore) break;
        CONTOURD_FUZZ_CHECK(r == contourd::wire::FrameDecoder::Result::kFrame);
        v1::ServerMessage m;
        const auto f = d.frame();
        CONTOURD_FUZZ_CHECK(m.ParseFromArray(f.data(), static_cast<int>(f.size())));
        got.push_back(std::move(m));
      }
    }
  } catch (const boost::system::system_error&) {
  }
  CONTOURD_FUZZ_CHECK(d.buffered() == 0);
  eof = true;
}

}  // namespace

CONTOURD_FUZZ_TARGET(api_session) {
  if (size == 0 || size > (1U << 16)) return 0;
  Rig& r = rig();
  const std::size_t max_frame = 4096;  // small, so that the too-large path is reached
  const std::size_t chunk = 1 + static_cast<std::size_t>(data[0] & 0x3F) * 7;
  const std::uint8_t* in = data + 1;
  const std::size_t n = size - 1;
  Expected want = expected_answers(in, n, max_frame);

  int fds[2];
  if (::socketpair(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0, fds) != 0) std::abort();
  const asio::generic::stream_protocol unix_stream(AF_UNIX, 0);
  Socket server_end(r.io, unix_stream, fds[0]);
  Socket client(r.io, unix_stream, fds[1]);

  bool finished = false, eof = false, done = false;
  std::vector<v1::ServerMessage> got;
  const std::uint64_t id = r.next_session++;
  auto session = std::make_shared<api::Session>(r.io, r.handler, std::move(server_end), id, "fuzz",
                                                max_frame, r.config.io, [&](api::Session& s) {
                                                  r.sessions.remove(s.id());
                                                  r.lease.release(s.id());
                                                  finished = true;
                                                  if (eof) r.io.stop();
                                                });
  // The peer is this process's own user: an operator, so every request reaches its handler.
  session->auth() = api::capture_peer(fds[0], true);
  r.sessions.add(session);
  session->start();
  asio::co_spawn(r.io, refuse_commands(r, done), asio::detached);
  asio::co_spawn(r.io, write_client(client, in, n, chunk), asio::detached);
  asio::co_spawn(
      r.io,
      [&]() -> asio::awaitable<void> {
        co_await read_server(client, got, eof);
        if (finished) r.io.stop();
      },
      asio::detached);
  r.io.restart();
  r.io.run();
  done = true;
  // Let the spawned coroutines see `done` and the closed sockets, then leave nothing queued.
  r.io.restart();
  r.io.poll();
  session.reset();
  CONTOURD_FUZZ_CHECK(finished && eof);

  std::vector<const v1::Response*> responses;
  for (const auto& m : got)
    if (m.has_response()) responses.push_back(&m.response());
  CONTOURD_FUZZ_CHECK(responses.size() ==
                      want.ids.size() + want.estops.size() + (want.sync_error ? 1 : 0));
  std::vector<const v1::Response*> in_order;
  std::size_t next = 0;
  for (const auto* resp : responses) {
    if (next < want.ids.size() && resp->request_id() == want.ids[next]) {
      in_order.push_back(resp);
      ++next;
    } else if (const auto it = want.estops.find(resp->request_id()); it != want.estops.end()) {
      want.estops.erase(it);
    } else {
      in_order.push_back(resp);
    }
  }
  CONTOURD_FUZZ_CHECK(want.estops.empty());
  CONTOURD_FUZZ_CHECK(in_order.size() == want.ids.size() + (want.sync_error ? 1 : 0));
  for (std::size_t i = 0; i < want.ids.size(); ++i)
    CONTOURD_FUZZ_CHECK(in_order[i]->request_id() == want.ids[i]);
  if (want.sync_error) {
    const v1::Response& last = *in_order.back();
    CONTOURD_FUZZ_CHECK(last.has_error());
    CONTOURD_FUZZ_CHECK(last.error().code() == v1::Error::FRAME_TOO_LARGE ||
                        last.error().code() == v1::Error::MALFORMED_FRAME);
  }
  auto& stats = contourd_fuzz_stats();
  stats.api_requests += in_order.size();
  for (const auto* resp : responses)
    if (!resp->has_error()) ++stats.api_answers_not_errors;
  return 0;
}
