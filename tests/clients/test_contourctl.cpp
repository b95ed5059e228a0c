// contourctl against the real daemon (contourd --sim --sim-speed max on a temporary socket):
// every command's success and error paths, the --json formats, exit codes and exports.

#include <arpa/inet.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>

#include <csignal>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "contourd/clients/client.hpp"
#include "contourd/clients/export.hpp"
#include "contourd/daemon/store.hpp"
#include "daemon_fixture.hpp"
#include "xml_check.hpp"

namespace contourd::clients {
namespace {

namespace v1 = contour::v1;
using test_support::Daemon;
using test_support::RunResult;
using test_support::TempDir;
using ::testing::HasSubstr;
using ::testing::Not;

// Exit codes documented in clients/README.md.
constexpr int kOk = 0, kErrorReply = 1, kUsage = 2, kCannotConnect = 3, kFault = 4, kNotClosed = 5;

class Contourctl : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { shared_daemon = new Daemon(); }
  static void TearDownTestSuite() {
    delete shared_daemon;
    shared_daemon = nullptr;
  }
  void TearDown() override {
    if (HasFailure()) std::cerr << "---- contourd log ----\n" << shared_daemon->log() << "----\n";
  }

  // contourctl --connect <daemon> ARGS...
  static RunResult ctl(std::vector<std::string> args,
                       std::chrono::milliseconds timeout = std::chrono::seconds(180)) {
    std::vector<std::string> argv{CONTOURCTL_BIN, "--connect", shared_daemon->address()};
    argv.insert(argv.end(), args.begin(), args.end());
    return test_support::run(argv, shared_daemon->dir(), {}, timeout);
  }

  static nlohmann::json json_of(const RunResult& r) {
    try {
      return nlohmann::json::parse(r.out);
    } catch (const std::exception& e) {
      ADD_FAILURE() << "not JSON (" << e.what() << "): " << r.out << "\nstderr: " << r.err;
      return {};
    }
  }

