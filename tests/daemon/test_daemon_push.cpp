// The built contourd's pushes and status fields for a live view: the points of the contour
// being recorded (Subscribe.points), who holds the lease (AcquireControl.client_name,
// Status.lease_holder) and a search trace's raster (Status.search_lines).
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <map>
#include <string>
#include <vector>

#include "harness.hpp"

using namespace contourd::test;

namespace {

constexpr const char* kDisc = CONTOURD_PARTS_DIR "/disc-40.json";

/// A trace from a start point left of the disc, or (`search`) a search of the table.
v1::Response start_trace(Client& c, const std::map<std::string, double>& params = {},
                         bool search = false) {
  v1::Request r;
  auto* st = r.mutable_start_trace();
  st->set_name("t");
  st->set_search(search);
  // Without a start point the daemon searches ([trace] search_without_start).
  if (!search) {
    st->set_start_x_mm(-45.0);
    st->set_start_y_mm(0.0);
  }
  for (const auto& [k, v] : params) (*st->mutable_params())[k] = v;
  return c.call(r);
}

v1::Response subscribe(Client& c, bool points) {
  v1::Request r;
  r.mutable_subscribe()->set_rate_hz(50);
  r.mutable_subscribe()->set_points(points);
  return c.call(r);
}

void abort_motion(Client& c) {
  v1::Request r;
  r.mutable_abort();
  const auto resp = c.call(r);
  ASSERT_TRUE(resp.has_ack()) << resp.DebugString();
}

/// Waits until the contour is no longer being recorded and the tracker is idle (or in fault).
v1::ContourInfo wait_trace_end(Client& c, std::uint64_t id, double timeout_s) {
  const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                           std::chrono::duration<double>(timeout_s));
  for (;;) {
    const auto info = contour_info(c, id);
    const auto s = c.status();
    if (!info.in_progress() &&
        (s.activity() == v1::ACTIVITY_IDLE || s.activity() == v1::ACTIVITY_FAULT))
      return info;
    if (Clock::now() > deadline)
      throw std::runtime_error("trace did not end in time: " + s.DebugString());
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
}

std::vector<v1::ContourPoint> all_points(Client& c, std::uint64_t id) {
  std::vector<v1::ContourPoint> out;
  for (;;) {
    v1::Request r;
    r.mutable_get_contour()->set_id(id);
    r.mutable_get_contour()->set_offset(static_cast<std::uint32_t>(out.size()));
    r.mutable_get_contour()->set_limit(5000);
    const auto resp = c.call(r);
    if (!resp.has_contour()) throw std::runtime_error(resp.DebugString());
    for (const auto& p : resp.contour().points()) out.push_back(p);
    if (!resp.contour().more()) return out;
  }
}

/// The PointsUpdates a subscriber was pushed, in the order they came.
struct Received {
  std::vector<v1::PointsUpdate> updates;
  /// Points of contour `id` received, in order (whatever their offsets say).
  [[nodiscard]] std::size_t count(std::uint64_t id) const {
    std::size_t n = 0;
    for (const auto& u : updates)
      if (u.contour_id() == id) n += static_cast<std::size_t>(u.points_size());
    return n;
  }
};

/// Takes the pushes `c` has received so far into `r`; then reads on until `n` points of
/// contour `id` came (or the guard passes: a daemon that stops pushing).
void collect(Client& c, Received& r, std::uint64_t id, std::size_t n) {
  auto take = [&] {
    for (auto& m : c.pushes())
      if (m.has_points()) r.updates.push_back(m.points());
    c.pushes().clear();
  };
  take();
  const auto deadline = Clock::now() + std::chrono::seconds(20);
  while (r.count(id) < n && Clock::now() < deadline) {
    auto m = c.recv(1.0 * timeout_scale());
    if (m && m->has_points()) r.updates.push_back(m->points());
  }
}

/// Every point of contour `id` exactly once and in order: the updates for it start at offset 0
/// and each follows on where the previous ended; together they are `stored` (what GetContour
/// gives). The points of other contours before them are ignored.
void expect_every_point_once(const Received& r, std::uint64_t id,
                             const std::vector<v1::ContourPoint>& stored, bool drift_corrected) {
  std::uint32_t next = 0;
  bool first = true;
  std::vector<v1::ContourPoint> got;
  for (const auto& u : r.updates) {
    if (u.contour_id() != id) {
      ASSERT_TRUE(first) << "an update of contour " << u.contour_id() << " among those of " << id;
      continue;
    }
    EXPECT_GT(u.points_size(), 0) << "an empty update";
    if (first) {
      EXPECT_EQ(u.offset(), 0U) << "the first update does not start at the first point";
    }
    first = false;
    ASSERT_EQ(u.offset(), next) << "a gap or a repeat: this update starts at " << u.offset()
                                << ", the previous ended before " << next;
    for (const auto& p : u.points()) got.push_back(p);
    next = u.offset() + static_cast<std::uint32_t>(u.points_size());
  }
  ASSERT_EQ(got.size(), stored.size());
  for (std::size_t i = 0; i < got.size(); ++i) {
    SCOPED_TRACE("point " + std::to_string(i));
    EXPECT_EQ(got[i].seq(), stored[i].seq());
    EXPECT_EQ(got[i].t_s(), stored[i].t_s());
    ASSERT_EQ(got[i].q_rad_size(), stored[i].q_rad_size());
    for (int j = 0; j < got[i].q_rad_size(); ++j) EXPECT_EQ(got[i].q_rad(j), stored[i].q_rad(j));
    if (drift_corrected) {
      // Pushed as recorded; the store took the measured drift out at the end: the forces
      // moved by that drift (a fraction of a newton), the points by the compliance it caused.
      EXPECT_NEAR(got[i].x_mm(), stored[i].x_mm(), 0.05);
      EXPECT_NEAR(got[i].y_mm(), stored[i].y_mm(), 0.05);
    } else {
      EXPECT_EQ(got[i].x_mm(), stored[i].x_mm());
      EXPECT_EQ(got[i].y_mm(), stored[i].y_mm());
      EXPECT_EQ(got[i].fx_n(), stored[i].fx_n());
      EXPECT_EQ(got[i].fy_n(), stored[i].fy_n());
    }
  }
}

bool has_drift(const v1::ContourInfo& info) {
  for (const double d : info.force_drift_n())
    if (d != 0.0) return true;
  return false;
}

class DaemonPush : public DaemonTest {
 protected:
  void start_on_disc(const std::string& tag) {
    Daemon::Options o;
    o.object = kDisc;
    daemon_ = std::make_unique<Daemon>(make_temp_dir(tag), o);
  }
};

}  // namespace

