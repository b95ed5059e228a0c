// CompareContours through the socket on contours stored directly in the daemon's database
// (tracing them would only slow the test: the comparison reads stored points), and the
// clients on top of it: contourctl compare --json / --svg and the Python client's compare().

#include <cmath>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <numbers>

#include "contourd/daemon/store.hpp"
#include "harness.hpp"

namespace contourd::test {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

// A 60 x 40 mm rectangle centred on (10, 0) mm, sampled clockwise every 0.5 mm, with a bump of
// `bump_m` over 6 mm (raised cosine) on its top edge at x = 15 mm; then turned by theta about
// the table origin and shifted by (dx, dy).
std::vector<tracker::ContourPoint> part(double bump_m, double dx, double dy, double theta) {
  const double cx = 0.010, w = 0.060, h = 0.040;
  const tracker::Vec2 corners[4] = {
      {cx - w / 2, h / 2}, {cx + w / 2, h / 2}, {cx + w / 2, -h / 2}, {cx - w / 2, -h / 2}};
  std::vector<tracker::ContourPoint> out;
  for (int e = 0; e < 4; ++e) {
    const tracker::Vec2 a = corners[e], b = corners[(e + 1) % 4];
    const double len = (b - a).norm();
    const tracker::Vec2 dir = (b - a) * (1.0 / len);
    for (double s = 0.0; s < len - 1e-9; s += 0.0005) {
      tracker::Vec2 p = a + dir * s;
      if (e == 0 && std::abs(p.x - 0.015) < 0.003)
        p.y += bump_m * 0.5 * (1.0 + std::cos(2.0 * std::numbers::pi * (p.x - 0.015) / 0.006));
      tracker::ContourPoint cp;
      cp.seq = static_cast<std::uint32_t>(out.size());
      cp.p_m = p.rotated(theta) + tracker::Vec2{dx, dy};
      cp.p_raw_m = cp.p_m;
      out.push_back(cp);
    }
  }
  return out;
}

std::uint64_t store_contour(daemon::Store& store, const std::string& name,
                            const std::vector<tracker::ContourPoint>& pts, bool closed, int fault) {
  daemon::ContourMeta meta;
  meta.name = name;
  meta.backend = "sim";
  const auto id = store.create_contour(meta);
  store.append_points(id, pts);
  store.finish_contour(id, closed, closed && fault == 0, fault, fault ? "jam at 12 N" : "", 10.0);
  return static_cast<std::uint64_t>(id);
}

std::string run(const std::string& command, int& status) {
  std::string out;
  FILE* f = ::popen(command.c_str(), "r");
  if (f == nullptr) throw std::runtime_error("popen: " + command);
  char buf[4096];
  for (std::size_t n; (n = std::fread(buf, 1, sizeof buf, f)) > 0;) out.append(buf, n);
  status = ::pclose(f);
  return out;
}

class CompareTest : public DaemonTest {
 protected:
  void SetUp() override {
    dir_ = make_temp_dir("cmp");
    {
      daemon::Store store((dir_ / "contours.db").string());
      ref_ = store_contour(store, "ref", part(0.0, 0.0, 0.0, 0.0), true, 0);
      other_ = store_contour(store, "bumped", part(0.0005, 0.008, -0.005, 12.0 * kDeg), true, 0);
      open_ = store_contour(store, "open", part(0.0, 0.0, 0.0, 0.0), false, 0);
      faulted_ = store_contour(store, "faulted", part(0.0, 0.0, 0.0, 0.0), true,
                               static_cast<int>(tracker::FaultCode::kJam));
      // Locations as LocatePart stores them: one that found the true pose, one of another
      // reference, one refused.
      daemon::LocationRecord loc;
      loc.reference_id = static_cast<std::int64_t>(ref_);
      loc.done = loc.ok = true;
      loc.pose = {0.008, -0.005, 12.0 * kDeg};
      located_ = static_cast<std::uint64_t>(store.add_location(loc));
      loc.reference_id = static_cast<std::int64_t>(other_);
      foreign_ = static_cast<std::uint64_t>(store.add_location(loc));
      loc.reference_id = static_cast<std::int64_t>(ref_);
      loc.ok = false;
      loc.message = "not part 'ref': residual 1.8 mm at touch 4";
      refused_ = static_cast<std::uint64_t>(store.add_location(loc));
    }
    daemon_ = std::make_unique<Daemon>(dir_);
    client_ = std::make_unique<Client>(daemon_->socket_path());
  }
  v1::Response compare(std::uint64_t ref, std::uint64_t other, std::uint64_t location = 0,
                       double tol = 0.0) {
    v1::Request r;
    auto* m = r.mutable_compare_contours();
    m->set_reference_id(ref);
    m->set_other_id(other);
    m->set_location_id(location);
    m->set_tolerance_mm(tol);
    return client_->call(r, 30.0);
  }
  fs::path dir_;
  std::unique_ptr<Client> client_;
  std::uint64_t ref_ = 0, other_ = 0, open_ = 0, faulted_ = 0;
  std::uint64_t located_ = 0, foreign_ = 0, refused_ = 0;
};

TEST_F(CompareTest, FindsTheBumpOfTheMovedPartByRegistration) {
  const v1::Response r = compare(ref_, other_);
  ASSERT_TRUE(r.has_comparison()) << r.DebugString();
  const v1::Comparison& c = r.comparison();
  EXPECT_EQ(c.method(), "registration");
  EXPECT_EQ(c.tolerance_mm(), 0.1);
  EXPECT_NEAR(c.alignment().x_mm(), 8.0, 0.05);
  EXPECT_NEAR(c.alignment().y_mm(), -5.0, 0.05);
  EXPECT_NEAR(c.alignment().theta_deg(), 12.0, 0.05);
  ASSERT_EQ(c.features_size(), 1) << c.DebugString();
  const v1::Feature& f = c.features(0);
  EXPECT_EQ(f.kind(), v1::Feature::KIND_OUT);
  EXPECT_NEAR(f.x_mm(), 15.0, 1.0);
  EXPECT_NEAR(f.y_mm(), 20.0, 0.1);
  EXPECT_NEAR(f.height_mm(), 0.5, 0.05);
  EXPECT_NEAR(c.max_out_mm(), 0.5, 0.05);
  EXPECT_LT(c.max_in_mm(), 0.05);
  EXPECT_EQ(c.deviations_size(), static_cast<int>(part(0, 0, 0, 0).size()));
}

TEST_F(CompareTest, AlignsByTheLocationsPoseWhenOneIsGiven) {
  const v1::Response r = compare(ref_, other_, located_);
  ASSERT_TRUE(r.has_comparison()) << r.DebugString();
  const v1::Comparison& c = r.comparison();
  EXPECT_EQ(c.method(), "location");
  EXPECT_EQ(c.location_id(), located_);
  EXPECT_DOUBLE_EQ(c.alignment().x_mm(), 8.0);
  EXPECT_DOUBLE_EQ(c.alignment().y_mm(), -5.0);
  EXPECT_NEAR(c.alignment().theta_deg(), 12.0, 1e-9);
  ASSERT_EQ(c.features_size(), 1) << c.DebugString();
  EXPECT_EQ(c.features(0).kind(), v1::Feature::KIND_OUT);
  EXPECT_NEAR(c.features(0).x_mm(), 15.0, 1.0);
  EXPECT_NEAR(c.features(0).height_mm(), 0.5, 0.05);
}

TEST_F(CompareTest, RefusesOpenFaultedMissingContoursAndLocationsNamingTheField) {
  struct Case {
    std::uint64_t ref, other, location;
    double tol;
    v1::Error::Code code;
    std::string field, words;
  };
  const std::vector<Case> cases = {
      {open_, other_, 0, 0, v1::Error::INVALID_ARGUMENT, "compare_contours.reference_id",
       "contour " + std::to_string(open_) + " is not closed"},
      {ref_, faulted_, 0, 0, v1::Error::INVALID_ARGUMENT, "compare_contours.other_id",
       "contour " + std::to_string(faulted_) + " ended in a fault (jam"},
      {ref_, 999, 0, 0, v1::Error::NOT_FOUND, "compare_contours.other_id", "no contour 999"},
      {0, other_, 0, 0, v1::Error::INVALID_ARGUMENT, "compare_contours.reference_id", "not set"},
      {ref_, other_, 999, 0, v1::Error::NOT_FOUND, "compare_contours.location_id",
       "no location 999"},
      {ref_, other_, foreign_, 0, v1::Error::INVALID_ARGUMENT, "compare_contours.location_id",
       "is of contour " + std::to_string(other_) + ", not of contour " + std::to_string(ref_)},
      {ref_, other_, refused_, 0, v1::Error::INVALID_ARGUMENT, "compare_contours.location_id",
       "did not locate the part (not part 'ref'"},
      {ref_, other_, 0, -1, v1::Error::INVALID_ARGUMENT, "compare_contours.tolerance_mm",
       "must be positive"},
  };
  for (const Case& k : cases) {
    const v1::Response r = compare(k.ref, k.other, k.location, k.tol);
    ASSERT_TRUE(r.has_error()) << k.field << ": " << r.DebugString();
    EXPECT_EQ(r.error().code(), k.code) << r.error().message();
    EXPECT_EQ(r.error().field(), k.field) << r.error().message();
    EXPECT_NE(r.error().message().find(k.words), std::string::npos) << r.error().message();
  }
}

TEST_F(CompareTest, ContourctlJsonHasExactlyTheIssuesKeysAndTheSvgBothOutlines) {
  const std::string svg = (dir_ / "cmp.svg").string();
  int status = 0;
  const std::string out =
      run(std::string(CONTOURCTL_BIN) + " --connect unix:" + daemon_->socket_path() + " compare " +
              std::to_string(ref_) + " " + std::to_string(other_) +
              " --tolerance 0.2 --json --svg " + svg,
          status);
  ASSERT_EQ(status, 0) << out;
  const auto j = nlohmann::json::parse(out);
  std::vector<std::string> keys;
  for (const auto& [k, v] : j.items()) keys.push_back(k);
  std::sort(keys.begin(), keys.end());
  EXPECT_EQ(keys, (std::vector<std::string>{"features", "max_in_mm", "max_out_mm", "other_id",
                                            "reference_id", "rms_mm"}));
  EXPECT_EQ(j["reference_id"], ref_);
  EXPECT_EQ(j["other_id"], other_);
  ASSERT_EQ(j["features"].size(), 1u);
  std::vector<std::string> fkeys;
  for (const auto& [k, v] : j["features"][0].items()) fkeys.push_back(k);
  std::sort(fkeys.begin(), fkeys.end());
  EXPECT_EQ(fkeys,
            (std::vector<std::string>{"height_mm", "kind", "length_mm", "s_mm", "x_mm", "y_mm"}));
  EXPECT_EQ(j["features"][0]["kind"], "out");
  EXPECT_NEAR(j["features"][0]["height_mm"].get<double>(), 0.5, 0.05);
  std::ifstream in(svg);
  const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  EXPECT_NE(text.find("<polygon id=\"other\""), std::string::npos);
  EXPECT_NE(text.find("<g id=\"reference\""), std::string::npos);
  EXPECT_NE(text.find("stroke=\"#808080\""), std::string::npos);  // within the tolerance
  EXPECT_NE(text.find("<circle"), std::string::npos);             // the bump marked

  // A refusal: exit 1 with the daemon's message.
  const std::string bad =
      run(std::string(CONTOURCTL_BIN) + " --connect unix:" + daemon_->socket_path() + " compare " +
              std::to_string(ref_) + " " + std::to_string(open_) + " 2>&1",
          status);
  EXPECT_EQ(WEXITSTATUS(status), 1) << bad;
  EXPECT_NE(bad.find("not closed"), std::string::npos) << bad;
}

TEST_F(CompareTest, PythonClientCompareReturnsTheSameKeys) {
  int status = 0;
  const std::string script =
      "import json, sys; from contourd_client import Client; "
      "c = Client('unix:" +
      daemon_->socket_path() + "'); print(json.dumps(c.compare(" + std::to_string(ref_) + ", " +
      std::to_string(other_) + ")))";
  const std::string out = run(
      "PYTHONPATH=" + std::string(CONTOURD_PYTHON_DIR) + " /usr/bin/python3 -c \"" + script + "\"",
      status);
  ASSERT_EQ(status, 0) << out;
  const auto j = nlohmann::json::parse(out);
  EXPECT_EQ(j["reference_id"], ref_);
  ASSERT_EQ(j["features"].size(), 1u);
  EXPECT_EQ(j["features"][0]["kind"], "out");
  EXPECT_NEAR(j["features"][0]["x_mm"].get<double>(), 15.0, 1.0);
  EXPECT_NEAR(j["max_out_mm"].get<double>(), 0.5, 0.05);
}

}  // namespace
}  // namespace contourd::test