  // Waits until the tracker is idle (a trace of an earlier test in this process may still run)
  // and clears a fault left behind.
  static void wait_idle() {
    for (int i = 0; i < 2000; ++i) {
      const auto st = json_of(ctl({"status", "--json"}));
      const std::string activity = st.value("activity", "");
      if (activity == "fault") (void)ctl({"reset"});
      if (activity == "idle") return;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    ADD_FAILURE() << "the tracker did not become idle";
  }

  // Traces the default part to closure; returns the --json result.
  static nlohmann::json trace_closed(const std::string& name) {
    wait_idle();
    const RunResult r = ctl({"trace", "--name", name, "--wait", "--json"});
    EXPECT_EQ(r.exit_code, kOk) << r.err;
    return json_of(r);
  }

  // One line on stderr (the error message), nothing on stdout.
  static void expect_one_error_line(const RunResult& r, const std::string& needle) {
    EXPECT_TRUE(r.out.empty()) << r.out;
    ASSERT_FALSE(r.err.empty());
    EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
    EXPECT_THAT(r.err, HasSubstr(needle));
  }

  static Daemon* shared_daemon;
};

Daemon* Contourctl::shared_daemon = nullptr;

// ---------------------------------------------------------------------------------------------
// No daemon / bad command lines

TEST(ContourctlAlone, ReportsADaemonThatIsNotRunningInOneLine) {
  const TempDir dir;
  const std::string addr = "unix:" + (dir.path() / "nobody.sock").string();
  const RunResult r = test_support::run({CONTOURCTL_BIN, "--connect", addr, "status"}, dir.path());
  EXPECT_EQ(r.exit_code, kCannotConnect);
  EXPECT_EQ(r.err, "contourctl: cannot connect to " + addr + ": No such file or directory\n");
  const RunResult t =
      test_support::run({CONTOURCTL_BIN, "--connect", "tcp:127.0.0.1:1", "list"}, dir.path());
  EXPECT_EQ(t.exit_code, kCannotConnect);
  EXPECT_THAT(t.err, HasSubstr("cannot connect to tcp:127.0.0.1:1: Connection refused"));
}

TEST(ContourctlAlone, EveryCommandSaysCannotConnectWhenTheDaemonIsDown) {
  const TempDir dir;
  const std::string addr = "unix:" + (dir.path() / "down.sock").string();
  for (const auto& args : std::vector<std::vector<std::string>>{{"status"},
                                                                {"status", "--json"},
                                                                {"watch"},
                                                                {"trace", "--wait"},
                                                                {"abort"},
                                                                {"estop"},
                                                                {"reset"},
                                                                {"home"},
                                                                {"list"},
                                                                {"show", "1"},
                                                                {"export", "1", "--format", "csv"},
                                                                {"delete", "1"},
                                                                {"replay", "1", "--wait"},
                                                                {"sim", "remove"}}) {
    std::vector<std::string> argv{CONTOURCTL_BIN, "--connect", addr};
    argv.insert(argv.end(), args.begin(), args.end());
    const RunResult r = test_support::run(argv, dir.path());
    EXPECT_EQ(r.exit_code, kCannotConnect) << args[0];
    EXPECT_EQ(r.err, "contourctl: cannot connect to " + addr + ": No such file or directory\n")
        << args[0];
    EXPECT_TRUE(r.out.empty()) << args[0] << ": " << r.out;
  }
}

TEST(ContourctlAlone, TakesTheAddressFromContourdAddr) {
  const TempDir dir;
  const std::string addr = "unix:" + (dir.path() / "from-env.sock").string();
  const RunResult r =
      test_support::run({CONTOURCTL_BIN, "status"}, dir.path(), {"CONTOURD_ADDR=" + addr});
  EXPECT_EQ(r.exit_code, kCannotConnect);
  EXPECT_THAT(r.err, HasSubstr(addr));
}

TEST(ContourctlAlone, RejectsBadCommandLinesWithUsageExitCode) {
  const TempDir dir;
  const std::vector<std::vector<std::string>> bad{
      {},
      {"frobnicate"},
      {"--connect", "http://x", "status"},
      {"status", "--colour"},
      {"show"},
      {"show", "12x"},
      {"export", "3", "--format", "pdf"},
      {"export", "3"},
      {"trace", "--mode", "sideways"},
      {"trace", "--start", "10"},
      {"trace", "--param", "step_m"},
      {"trace", "--heading", "north"},
      {"replay", "4", "--speed-scale", "fast"},
      {"sim"},
      {"sim", "shake"},
      {"sim", "place"},
      {"sim", "move", "1,2"},
      {"sim", "move", "1,2,3,4"},
      {"sim", "move", "1,2,nan"},
      {"sim", "remove", "now"},
      {"--token-file", (dir.path() / "missing-token").string(), "status"},
  };
  for (const auto& args : bad) {
    std::vector<std::string> argv{CONTOURCTL_BIN};
    argv.insert(argv.end(), args.begin(), args.end());
    const RunResult r =
        test_support::run(argv, dir.path(), {"CONTOURD_ADDR=unix:/nonexistent/api.sock"});
    std::string joined;
    for (const auto& a : args) joined += a + " ";
    EXPECT_EQ(r.exit_code, kUsage) << joined << "\n" << r.err;
    EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << joined << "\n" << r.err;
    EXPECT_THAT(r.err, HasSubstr("contourctl: ")) << joined;
  }
}

TEST(ContourctlAlone, PrintsHelpAndVersion) {
  const TempDir dir;
  const RunResult h = test_support::run({CONTOURCTL_BIN, "--help"}, dir.path());
  EXPECT_EQ(h.exit_code, kOk);
  for (const char* cmd : {"status", "watch", "trace", "abort", "estop", "reset", "home", "list",
                          "show", "export", "delete", "replay", "sim"}) {
    EXPECT_THAT(h.out, HasSubstr(std::string("  ") + cmd)) << cmd;
  }
  const RunResult v = test_support::run({CONTOURCTL_BIN, "--version"}, dir.path());
  EXPECT_EQ(v.exit_code, kOk);
  EXPECT_THAT(v.out, HasSubstr("contourctl "));
}

// ---------------------------------------------------------------------------------------------
// Status and watch

TEST_F(Contourctl, StatusJsonHasTheDocumentedFields) {
  const RunResult r = ctl({"status", "--json"});
  ASSERT_EQ(r.exit_code, kOk) << r.err;
  const auto j = json_of(r);
  for (const char* k : {"activity", "phase", "mode", "backend", "force_n", "tip_mm", "joint_q_rad",
                        "contour_id", "points", "path_length_mm", "distance_to_start_mm", "fault",
                        "loop", "uptime_s", "connected_clients", "lease_held", "tracker_time_s"}) {
    EXPECT_TRUE(j.contains(k)) << k << " missing in " << r.out;
  }
  EXPECT_EQ(j.at("backend"), "sim");
  EXPECT_GE(j.at("connected_clients").get<int>(), 1);
  EXPECT_FALSE(j.at("joint_q_rad").empty());
}

TEST_F(Contourctl, StatusNamesWhoHoldsTheLease) {
  {
    Client holder(parse_address(shared_daemon->address()));
    v1::Request acquire;
    acquire.mutable_acquire_control()->set_client_name("contour-web 127.0.0.1:8080");
    const auto control = holder.call(acquire).control();
    ASSERT_TRUE(control.holder());
    const RunResult t = ctl({"status"});
    ASSERT_EQ(t.exit_code, kOk) << t.err;
    EXPECT_THAT(t.out, HasSubstr("lease held (contour-web 127.0.0.1:8080 (operator), client " +
                                 std::to_string(control.session_id()) + ")"));
    const auto j = json_of(ctl({"status", "--json"}));
    EXPECT_EQ(j.at("lease_holder"), "contour-web 127.0.0.1:8080 (operator)");
    EXPECT_EQ(j.at("lease_holder_session_id").get<std::uint64_t>(), control.session_id());
  }
  // The holder's connection ended while idle: the lease is free.
  auto j = json_of(ctl({"status", "--json"}));
  for (int i = 0; i < 100 && j.at("lease_held").get<bool>(); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    j = json_of(ctl({"status", "--json"}));
  }
  EXPECT_FALSE(j.at("lease_held").get<bool>());
  EXPECT_EQ(j.at("lease_holder"), "");
  EXPECT_EQ(j.at("lease_holder_session_id").get<std::uint64_t>(), 0U);
}

TEST_F(Contourctl, StatusTextNamesPhaseForceAndLoop) {
  const RunResult r = ctl({"status"});
  ASSERT_EQ(r.exit_code, kOk) << r.err;
  EXPECT_THAT(r.out, HasSubstr("activity"));
  EXPECT_THAT(r.out, HasSubstr("phase"));
  EXPECT_THAT(r.out, HasSubstr("force"));
  EXPECT_THAT(r.out, HasSubstr("loop"));
  EXPECT_THAT(r.out, HasSubstr("backend sim"));
}

TEST_F(Contourctl, WatchPrintsOnePlainLinePerUpdateWhenNotOnATerminal) {
  const RunResult r = ctl({"watch", "--count", "3"}, std::chrono::seconds(30));
  ASSERT_EQ(r.exit_code, kOk) << r.err;
  std::size_t status_lines = 0;
  std::istringstream in(r.out);
  for (std::string line; std::getline(in, line);) {
    EXPECT_THAT(line, Not(HasSubstr("\x1b["))) << "terminal escape in piped output";
    if (line.find("phase=") != std::string::npos) ++status_lines;
  }
  EXPECT_EQ(status_lines, 3U) << r.out;
}

// ---------------------------------------------------------------------------------------------
// Trace, show, list, export, replay, delete

TEST_F(Contourctl, TraceWaitClosesAndPrintsTheStableJson) {
  const auto j = trace_closed("ctl-json");
  for (const char* k : {"id", "name", "mode", "closed", "complete", "points", "perimeter_mm",
                        "duration_s", "fault"}) {
    ASSERT_TRUE(j.contains(k)) << k << " missing in " << j.dump();
  }
  EXPECT_EQ(j.at("name"), "ctl-json");
  EXPECT_EQ(j.at("closed"), true);
  EXPECT_TRUE(j.at("fault").is_null());
  EXPECT_GT(j.at("points").get<int>(), 20);
  // square-60 (the default part): perimeter 240 mm, traced by the contact point.
  EXPECT_NEAR(j.at("perimeter_mm").get<double>(), 240.0, 30.0);
  EXPECT_GT(j.at("duration_s").get<double>(), 0.0);

  // show --json agrees, and adds the parameters.
  const std::string id = std::to_string(j.at("id").get<std::uint64_t>());
  const RunResult s = ctl({"show", id, "--json"});
  ASSERT_EQ(s.exit_code, kOk) << s.err;
  const auto sj = json_of(s);
  for (const char* k : {"id", "name", "mode", "closed", "complete", "points", "perimeter_mm",
                        "duration_s", "fault"}) {
    EXPECT_EQ(sj.at(k), j.at(k)) << k;
  }
  EXPECT_TRUE(sj.at("params").contains("step_m"));
  EXPECT_EQ(sj.at("calibration"), "none") << "traced with the nominal model";

  // list shows it, in text and JSON.
  const RunResult l = ctl({"list", "--json"});
  ASSERT_EQ(l.exit_code, kOk) << l.err;
  bool found = false;
  for (const auto& c : json_of(l)) found |= c.at("id") == j.at("id");
  EXPECT_TRUE(found) << l.out;
  const RunResult lt = ctl({"list"});
  ASSERT_EQ(lt.exit_code, kOk) << lt.err;
  EXPECT_THAT(lt.out, HasSubstr("ctl-json"));
  const RunResult st = ctl({"show", id});
  ASSERT_EQ(st.exit_code, kOk) << st.err;
  EXPECT_THAT(st.out, HasSubstr("ctl-json"));
  EXPECT_THAT(st.out, HasSubstr("closed       yes"));
}

TEST_F(Contourctl, TraceWithoutWaitPrintsTheNewIdAndTheTraceRuns) {
  const RunResult r =
      ctl({"trace", "--name", "ctl-nowait", "--mode", "stepwise", "--direction", "ccw"});
  ASSERT_EQ(r.exit_code, kOk) << r.err;
  ASSERT_FALSE(r.out.empty());
  EXPECT_EQ(r.out.find_first_not_of("0123456789\n"), std::string::npos) << r.out;
  const std::string id = r.out.substr(0, r.out.find('\n'));
  const RunResult s = ctl({"show", id, "--json"});
  ASSERT_EQ(s.exit_code, kOk) << s.err;
  EXPECT_EQ(json_of(s).at("name"), "ctl-nowait");
  EXPECT_EQ(json_of(s).at("mode"), "stepwise");
  EXPECT_EQ(json_of(s).at("direction"), "ccw");
}

TEST_F(Contourctl, ExportsEveryFormatWithOneEntryPerStoredPoint) {
  const auto j = trace_closed("ctl-export");
  const std::string id = std::to_string(j.at("id").get<std::uint64_t>());
  const std::size_t n = j.at("points").get<std::size_t>();
  ASSERT_GT(n, 20U);
  const auto dir = shared_daemon->dir();

  // CSV to stdout: header and one row per point, every row with every column.
  const RunResult csv = ctl({"export", id, "--format", "csv"});
  ASSERT_EQ(csv.exit_code, kOk) << csv.err;
  std::istringstream in(csv.out);
  std::string header;
  std::getline(in, header);
  EXPECT_EQ(header.rfind("seq,t_s,x_mm,y_mm,raw_x_mm,raw_y_mm,fx_n,fy_n,q1_rad", 0), 0U) << header;
  const auto columns = std::count(header.begin(), header.end(), ',') + 1;
  std::size_t rows = 0;
  for (std::string line; std::getline(in, line); ++rows) {
    EXPECT_EQ(std::count(line.begin(), line.end(), ',') + 1, columns) << line;
    EXPECT_EQ(line.substr(0, line.find(',')), std::to_string(rows));
  }
  EXPECT_EQ(rows, n);

  // JSON to a file.
  const auto json_path = dir / "c.json";
  const RunResult js = ctl({"export", id, "--format", "json", "-o", json_path.string()});
  ASSERT_EQ(js.exit_code, kOk) << js.err;
  const auto doc = nlohmann::json::parse(test_support::read_file(json_path));
  EXPECT_EQ(doc.at("id"), j.at("id"));
  EXPECT_EQ(doc.at("points").size(), n);
  EXPECT_EQ(doc.at("closed"), true);

  // SVG: well-formed, the polyline holds every point.
  const auto svg_path = dir / "c.svg";
  const RunResult sv = ctl({"export", id, "-o", svg_path.string()});  // format from the extension
  ASSERT_EQ(sv.exit_code, kOk) << sv.err;
  const auto xml = test_support::parse_xml(test_support::read_file(svg_path));
  ASSERT_TRUE(xml.well_formed) << xml.error;
  ASSERT_NE(xml.by_id("contour"), nullptr);
  EXPECT_EQ(test_support::polyline_points(*xml.by_id("contour")).size(), n);
  EXPECT_EQ(test_support::polyline_points(*xml.by_id("raw")).size(), n);

  // DXF: dxflib reads a closed polyline with one vertex per point.
  const auto dxf_path = dir / "c.dxf";
  const RunResult dx = ctl({"export", id, "--format", "dxf", "-o", dxf_path.string()});
  ASSERT_EQ(dx.exit_code, kOk) << dx.err;
  const DxfOutline outline = read_dxf_outline(dxf_path);
  EXPECT_TRUE(outline.closed);
  EXPECT_EQ(outline.vertices.size(), n);
}

TEST_F(Contourctl, ReplayWaitCompletesAndReportsItsDuration) {
  const auto t = trace_closed("ctl-replay");
  const std::string id = std::to_string(t.at("id").get<std::uint64_t>());
  const RunResult r =
      ctl({"replay", id, "--speed-scale", "0.5", "--offset-mm", "1", "--wait", "--json"});
  ASSERT_EQ(r.exit_code, kOk) << r.err;
  const auto j = json_of(r);
  for (const char* k : {"id", "name", "mode", "closed", "complete", "points", "perimeter_mm",
                        "duration_s", "fault"}) {
    EXPECT_TRUE(j.contains(k)) << k;
  }
  EXPECT_EQ(j.at("id"), t.at("id"));
  EXPECT_EQ(j.at("complete"), true);
  EXPECT_TRUE(j.at("fault").is_null());
  EXPECT_GT(j.at("duration_s").get<double>(), 0.0);
  EXPECT_DOUBLE_EQ(j.at("speed_scale").get<double>(), 0.5);
}

TEST_F(Contourctl, AContactReplayRecordsTheReferenceAsANewContourInHalfTheTraceTime) {
  const auto t = trace_closed("ctl-contact");
  const std::string id = std::to_string(t.at("id").get<std::uint64_t>());
  const RunResult r = ctl({"replay", id, "--mode", "contact", "--wait", "--json"});
  ASSERT_EQ(r.exit_code, kOk) << r.err;
  const auto j = json_of(r);
  ASSERT_TRUE(j.at("contour_id").is_number()) << j.dump();
  EXPECT_EQ(j.at("mode"), "contact");
  EXPECT_EQ(j.at("complete"), true);
  EXPECT_TRUE(j.at("fault").is_null());
  EXPECT_GT(j.at("points").get<int>(), 100);
  // The whole replay (rise, bias, approach, follow, retreat) against the whole trace.
  EXPECT_LE(j.at("duration_s").get<double>(), 0.5 * t.at("duration_s").get<double>());
  const std::string rec = std::to_string(j.at("contour_id").get<std::uint64_t>());
  const RunResult s = ctl({"show", rec, "--json"});
  ASSERT_EQ(s.exit_code, kOk) << s.err;
  const auto info = json_of(s);
  EXPECT_EQ(info.at("closed"), true) << info.dump();
  EXPECT_EQ(info.at("parent_id"), t.at("id"));
  EXPECT_TRUE(info.at("location_id").is_null());
  EXPECT_NEAR(info.at("perimeter_mm").get<double>(), t.at("perimeter_mm").get<double>(), 5.0);
}

TEST_F(Contourctl, ReplayRefusesJointsModeAtALocationAndAnUnknownLocation) {
  const auto t = trace_closed("ctl-replay-refused");
  const std::string id = std::to_string(t.at("id").get<std::uint64_t>());
  const RunResult a = ctl({"replay", id, "--mode", "joints", "--location", "3"});
  EXPECT_EQ(a.exit_code, kErrorReply);
  expect_one_error_line(a, "joints mode");
  const RunResult b = ctl({"replay", id, "--mode", "contact", "--location", "999"});
  EXPECT_EQ(b.exit_code, kErrorReply);
  expect_one_error_line(b, "no location 999");
  const RunResult c = ctl({"replay", id, "--mode", "sideways"});
  EXPECT_NE(c.exit_code, kOk);
  EXPECT_THAT(c.err, HasSubstr("joints, path or contact"));
}

TEST_F(Contourctl, DeleteRemovesTheContourAndASecondDeleteIsNotFound) {
  const auto t = trace_closed("ctl-delete");
  const std::string id = std::to_string(t.at("id").get<std::uint64_t>());
  const RunResult d = ctl({"delete", id});
  EXPECT_EQ(d.exit_code, kOk) << d.err;
  const RunResult s = ctl({"show", id});
  EXPECT_EQ(s.exit_code, kErrorReply);
  expect_one_error_line(s, "NOT_FOUND");
  const RunResult d2 = ctl({"delete", id});
  EXPECT_EQ(d2.exit_code, kErrorReply);
  expect_one_error_line(d2, "NOT_FOUND");
}

TEST_F(Contourctl, OpenContoursCannotBeReplayedNorExportedAsDxf) {
  wait_idle();
  // One approach line (a start point given: no search) of at most 1 mm: no contact.
  const RunResult t = ctl({"trace", "--start", "-120,0", "--param", "approach_max_distance_m=0.001",
                           "--wait", "--json"});
  ASSERT_EQ(t.exit_code, kFault) << t.err;
  const std::string id = std::to_string(json_of(t).at("id").get<std::uint64_t>());
  const RunResult r = ctl({"replay", id, "--wait"});
  EXPECT_EQ(r.exit_code, kErrorReply);
  expect_one_error_line(r, "INVALID_ARGUMENT");
  EXPECT_THAT(r.err, HasSubstr("not closed"));
  // No points: CSV is a header alone, DXF has no polyline to write.
  const RunResult csv = ctl({"export", id, "--format", "csv"});
  EXPECT_EQ(csv.exit_code, kOk) << csv.err;
  EXPECT_EQ(std::count(csv.out.begin(), csv.out.end(), '\n'), 1) << csv.out;
  const RunResult dxf = ctl({"export", id, "--format", "dxf"});
  EXPECT_EQ(dxf.exit_code, kErrorReply);
  expect_one_error_line(dxf, "needs at least 2");
  (void)ctl({"reset"});
}

TEST_F(Contourctl, ResetWithoutAFaultIsBusyAndAbortWhenIdleIsHarmless) {
  wait_idle();
  const RunResult r = ctl({"reset"});
  EXPECT_EQ(r.exit_code, kErrorReply);
  expect_one_error_line(r, "BUSY");
  const RunResult a = ctl({"abort"});
  EXPECT_EQ(a.exit_code, kOk) << a.err;
  EXPECT_FALSE(a.out.empty());
}

TEST_F(Contourctl, ExportToAnUnwritableFileFailsNamingIt) {
  const auto t = trace_closed("ctl-unwritable");
  const std::string id = std::to_string(t.at("id").get<std::uint64_t>());
  const std::string target = (shared_daemon->dir() / "no-such-dir" / "x.csv").string();
  const RunResult r = ctl({"export", id, "-o", target});
  EXPECT_EQ(r.exit_code, kErrorReply);
  expect_one_error_line(r, "cannot write " + target);
}

TEST_F(Contourctl, SimPlaceTracesTheNewPartAndMoveRemoveAndBadFilesAnswerInOneLine) {
  wait_idle();
  Client c(parse_address(shared_daemon->address()));
  v1::Request get_config;
  get_config.mutable_get_config();
  const std::string original = c.call(get_config).config().object();
  const std::string bracket =
      (std::filesystem::path(original).parent_path() / "l-bracket.json").string();
  // The shared daemon's other tests trace the part it started with: put it back whatever
  // happens here.
  struct PutBack {
    std::string file;
    ~PutBack() { (void)ctl({"sim", "place", file}); }
  } put_back{original};

  RunResult r = ctl({"sim", "place", bracket, "--json"});
  ASSERT_EQ(r.exit_code, kOk) << r.err;
  const auto placed = json_of(r);
  EXPECT_EQ(placed.at("name"), "l-bracket");
  EXPECT_EQ(placed.at("vertices"), 6);
  EXPECT_EQ(placed.at("height_mm"), 25.0);
  EXPECT_TRUE(placed.at("warnings").empty());
  const auto t = trace_closed("ctl-bracket");
  const std::string id = std::to_string(t.at("id").get<std::uint64_t>());
  EXPECT_EQ(json_of(ctl({"show", id, "--json"})).at("object"), "l-bracket");

  r = ctl({"sim", "move", "-2,1.5,-10"});
  EXPECT_EQ(r.exit_code, kOk) << r.err;
  EXPECT_EQ(r.out, "part turned -10 deg about its origin, then shifted by (-2, 1.5) mm\n");
  r = ctl({"sim", "remove"});
  EXPECT_EQ(r.exit_code, kOk) << r.err;
  EXPECT_EQ(r.out, "part taken off the table\n");

  r = ctl({"sim", "move", "2000,0,0"});
  EXPECT_EQ(r.exit_code, kErrorReply);
  expect_one_error_line(r, "error INVALID_ARGUMENT: sim_move_part.dx_mm must be within +-1000");
  const TempDir dir;
  const std::string bad = (dir.path() / "two.json").string();
  std::ofstream(bad) << R"({"units": "mm", "outline": [[0, 0], [10, 0]], "height_mm": 5})";
  r = ctl({"sim", "place", bad});
  EXPECT_EQ(r.exit_code, kErrorReply);
  expect_one_error_line(
      r, "error INVALID_ARGUMENT: " + bad + ": outline has 2 vertices, needs at least 3");
  r = ctl({"sim", "place", (dir.path() / "missing.json").string()});
  EXPECT_EQ(r.exit_code, kErrorReply);
  expect_one_error_line(r, "sim place: cannot read ");
}

TEST_F(Contourctl, TraceThatFindsNoPartExitsWithTheFaultCode) {
  wait_idle();
  // One approach line (a start point given: no search) of at most 1 mm: the probe never
  // touches the part.
  const RunResult r = ctl({"trace", "--name", "ctl-miss", "--start", "-120,0", "--param",
                           "approach_max_distance_m=0.001", "--wait", "--json"});
  EXPECT_EQ(r.exit_code, kFault) << r.out << r.err;
  const auto j = json_of(r);
  EXPECT_EQ(j.at("closed"), false);
  ASSERT_TRUE(j.at("fault").is_object()) << r.out;
  EXPECT_EQ(j.at("fault").at("code"), "APPROACH_FAILED");
  const RunResult reset = ctl({"reset"});
  EXPECT_EQ(reset.exit_code, kOk) << reset.err;
}

// ---------------------------------------------------------------------------------------------
// Daemon errors: one line, code and message, non-zero exit

// The records are put in the daemon's database directly (the procedure that makes them is
// tested on its own); contourctl reads them through the daemon.
TEST_F(Contourctl, CalibrationShowListUseAndClearPrintTheDocumentedJson) {
  wait_idle();
  std::int64_t ok_id = 0, refused_id = 0;
  {
    contourd::daemon::Store store((shared_daemon->dir() / "contours.db").string());
    contourd::daemon::CalibrationRecord r;
    r.created_unix_ms = 1700000000000;
    r.done = true;
    r.ok = true;
    r.message = "calibrated";
    r.artefact = "calibration-plate.json";
    r.backend = "sim";
    r.nominal_stiffness_nm_per_rad = {1000, 1000, 800, 500, 300};
    r.stiffness_nm_per_rad = {950, 1040, 810, 505, 300};
    r.stiffness_sigma = {10, 12, 14, 16, 0};
    r.zero_offset_rad = {0.001, -0.002, 0, 0, 0};
    r.origin_error_m = {{0, 0, 0}, {0.0001, -0.0002, 0}, {0, 0, 0}, {0, 0, 0}, {0, 0, 0}};
    r.tool_offset_error_m = {0.00003, -0.00004, 0};
    r.condition_number = 250;
    r.residual_before_m = 0.0003;
    r.residual_after_m = 0.00001;
    r.unidentifiable = {"stiffness_j5"};
    r.duration_s = 200;
    ok_id = store.create_calibration(r);
    r.ok = false;
    r.message = "the artefact does not match what was touched";
    refused_id = store.create_calibration(r);
  }
  const std::string ok = std::to_string(ok_id), refused = std::to_string(refused_id);

  const RunResult show = ctl({"calibration", "show", ok, "--json"});
  ASSERT_EQ(show.exit_code, kOk) << show.err;
  const auto j = json_of(show);
  const std::vector<std::string> issue_keys = {"id",
                                               "nominal_stiffness_n_m_per_rad",
                                               "stiffness_n_m_per_rad",
                                               "stiffness_sigma",
                                               "zero_offset_deg",
                                               "origin_error_mm",
                                               "tool_offset_error_mm",
                                               "condition_number",
                                               "residual_before_mm",
                                               "residual_after_mm",
                                               "unidentifiable",
                                               "duration_s"};
  // The issue's keys first, in its order (the top-level keys as printed).
  std::size_t at = 0;
  for (const auto& k : issue_keys) {
    const std::size_t found = show.out.find("\n  \"" + k + "\": ");
    ASSERT_NE(found, std::string::npos) << k << " missing in " << show.out;
    EXPECT_GT(found, at) << k << " out of order in " << show.out;
    at = found;
  }
  EXPECT_LT(at, show.out.find("\n  \"ok\": ")) << "the verdict follows the issue's keys";
  EXPECT_EQ(j.at("id"), ok_id);
  EXPECT_EQ(j.at("stiffness_n_m_per_rad").at(0), 950.0) << "per joint, base first";
  EXPECT_EQ(j.at("nominal_stiffness_n_m_per_rad").size(), 5U);
  EXPECT_NEAR(j.at("zero_offset_deg").at(1).get<double>(), -0.002 * 180.0 / M_PI, 1e-9);
  ASSERT_EQ(j.at("origin_error_mm").size(), 5U);
  EXPECT_NEAR(j.at("origin_error_mm").at(1).at(1).get<double>(), -0.2, 1e-9);
  EXPECT_NEAR(j.at("tool_offset_error_mm").at(0).get<double>(), 0.03, 1e-9);
  EXPECT_NEAR(j.at("residual_after_mm").get<double>(), 0.01, 1e-9);
  EXPECT_EQ(j.at("unidentifiable"), nlohmann::json::array({"stiffness_j5"}));
  EXPECT_EQ(j.at("ok"), true);
  EXPECT_EQ(j.at("active"), false);

  const RunResult list = ctl({"calibration", "list", "--json"});
  ASSERT_EQ(list.exit_code, kOk) << list.err;
  const auto lj = json_of(list);
  EXPECT_EQ(lj.at("active_id"), 0);
  ASSERT_GE(lj.at("calibrations").size(), 2U);
  EXPECT_EQ(lj.at("calibrations").at(0).at("id"), refused_id) << "newest first";
  EXPECT_EQ(lj.at("calibrations").at(0).at("ok"), false);
  const RunResult list_text = ctl({"calibration", "list"});
  ASSERT_EQ(list_text.exit_code, kOk) << list_text.err;
  EXPECT_THAT(list_text.out, HasSubstr("in use: the nominal model"));
  EXPECT_THAT(list_text.out, HasSubstr("refused"));

  const RunResult bad = ctl({"calibration", "use", refused});
  EXPECT_EQ(bad.exit_code, kErrorReply);
  expect_one_error_line(bad, "INVALID_ARGUMENT");
  EXPECT_THAT(bad.err, HasSubstr("does not match"));

  const RunResult use = ctl({"calibration", "use", ok, "--json"});
  ASSERT_EQ(use.exit_code, kOk) << use.err;
  EXPECT_EQ(json_of(use).at("active"), true);
  EXPECT_EQ(json_of(ctl({"status", "--json"})).at("calibration_id"), ok_id);
  EXPECT_EQ(json_of(ctl({"calibration", "list", "--json"})).at("active_id"), ok_id);
  const RunResult text = ctl({"calibration", "show", ok});
  ASSERT_EQ(text.exit_code, kOk) << text.err;
  EXPECT_THAT(text.out, HasSubstr("(active)"));
  EXPECT_THAT(text.out, HasSubstr("unidentifiable (kept nominal): stiffness_j5"));

  const RunResult cleared = ctl({"calibration", "clear"});
  ASSERT_EQ(cleared.exit_code, kOk) << cleared.err;
  EXPECT_THAT(cleared.out, HasSubstr("nominal model"));
  EXPECT_EQ(json_of(ctl({"status", "--json"})).at("calibration_id"), 0);
  const RunResult none = ctl({"calibration", "show", "999999"});
  EXPECT_EQ(none.exit_code, kErrorReply);
  expect_one_error_line(none, "NOT_FOUND");
}

TEST_F(Contourctl, CalibrateAndCalibrationRefuseBadCommandLines) {
  for (const auto& args : std::vector<std::vector<std::string>>{
           {"calibrate"},
           {"calibrate", "--artefact", "plate.json", "--only", "everything"},
           {"calibrate", "--artefact", "plate.json", "--param", "noequals"},
           {"calibration"},
           {"calibration", "bogus"},
           {"calibration", "show"},
           {"calibration", "show", "0"},
           {"calibration", "use", "x1"}}) {
    const RunResult r = ctl(args);
    EXPECT_EQ(r.exit_code, kUsage) << args.size() << ": " << r.err;
  }
  const RunResult missing = ctl({"calibrate", "--artefact", "/nonexistent/plate.json"});
  EXPECT_EQ(missing.exit_code, kErrorReply);
  EXPECT_THAT(missing.err, HasSubstr("/nonexistent/plate.json"));
}

TEST_F(Contourctl, MissingContoursAreNotFoundForEveryCommand) {
  for (const auto& args :
       std::vector<std::vector<std::string>>{{"show", "999999"},
                                             {"export", "999999", "--format", "csv"},
                                             {"delete", "999999"},
                                             {"replay", "999999"}}) {
    const RunResult r = ctl(args);
    EXPECT_EQ(r.exit_code, kErrorReply) << args[0] << ": " << r.err;
    expect_one_error_line(r, "NOT_FOUND");
  }
}

TEST_F(Contourctl, BadTraceParametersAreRefusedNamingTheParameter) {
  const RunResult unknown = ctl({"trace", "--param", "warp_factor=9", "--wait"});
  EXPECT_EQ(unknown.exit_code, kErrorReply);
  expect_one_error_line(unknown, "INVALID_ARGUMENT");
  EXPECT_THAT(unknown.err, HasSubstr("warp_factor"));
  const RunResult bad = ctl({"trace", "--param", "step_m=-0.001"});
  EXPECT_EQ(bad.exit_code, kErrorReply);
  expect_one_error_line(bad, "INVALID_ARGUMENT");
  EXPECT_THAT(bad.err, HasSubstr("step_m"));
}

TEST_F(Contourctl, ReplayWithASpeedScaleOutOfRangeIsRefused) {
  const auto t = trace_closed("ctl-badreplay");
  const std::string id = std::to_string(t.at("id").get<std::uint64_t>());
  const RunResult r = ctl({"replay", id, "--speed-scale", "5"});
  EXPECT_EQ(r.exit_code, kErrorReply);
  expect_one_error_line(r, "INVALID_ARGUMENT");
  EXPECT_THAT(r.err, HasSubstr("speed_scale"));
}

TEST_F(Contourctl, CommandsNeedingTheLeaseSayWhoHasIt) {
  Client holder(parse_address(shared_daemon->address()));
  v1::Request acquire;
  acquire.mutable_acquire_control();
  ASSERT_TRUE(holder.call(acquire).control().holder());
  for (const char* cmd : {"abort", "reset", "home"}) {
    const RunResult r = ctl({cmd});
    EXPECT_EQ(r.exit_code, kErrorReply) << cmd;
    expect_one_error_line(r, "LEASE_HELD");
  }
  const RunResult t = ctl({"trace", "--wait"});
  EXPECT_EQ(t.exit_code, kErrorReply);
  expect_one_error_line(t, "LEASE_HELD");
}

TEST_F(Contourctl, EstopFaultsTheCellFromAnyClientAndResetClearsIt) {
  Client holder(parse_address(shared_daemon->address()));  // someone else holds the lease
  v1::Request acquire;
  acquire.mutable_acquire_control();
  ASSERT_TRUE(holder.call(acquire).control().holder());
  const RunResult e = ctl({"estop"});
  ASSERT_EQ(e.exit_code, kOk) << e.err;
  auto st = json_of(ctl({"status", "--json"}));
  for (int i = 0; i < 100 && st.at("fault").is_null(); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    st = json_of(ctl({"status", "--json"}));
  }
  ASSERT_TRUE(st.at("fault").is_object()) << st.dump();
  EXPECT_EQ(st.at("fault").at("code"), "ESTOP");
  // reset needs the lease: give it back first.
  v1::Request release;
  release.mutable_release_control();
  (void)holder.call(release);
  const RunResult r = ctl({"reset"});
  ASSERT_EQ(r.exit_code, kOk) << r.err;
  st = json_of(ctl({"status", "--json"}));
  for (int i = 0; i < 100 && !st.at("fault").is_null(); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    st = json_of(ctl({"status", "--json"}));
  }
  EXPECT_TRUE(st.at("fault").is_null()) << st.dump();
}

TEST_F(Contourctl, HomeFromIdleIsAccepted) {
  const RunResult r = ctl({"home"});
  EXPECT_EQ(r.exit_code, kOk) << r.err;
  EXPECT_FALSE(r.out.empty());
  // Wait for homing to end so later tests find the tracker idle.
  for (int i = 0; i < 600; ++i) {
    const auto st = json_of(ctl({"status", "--json"}));
    if (st.value("activity", "") != "homing") break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
}

TEST(ContourctlTcp, ConnectsToADaemonOnLoopbackTcp) {
  // A free port: bind port 0, read it back, release it for the daemon.
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  ASSERT_GE(fd, 0);
  sockaddr_in sa{};
  sa.sin_family = AF_INET;
  sa.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ASSERT_EQ(::bind(fd, reinterpret_cast<sockaddr*>(&sa), sizeof sa), 0);
  socklen_t len = sizeof sa;
  ASSERT_EQ(::getsockname(fd, reinterpret_cast<sockaddr*>(&sa), &len), 0);
  const std::string tcp = "tcp:127.0.0.1:" + std::to_string(ntohs(sa.sin_port));
  ::close(fd);
  // TCP clients need a token; the daemon takes only a file others cannot read.
  const TempDir keys;
  const auto token = keys.path() / "operator.token";
  std::ofstream(token) << "contourctl-test-operator-token\n";
  std::filesystem::permissions(
      token, std::filesystem::perms::owner_read | std::filesystem::perms::owner_write);
  Daemon daemon({"--listen", tcp, "--operator-token-file", token.string()});
  const RunResult no_token =
      test_support::run({CONTOURCTL_BIN, "--connect", tcp, "status", "--json"}, daemon.dir());
  EXPECT_EQ(no_token.exit_code, 1) << no_token.err;
  EXPECT_THAT(no_token.err, HasSubstr("UNAUTHENTICATED"));
  const RunResult r = test_support::run(
      {CONTOURCTL_BIN, "--connect", tcp, "--token-file", token.string(), "status", "--json"},
      daemon.dir());
  ASSERT_EQ(r.exit_code, kOk) << r.err;
  EXPECT_EQ(nlohmann::json::parse(r.out).at("backend"), "sim");
  EXPECT_EQ(nlohmann::json::parse(r.out).at("role"), "operator");
}

TEST(ContourctlLost, WatchExitsWithConnectionLostWhenTheDaemonStops) {
  auto daemon = std::make_unique<Daemon>();
  const TempDir dir;
  const auto out = dir.path() / "watch.out";
  const auto err = dir.path() / "watch.err";
  const pid_t watcher =
      test_support::spawn({CONTOURCTL_BIN, "--connect", daemon->address(), "watch"}, out, err);
  // Let it print a few updates, then stop the daemon under it.
  for (int i = 0; i < 200 && test_support::read_file(out).find("phase=") == std::string::npos;
       ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(25));
  }
  ASSERT_THAT(test_support::read_file(out), HasSubstr("phase="));
  EXPECT_EQ(daemon->stop(), 0);
  const int code = test_support::wait_exit(watcher, std::chrono::seconds(20));
  EXPECT_EQ(code, 6) << test_support::read_file(err);
  const std::string e = test_support::read_file(err);
  EXPECT_EQ(std::count(e.begin(), e.end(), '\n'), 1) << e;
  EXPECT_THAT(e, HasSubstr("closed the connection"));
}

// ---------------------------------------------------------------------------------------------
// A daemon in real time (--sim-speed 1), so that a trace runs long enough to be aborted.

class ContourctlRealTime : public Contourctl {
 protected:
  static void SetUpTestSuite() { shared_daemon = new Daemon({}, "1"); }
};

TEST_F(ContourctlRealTime, AbortStopsATraceAndTraceWaitExitsNotClosed) {
  const auto out = shared_daemon->dir() / "wait.out";
  const auto err = shared_daemon->dir() / "wait.err";
  const pid_t waiter = test_support::spawn({CONTOURCTL_BIN, "--connect", shared_daemon->address(),
                                            "trace", "--name", "ctl-abort", "--wait", "--json"},
                                           out, err);
  // Wait until the trace runs, then abort it from a second contourctl.
  bool tracing = false;
  for (int i = 0; i < 400 && !tracing; ++i) {
    tracing = json_of(ctl({"status", "--json"})).value("activity", "") == "tracing";
    if (!tracing) std::this_thread::sleep_for(std::chrono::milliseconds(25));
  }
  ASSERT_TRUE(tracing);
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  // The waiting client holds the lease until its trace ends: another client's abort is refused,
  // and goes through when it takes the lease over.
  const RunResult refused = ctl({"abort"});
  EXPECT_NE(refused.exit_code, kOk) << refused.out;
  EXPECT_THAT(refused.err, HasSubstr("--take-control"));
  const RunResult a = ctl({"abort", "--take-control"});
  EXPECT_EQ(a.exit_code, kOk) << a.err;
  EXPECT_FALSE(a.out.empty());
  const int code = test_support::wait_exit(waiter, std::chrono::seconds(60));
  EXPECT_EQ(code, kNotClosed) << test_support::read_file(err);
  const auto j = nlohmann::json::parse(test_support::read_file(out));
  EXPECT_EQ(j.at("name"), "ctl-abort");
  EXPECT_EQ(j.at("closed"), false);
  // Progress went to stderr as plain lines (not a terminal): no escape sequences.
  EXPECT_THAT(test_support::read_file(err), Not(HasSubstr("\x1b[")));
}

}  // namespace
}  // namespace contourd::clients