TEST_F(DaemonPush, PointsSubscribersGetEveryPointOnceInOrderFromTheFirstEvenWhenJoiningLate) {
  start_on_disc("points");
  Client ctl(daemon_->socket_path()), early(daemon_->socket_path()), late(daemon_->socket_path());
  Client plain(daemon_->socket_path());
  ASSERT_TRUE(ctl.acquire().has_control());
  ASSERT_TRUE(subscribe(early, true).has_subscribed());
  ASSERT_TRUE(subscribe(plain, false).has_subscribed());
  // Slow enough that the trace is still walking round the disc when the late one joins.
  const auto started = start_trace(ctl, {{"tangential_speed_m_s", 0.005}});
  ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
  const auto id = started.trace_started().contour_id();
  bool ok = false;
  const auto joined = wait_status(
      ctl, [](const v1::Status& s) { return s.points_stored() >= 30; }, 60.0, &ok);
  ASSERT_TRUE(ok) << joined.DebugString();
  ASSERT_TRUE(subscribe(late, true).has_subscribed());
  const auto after = ctl.status();
  std::printf("late subscriber joined at %lu stored points, phase %s\n",
              static_cast<unsigned long>(after.points_stored()), after.phase_name().c_str());
  // More points come after the late one joined; then the trace ends (its points all stored).
  const auto more = wait_status(
      ctl, [&](const v1::Status& s) { return s.points_stored() >= after.points_stored() + 10; },
      60.0, &ok);
  ASSERT_TRUE(ok) << more.DebugString();
  abort_motion(ctl);
  const auto info = wait_trace_end(ctl, id, 60.0);
  const auto stored = all_points(ctl, id);
  ASSERT_EQ(stored.size(), info.point_count());
  // At least the ten waited for after the late one joined (the abort may land on the tenth).
  ASSERT_GE(stored.size(), after.points_stored() + 10);

  Received got_early, got_late;
  collect(early, got_early, id, stored.size());
  collect(late, got_late, id, stored.size());
  expect_every_point_once(got_early, id, stored, has_drift(info));
  expect_every_point_once(got_late, id, stored, has_drift(info));
  // The late one's first update started at the first point, though 30 or more were stored.
  ASSERT_FALSE(got_late.updates.empty());
  EXPECT_EQ(got_late.updates.front().offset(), 0U);
  // A subscriber that did not ask for points got none, and its status pushes came.
  bool status_seen = false;
  for (int i = 0; i < 50 && !status_seen; ++i) {
    for (const auto& m : plain.pushes()) {
      EXPECT_FALSE(m.has_points());
      if (m.has_status_update()) status_seen = true;
    }
    plain.pushes().clear();
    if (auto m = plain.recv(0.2 * timeout_scale())) plain.pushes().push_back(std::move(*m));
  }
  EXPECT_TRUE(status_seen);

  // The next contour starts again at its first point, under its own id.
  const auto second = start_trace(ctl, {{"tangential_speed_m_s", 0.005}});
  ASSERT_TRUE(second.has_trace_started()) << second.DebugString();
  const auto id2 = second.trace_started().contour_id();
  ASSERT_NE(id2, id);
  const auto recording = wait_status(
      ctl, [&](const v1::Status& s) { return s.contour_id() == id2 && s.points_stored() >= 5; },
      60.0, &ok);
  ASSERT_TRUE(ok) << recording.DebugString();
  abort_motion(ctl);
  const auto info2 = wait_trace_end(ctl, id2, 60.0);
  const auto stored2 = all_points(ctl, id2);
  ASSERT_EQ(stored2.size(), info2.point_count());
  Received got2;
  collect(early, got2, id2, stored2.size());
  expect_every_point_once(got2, id2, stored2, has_drift(info2));
}

