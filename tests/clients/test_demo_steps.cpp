// The demo's steps as a test, for every sample part: start contourd --sim with the part, trace
// it with contourctl, export CSV, SVG and DXF, score the exported points against the part's true
// outline (compensated and raw), replay, and compare the replay's time with the trace's.

#include <fmt/format.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "contourd/clients/export.hpp"
#include "contourd/part/contour_csv.hpp"
#include "contourd/part/part.hpp"
#include "daemon_fixture.hpp"
#include "xml_check.hpp"

namespace contourd::clients {
namespace {

using test_support::Daemon;
using test_support::RunResult;

class DemoSteps : public ::testing::TestWithParam<const char*> {
 protected:
  void SetUp() override {
    part_file_ = std::filesystem::path(CONTOURD_PARTS_DIR) / (std::string(GetParam()) + ".json");
    part_ = sim::load_part(part_file_);
    daemon_ = std::make_unique<Daemon>(std::vector<std::string>{"--object", part_file_.string()});
  }
  void TearDown() override {
    if (HasFailure()) std::cerr << "---- contourd log ----\n" << daemon_->log() << "----\n";
  }

  RunResult ctl(std::vector<std::string> args) {
    std::vector<std::string> argv{CONTOURCTL_BIN, "--connect", daemon_->address()};
    argv.insert(argv.end(), args.begin(), args.end());
    return test_support::run(argv, daemon_->dir(), {}, std::chrono::seconds(240));
  }

  // trace --wait --json of the part; fails the test unless it closed.
  nlohmann::json trace() {
    const RunResult t = ctl({"trace", "--name", GetParam(), "--wait", "--json"});
    EXPECT_EQ(t.exit_code, 0) << t.out << t.err;
    return t.exit_code == 0 ? nlohmann::json::parse(t.out) : nlohmann::json{};
  }

  std::filesystem::path part_file_;
  sim::Part part_;
  std::unique_ptr<Daemon> daemon_;
};

TEST_P(DemoSteps, TracesExportsAndScoresThePart) {
  const auto tr = trace();
  ASSERT_FALSE(tr.empty());
  const std::string id = std::to_string(tr.at("id").get<std::uint64_t>());
  const auto points = tr.at("points").get<std::size_t>();

  const auto csv = daemon_->dir() / "out.csv";
  const auto svg = daemon_->dir() / "out.svg";
  const auto dxf = daemon_->dir() / "out.dxf";
  for (const auto& f : {csv, svg, dxf}) {
    const RunResult e = ctl({"export", id, "-o", f.string()});
    ASSERT_EQ(e.exit_code, 0) << e.err;
  }
  const auto doc = test_support::parse_xml(test_support::read_file(svg));
  ASSERT_TRUE(doc.well_formed) << doc.error;
  EXPECT_EQ(test_support::polyline_points(*doc.by_id("contour")).size(), points);
  const DxfOutline outline = read_dxf_outline(dxf);
  EXPECT_TRUE(outline.closed);
  EXPECT_EQ(outline.vertices.size(), points);

  // The exported CSV, read by the simulator's reader, scored against the true outline.
  const auto compensated = sim::load_contour_csv(csv, "x_mm", "y_mm");
  const auto raw = sim::load_contour_csv(csv, "raw_x_mm", "raw_y_mm");
  ASSERT_EQ(compensated.size(), points);
  const sim::ContourScore sc = sim::score_contour(part_, compensated);
  const sim::ContourScore sr = sim::score_contour(part_, raw);
  const double true_mm = 1e3 * sim::perimeter(part_.outline_m);
  const std::string figures = fmt::format(
      "{}: {} points, perimeter {:.1f} mm (true {:.1f} mm); error vs true outline: compensated rms "
      "{:.3f} mm "
      "max {:.3f} mm, raw rms {:.3f} mm max {:.3f} mm; coverage {:.0f}%; trace {:.2f} s",
      GetParam(), points, tr.at("perimeter_mm").get<double>(), true_mm, 1e3 * sc.rms_m,
      1e3 * sc.max_m, 1e3 * sr.rms_m, 1e3 * sr.max_m, 100.0 * sc.coverage,
      tr.at("duration_s").get<double>());
  std::cout << figures << std::endl;
  RecordProperty("figures", figures);

  // The outline is found to well within a millimetre, all the way round.
  EXPECT_LT(sc.rms_m, 0.001) << figures;
  EXPECT_GT(sc.coverage, 0.9) << figures;
  EXPECT_TRUE(sc.closed) << figures;
  EXPECT_NEAR(tr.at("perimeter_mm").get<double>(), true_mm, 0.1 * true_mm) << figures;
}

TEST_P(DemoSteps, ReplaysTheTracedPart) {
  const auto tr = trace();
  ASSERT_FALSE(tr.empty());
  const std::string id = std::to_string(tr.at("id").get<std::uint64_t>());
  const RunResult r = ctl({"replay", id, "--wait", "--json"});
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  const auto replay = nlohmann::json::parse(r.out);
  const double trace_s = tr.at("duration_s").get<double>();
  const double replay_s = replay.at("duration_s").get<double>();
  const std::string figures =
      fmt::format("{}: trace {:.2f} s, replay {:.2f} s, ratio replay/trace {:.2f}", GetParam(),
                  trace_s, replay_s, replay_s / trace_s);
  std::cout << figures << std::endl;
  RecordProperty("figures", figures);
  EXPECT_EQ(replay.at("complete"), true);
  EXPECT_GT(replay_s, 0.0);
}

INSTANTIATE_TEST_SUITE_P(SampleParts, DemoSteps,
                         ::testing::Values("square-60", "l-bracket", "disc-40"),
                         [](const auto& info) {
                           std::string n = info.param;
                           for (auto& c : n) c = c == '-' ? '_' : c;
                           return n;
                         });

}  // namespace
}  // namespace contourd::clients