TEST_F(DaemonPush, AClientNameThatIsNotPrintableOrTooLongIsRefusedNamingTheField) {
  daemon_ = std::make_unique<Daemon>(make_temp_dir("name"));
  Client c(daemon_->socket_path());
  auto refused = [&](const std::string& name, const std::string& why) {
    v1::Request r;
    r.mutable_acquire_control()->set_client_name(name);
    const auto resp = c.call(r);
    ASSERT_TRUE(resp.has_error()) << resp.DebugString();
    EXPECT_EQ(resp.error().code(), v1::Error::INVALID_ARGUMENT);
    EXPECT_EQ(resp.error().field(), "acquire_control.client_name");
    EXPECT_NE(resp.error().message().find(why), std::string::npos) << resp.DebugString();
  };
  refused("web\tview", "control character at position 3");
  refused(std::string(65, 'w'), "65 bytes long, at most 64");
  EXPECT_FALSE(c.status().lease_held()) << "a refused AcquireControl took the lease";
  v1::Request r;
  r.mutable_acquire_control()->set_client_name(std::string(64, 'w'));
  const auto resp = c.call(r);
  ASSERT_TRUE(resp.has_control()) << resp.DebugString();
  EXPECT_TRUE(resp.control().holder());
}

TEST_F(DaemonPush, EveryClientSeesWhoHoldsTheLeaseUntilItIsFree) {
  daemon_ = std::make_unique<Daemon>(make_temp_dir("holder"));
  Client a(daemon_->socket_path()), b(daemon_->socket_path());
  auto s = b.status();
  EXPECT_EQ(s.lease_holder(), "");
  EXPECT_EQ(s.lease_holder_session_id(), 0U);
  const std::string role = a.status().role();
  ASSERT_FALSE(role.empty());

  v1::Request named;
  named.mutable_acquire_control()->set_client_name("contour-web 127.0.0.1:8080");
  const auto ra = a.call(named);
  ASSERT_TRUE(ra.has_control()) << ra.DebugString();
  s = b.status();
  EXPECT_EQ(s.lease_holder(), "contour-web 127.0.0.1:8080 (" + role + ")");
  EXPECT_EQ(s.lease_holder_session_id(), ra.control().session_id());
  EXPECT_EQ(a.status().lease_holder(), s.lease_holder());
  // Asking again without a name keeps it.
  ASSERT_TRUE(a.acquire().has_control());
  EXPECT_EQ(b.status().lease_holder(), "contour-web 127.0.0.1:8080 (" + role + ")");

  v1::Request release;
  release.mutable_release_control();
  ASSERT_TRUE(a.call(release).has_control());
  s = b.status();
  EXPECT_EQ(s.lease_holder(), "");
  EXPECT_EQ(s.lease_holder_session_id(), 0U);

  // Without a name: the connection, as the daemon's log names it, and its role.
  const auto rb = b.acquire();
  ASSERT_TRUE(rb.has_control()) << rb.DebugString();
  s = a.status();
  EXPECT_EQ(s.lease_holder().rfind("unix pid ", 0), 0U) << s.lease_holder();
  EXPECT_NE(s.lease_holder().find(" uid "), std::string::npos) << s.lease_holder();
  EXPECT_NE(s.lease_holder().find("(" + role + ")"), std::string::npos) << s.lease_holder();
  EXPECT_EQ(s.lease_holder_session_id(), rb.control().session_id());
  // Its connection ends while idle: the lease is free again.
  b.close();
  bool ok = false;
  s = wait_status(
      a, [](const v1::Status& s) { return !s.lease_held(); }, 10.0, &ok);
  ASSERT_TRUE(ok) << s.DebugString();
  EXPECT_EQ(s.lease_holder(), "");
  EXPECT_EQ(s.lease_holder_session_id(), 0U);
}

TEST_F(DaemonPush, ASearchTraceShowsItsRasterAndATraceWithoutSearchNone) {
  start_on_disc("raster");
  Client c(daemon_->socket_path());
  EXPECT_EQ(c.status().search_lines_size(), 0) << "no trace yet";
  ASSERT_TRUE(c.acquire().has_control());
  const auto searching = start_trace(c, {}, true);
  ASSERT_TRUE(searching.has_trace_started()) << searching.DebugString();
  auto s = c.status();
  // The default raster: +-145 mm of the table centre, lines 15 mm apart: 1 + 2 * 9 lines,
  // each across the whole width, tried from the centre out (0, +1, -1, +2, -2 ...).
  ASSERT_EQ(s.search_lines_size(), 19) << s.DebugString();
  const auto& l0 = s.search_lines(0);
  const double dx = l0.x1_mm() - l0.x0_mm(), dy = l0.y1_mm() - l0.y0_mm();
  const double len = std::hypot(dx, dy);
  EXPECT_NEAR(len, 290.0, 1e-9);
  // Line 0 passes through the table centre.
  EXPECT_NEAR(std::abs(l0.x0_mm() * dy - l0.y0_mm() * dx) / len, 0.0, 1e-9);
  for (int i = 1; i < s.search_lines_size(); ++i) {
    const auto& l = s.search_lines(i);
    EXPECT_NEAR(l.x1_mm() - l.x0_mm(), dx, 1e-9);  // parallel, as long
    EXPECT_NEAR(l.y1_mm() - l.y0_mm(), dy, 1e-9);
    // Offset sideways (left of the heading +, right -) by k spacings, k = (i + 1) / 2.
    const double side_mm = (dx * (l.y0_mm() - l0.y0_mm()) - dy * (l.x0_mm() - l0.x0_mm())) / len;
    const double expected = (i % 2 == 1 ? 1.0 : -1.0) * 15.0 * ((i + 1) / 2);
    EXPECT_NEAR(side_mm, expected, 1e-9) << "line " << i;
  }
  abort_motion(c);
  (void)wait_trace_end(c, searching.trace_started().contour_id(), 60.0);
  EXPECT_EQ(c.status().search_lines_size(), 19) << "the last trace's raster stays";

  const auto straight = start_trace(c);
  ASSERT_TRUE(straight.has_trace_started()) << straight.DebugString();
  EXPECT_EQ(c.status().search_lines_size(), 0);
  abort_motion(c);
  (void)wait_trace_end(c, straight.trace_started().contour_id(), 60.0);
}

TEST_F(DaemonPush, ASubscriberJoiningAfterALongContourGetsItAPageAPush) {
  start_on_disc("pages");
  Client ctl(daemon_->socket_path());
  ASSERT_TRUE(ctl.acquire().has_control());
  // Points 0.1 mm apart: more than two pages of the disc's 126 mm.
  const auto started = start_trace(ctl, {{"step_m", 0.0001}});
  ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
  const auto id = started.trace_started().contour_id();
  const auto info = wait_trace_end(ctl, id, 60.0);
  const auto stored = all_points(ctl, id);
  ASSERT_EQ(stored.size(), info.point_count());
  ASSERT_GT(stored.size(), 2U * 500U) << info.DebugString();

  Client late(daemon_->socket_path());
  ASSERT_TRUE(subscribe(late, true).has_subscribed());
  Received got;
  collect(late, got, id, stored.size());
  expect_every_point_once(got, id, stored, has_drift(info));
  ASSERT_GE(got.updates.size(), 3U);
  for (const auto& u : got.updates) EXPECT_LE(u.points_size(), 500);
  EXPECT_EQ(got.updates[1].offset(), 500U);
  EXPECT_EQ(got.updates[2].offset(), 1000U);
}

TEST_F(DaemonPush, APointsSubscriberThatDoesNotReadIsHeldBackAndLosesNoPoint) {
  const auto dir = make_temp_dir("slow");
  const auto config = dir / "io.toml";
  std::ofstream(config) << "[io]\nmax_queued_bytes = 65536\n";
  Daemon::Options o;
  o.object = kDisc;
  o.extra_args = {"--config", config.string()};
  daemon_ = std::make_unique<Daemon>(dir, o);
  Client ctl(daemon_->socket_path()), slow(daemon_->socket_path());
  ASSERT_TRUE(ctl.acquire().has_control());
  v1::Request sub;
  sub.mutable_subscribe()->set_rate_hz(200);
  sub.mutable_subscribe()->set_points(true);
  ASSERT_TRUE(slow.call(sub).has_subscribed());
  // Points 0.05 mm apart: some 5000, over half a megabyte, more than the socket and the 64 kB
  // queue hold.
  const auto started = start_trace(ctl, {{"step_m", 0.00005}});
  ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
  const auto id = started.trace_started().contour_id();
  const auto info = wait_trace_end(ctl, id, 60.0);
  const auto stored = all_points(ctl, id);
  ASSERT_EQ(stored.size(), info.point_count());

  // Only now does the slow one read: every point is there, once and in order.
  Received got;
  collect(slow, got, id, stored.size());
  expect_every_point_once(got, id, stored, has_drift(info));
  // The queue did fill: status pushes were dropped meanwhile (logged as the connection ends).
  slow.close();
  bool ok = false;
  const auto s = wait_status(
      ctl, [](const v1::Status& s) { return s.connected_clients() == 1; }, 10.0, &ok);
  ASSERT_TRUE(ok) << s.DebugString();
  EXPECT_NE(daemon_->log_text().find("status updates dropped (slow reader)"), std::string::npos);
}
