// Roles, tokens and the request table (daemon/src/api/auth.cpp), without a daemon.
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <set>
#include <string>

#include "contourd/daemon/api/auth.hpp"
#include "contourd/daemon/api/session.hpp"
#include "contourd/daemon/config.hpp"

namespace {

namespace fs = std::filesystem;
namespace v1 = contour::v1;
using contourd::daemon::AuthConfig;
using contourd::daemon::ConfigError;
using contourd::daemon::ListenAddress;
using contourd::daemon::parse_listen_address;
using namespace contourd::daemon::api;
using B = v1::Request::BodyCase;

class TokenDir : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("contourd-auth-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  fs::path write(const std::string& name, const std::string& text, fs::perms mode) {
    const fs::path p = dir_ / name;
    std::ofstream(p) << text;
    fs::permissions(p, mode);
    return p;
  }
  static constexpr fs::perms kOwnerOnly = fs::perms::owner_read | fs::perms::owner_write;
  fs::path dir_;
};

TEST(AuthRoles, UnixPeersMapToRolesByUidAndGroups) {
  UnixRolePolicy policy;
  policy.daemon_uid = 990;
  policy.operator_gids = {980};  // "contourd"
  policy.viewer_gids = {970, 971};
  auto peer = [](uid_t uid, gid_t gid, std::vector<gid_t> groups = {}) {
    PeerCredentials p;
    p.uid = uid;
    p.gid = gid;
    p.groups = std::move(groups);
    return p;
  };
  EXPECT_EQ(unix_role(peer(0, 0), policy), Role::kOperator);       // root
  EXPECT_EQ(unix_role(peer(990, 990), policy), Role::kOperator);   // the daemon's own user
  EXPECT_EQ(unix_role(peer(1000, 980), policy), Role::kOperator);  // primary group contourd
  EXPECT_EQ(unix_role(peer(1000, 1000, {5, 980}), policy), Role::kOperator);  // supplementary
  EXPECT_EQ(unix_role(peer(1001, 971), policy), Role::kViewer);
  EXPECT_EQ(unix_role(peer(1001, 1001, {970}), policy), Role::kViewer);
  // Both: the higher role.
  EXPECT_EQ(unix_role(peer(1002, 970, {980}), policy), Role::kOperator);
  EXPECT_EQ(unix_role(peer(1003, 1003, {5, 6}), policy), Role::kNone);
  EXPECT_EQ(unix_role(peer(1003, 1003), UnixRolePolicy{990, {}, {}}), Role::kNone);
}

TEST(AuthRoles, EveryRequestHasARoleReadingIsForViewersMovingForOperators) {
  const std::set<std::string> anyone = {"authenticate", "estop"};
  const std::set<std::string> viewer = {"get_status",      "subscribe",         "unsubscribe",
                                        "list_contours",   "get_contour",       "get_config",
                                        "get_location",    "list_locations",    "compare_contours",
                                        "get_calibration", "list_calibrations", "release_control"};
  const auto* oneof = v1::Request::descriptor()->FindOneofByName("body");
  ASSERT_NE(oneof, nullptr);
  int operators = 0;
  for (int i = 0; i < oneof->field_count(); ++i) {
    const auto* f = oneof->field(i);
    const Role r = required_role(static_cast<B>(f->number()));
    if (anyone.count(f->name()) != 0)
      EXPECT_EQ(r, Role::kNone) << f->name();
    else if (viewer.count(f->name()) != 0)
      EXPECT_EQ(r, Role::kViewer) << f->name();
    else {
      EXPECT_EQ(r, Role::kOperator) << f->name();
      ++operators;
    }
  }
  EXPECT_GE(operators, 14);  // start_trace ... sim_remove_part
  EXPECT_EQ(required_role(B::kStartTrace), Role::kOperator);
  EXPECT_EQ(required_role(B::kDeleteContour), Role::kOperator);
  // A body number this build has no name for: the strictest.
  EXPECT_EQ(required_role(static_cast<B>(999)), Role::kOperator);
}

TEST(AuthTokens, CompareWholeTokensOnly) {
  EXPECT_TRUE(tokens_equal("abcdefghijklmnop", "abcdefghijklmnop"));
  EXPECT_FALSE(tokens_equal("abcdefghijklmnop", "abcdefghijklmnoq"));
  EXPECT_FALSE(tokens_equal("abcdefghijklmnop", "abcdefghijklmno"));
  EXPECT_FALSE(tokens_equal("abcdefghijklmnop", "abcdefghijklmnopq"));
  EXPECT_FALSE(tokens_equal("abcdefghijklmnop", ""));
  EXPECT_FALSE(tokens_equal("", ""));  // no token configured matches nothing
  EXPECT_FALSE(tokens_equal("abc", std::string("abc\0", 4)));
}

TEST(AuthTokens, FailuresWaitLongerEachTimeAndLockTheConnectionAtTheLimit) {
  EXPECT_EQ(failure_penalty(1).delay, kFailureDelay);
  EXPECT_FALSE(failure_penalty(1).locked);
  EXPECT_EQ(failure_penalty(3).delay, 3 * kFailureDelay);
  EXPECT_FALSE(failure_penalty(kMaxFailures - 1).locked);
  EXPECT_TRUE(failure_penalty(kMaxFailures).locked);
  EXPECT_EQ(failure_penalty(kMaxFailures + 10).delay, failure_penalty(kMaxFailures).delay);
}

TEST(AuthBudget, ManyConnectionsGuessingTogetherGetTheBudgetNotOneEachAndItRefills) {
  using namespace std::chrono_literals;
  // The budget is the daemon's, not a connection's: 40 connections taking turns in one
  // instant get the burst between them.
  const auto t0 = GuessBudget::Clock::time_point{} + 1h;
  GuessBudget b(10, 6.0, t0);
  int taken = 0;
  for (int round = 0; round < 5; ++round)
    for (int conn = 0; conn < 40; ++conn) taken += b.try_take(t0) ? 1 : 0;
  EXPECT_EQ(taken, 10);
  EXPECT_EQ(b.left(t0), 0U);
  EXPECT_DOUBLE_EQ(b.wait_s(t0), 10.0);  // 6 a minute: one back every 10 s
  // Over a minute of steady guessing the total is the burst plus the refill, whatever the
  // number of connections.
  for (int ms = 100; ms <= 60000; ms += 100)
    for (int conn = 0; conn < 40; ++conn)
      taken += b.try_take(t0 + std::chrono::milliseconds(ms)) ? 1 : 0;
  EXPECT_EQ(taken, 10 + 6);
  // A right token gives its guess back; the refill never exceeds the burst.
  const auto later = t0 + 1h;
  EXPECT_EQ(b.left(later), 10U);
  ASSERT_TRUE(b.try_take(later));
  b.give_back();
  EXPECT_EQ(b.left(later), 10U);
  b.give_back();
  EXPECT_EQ(b.left(later), 10U);
  // A clock read out of order gives nothing back.
  for (int i = 0; i < 10; ++i) ASSERT_TRUE(b.try_take(later));
  EXPECT_FALSE(b.try_take(t0));
  EXPECT_FALSE(b.try_take(later));
}

TEST(AuthBudget, RefusalsLogTheFirstThenOneAnIntervalCountingTheRest) {
  // The request handler's limiter for the spent budget's refusals (a burst of one).
  using namespace std::chrono_literals;
  const auto t0 = LogLimiter::Clock::time_point{} + 1h;
  LogLimiter log(kBudgetLogInterval_s, 1);
  std::uint64_t skipped = 99;
  EXPECT_TRUE(log.allow(skipped, t0));
  EXPECT_EQ(skipped, 0U);
  int logged = 0;
  for (int i = 1; i <= 200; ++i)  // 200 refusals over 20 s
    logged += log.allow(skipped, t0 + i * 100ms) ? 1 : 0;
  EXPECT_EQ(logged, 2);     // at 10 s and at 20 s
  EXPECT_EQ(skipped, 99U);  // the 99 between the 10 s line and the 20 s line
}

TEST(LogLimiter, LogsTheBurstThenOneAnIntervalCountingTheRest) {
  using namespace std::chrono_literals;
  const auto t0 = LogLimiter::Clock::time_point{} + 1h;
  LogLimiter log(1.0);
  std::uint64_t skipped = 0;
  int logged = 0;
  for (int i = 0; i < LogLimiter::kBurst + 3; ++i) logged += log.allow(skipped, t0) ? 1 : 0;
  EXPECT_EQ(logged, LogLimiter::kBurst);
  EXPECT_FALSE(log.allow(skipped, t0 + 999ms));
  ASSERT_TRUE(log.allow(skipped, t0 + 1s));
  EXPECT_EQ(skipped, 4U);  // the three over the burst and the one just before the second
}

TEST_F(TokenDir, ATokenFileOthersCanReadIsRefusedNamingPathAndMode) {
  const auto p = write("op.token", "0123456789abcdef0123\n",
                       kOwnerOnly | fs::perms::group_read | fs::perms::others_read);
  try {
    (void)read_token_file(p.string(), "operator_token_file");
    FAIL() << "accepted a mode-0644 token file";
  } catch (const ConfigError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("auth.operator_token_file " + p.string()), std::string::npos) << m;
    EXPECT_NE(m.find("mode 0644"), std::string::npos) << m;
    EXPECT_NE(m.find("chmod 600"), std::string::npos) << m;
  }
  fs::permissions(p, kOwnerOnly | fs::perms::group_write);
  EXPECT_THROW((void)read_token_file(p.string(), "operator_token_file"), ConfigError);
  fs::permissions(p, kOwnerOnly);
  EXPECT_EQ(read_token_file(p.string(), "operator_token_file"), "0123456789abcdef0123");
}

TEST_F(TokenDir, ShortMissingAndSharedTokensAreRefused) {
  const auto shorty = write("short.token", "  abc \n", kOwnerOnly);
  try {
    (void)read_token_file(shorty.string(), "viewer_token_file");
    FAIL();
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("has 3 characters, at least 16"), std::string::npos)
        << e.what();
  }
  EXPECT_THROW((void)read_token_file((dir_ / "none").string(), "viewer_token_file"), ConfigError);
  AuthConfig c;
  c.operator_token_file = write("a.token", "same-token-for-both-roles\n", kOwnerOnly).string();
  c.viewer_token_file = write("b.token", "same-token-for-both-roles", kOwnerOnly).string();
  EXPECT_THROW(Authenticator(c, {}), ConfigError);
}

TEST_F(TokenDir, TcpNeedsATokenAndTokensGrantTheirRoles) {
  AuthConfig c;
  const std::vector<ListenAddress> tcp = {parse_listen_address("tcp:127.0.0.1:7450")};
  try {
    Authenticator a(c, tcp);
    FAIL() << "TCP without a token file was accepted";
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("listen tcp:127.0.0.1:7450"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("auth.operator_token_file"), std::string::npos);
  }
  c.operator_token_file = write("op.token", "operator-token-0123456789\n", kOwnerOnly).string();
  c.viewer_token_file = write("view.token", "viewer-token-0123456789\n", kOwnerOnly).string();
  const Authenticator a(c, tcp);
  EXPECT_EQ(a.check_token("operator-token-0123456789"), Role::kOperator);
  EXPECT_EQ(a.check_token("viewer-token-0123456789"), Role::kViewer);
  EXPECT_EQ(a.check_token("viewer-token-012345678"), Role::kNone);
  EXPECT_EQ(a.check_token(""), Role::kNone);
}

TEST(AuthRefusal, UnauthenticatedTcpMayOnlyEstopAndAViewerOnlyRead) {
  const Authenticator a(AuthConfig{}, {});
  ConnectionAuth tcp;  // a TCP connection before Authenticate
  EXPECT_FALSE(a.refusal(tcp, B::kEstop, "EStop"));
  EXPECT_FALSE(a.refusal(tcp, B::kAuthenticate, "Authenticate"));
  auto e = a.refusal(tcp, B::kGetStatus, "GetStatus");
  ASSERT_TRUE(e);
  EXPECT_EQ(e->code(), v1::Error::UNAUTHENTICATED);
  EXPECT_NE(e->message().find("GetStatus needs the viewer role"), std::string::npos);
  ASSERT_TRUE(a.refusal(tcp, B::kStartTrace, "StartTrace"));
  EXPECT_EQ(a.refusal(tcp, B::kStartTrace, "StartTrace")->code(), v1::Error::UNAUTHENTICATED);

  ConnectionAuth viewer;
  viewer.role = Role::kViewer;
  EXPECT_FALSE(a.refusal(viewer, B::kListContours, "ListContours"));
  EXPECT_FALSE(a.refusal(viewer, B::kGetStatus, "GetStatus"));
  e = a.refusal(viewer, B::kStartTrace, "StartTrace");
  ASSERT_TRUE(e);
  EXPECT_EQ(e->code(), v1::Error::PERMISSION_DENIED);
  EXPECT_NE(e->message().find("StartTrace needs the operator role; this connection is a viewer"),
            std::string::npos)
      << e->message();
  EXPECT_FALSE(a.refusal(viewer, B::kEstop, "EStop"));

  ConnectionAuth op;
  op.role = Role::kOperator;
  EXPECT_FALSE(a.refusal(op, B::kStartTrace, "StartTrace"));
  EXPECT_FALSE(a.refusal(op, B::kDeleteContour, "DeleteContour"));
}

TEST(AuthRefusal, AUnixPeerWithoutARoleIsDeniedAndStatusCanBeOpened) {
  ConnectionAuth stranger;
  stranger.unix_socket = true;
  PeerCredentials p;
  p.uid = ::geteuid() + 12345;  // neither root nor the daemon's user
  p.gid = 65000;
  stranger.peer = p;
  const Authenticator strict(AuthConfig{}, {});
  auto e = strict.refusal(stranger, B::kGetStatus, "GetStatus");
  ASSERT_TRUE(e);
  EXPECT_EQ(e->code(), v1::Error::PERMISSION_DENIED);
  EXPECT_NE(e->message().find("uid " + std::to_string(p.uid) + " gid 65000"), std::string::npos)
      << e->message();
  EXPECT_FALSE(strict.refusal(stranger, B::kEstop, "EStop"));

  AuthConfig open;
  open.allow_unauthenticated_status = true;
  const Authenticator lenient(open, {});
  EXPECT_FALSE(lenient.refusal(stranger, B::kGetStatus, "GetStatus"));
  EXPECT_FALSE(lenient.refusal(stranger, B::kSubscribe, "Subscribe"));
  EXPECT_TRUE(lenient.refusal(stranger, B::kListContours, "ListContours"));
  ConnectionAuth tcp;
  EXPECT_FALSE(lenient.refusal(tcp, B::kGetStatus, "GetStatus"));
  EXPECT_EQ(lenient.refusal(tcp, B::kGetConfig, "GetConfig")->code(), v1::Error::UNAUTHENTICATED);

  // The same uid as the daemon: an operator.
  ConnectionAuth self;
  self.unix_socket = true;
  PeerCredentials me;
  me.uid = ::geteuid();
  me.gid = ::getegid();
  self.peer = me;
  EXPECT_EQ(strict.role_of(self), Role::kOperator);
  EXPECT_FALSE(strict.refusal(self, B::kStartTrace, "StartTrace"));
}

TEST(AuthConfigFile, SectionAndFlagsAreRead) {
  using contourd::daemon::CommandLine;
  const fs::path toml =
      fs::temp_directory_path() / ("auth-" + std::to_string(::getpid()) + ".toml");
  std::ofstream(toml) << "[auth]\noperator_token_file = \"/etc/contourd/op.token\"\n"
                         "unix_operator_groups = [\"lab\", \"cell\"]\n"
                         "unix_viewer_groups = [\"staff\"]\n"
                         "allow_unauthenticated_status = true\n"
                         "token_failure_burst = 3\n"
                         "token_failures_per_minute = 2\n";
  const std::string file = toml.string();
  const char* argv[] = {"contourd",
                        "--config",
                        file.c_str(),
                        "--viewer-token-file",
                        "/etc/contourd/view.token",
                        "--unix-viewer-groups",
                        "staff,guests",
                        "--allow-unauthenticated-status=false",
                        "--token-failures-per-minute",
                        "0.5"};
  CommandLine cmd;
  const auto c = contourd::daemon::parse_command_line(10, argv, cmd);
  fs::remove(toml);
  EXPECT_EQ(c.auth.operator_token_file, "/etc/contourd/op.token");
  EXPECT_EQ(c.auth.viewer_token_file, "/etc/contourd/view.token");
  EXPECT_EQ(c.auth.unix_operator_groups, (std::vector<std::string>{"lab", "cell"}));
  EXPECT_TRUE(c.auth.unix_operator_groups_set);
  EXPECT_EQ(c.auth.unix_viewer_groups, (std::vector<std::string>{"staff", "guests"}));
  EXPECT_FALSE(c.auth.allow_unauthenticated_status);
  EXPECT_EQ(c.auth.token_failure_burst, 3U);
  EXPECT_DOUBLE_EQ(c.auth.token_failures_per_minute, 0.5);  // the flag over the file
  EXPECT_NE(c.to_toml().find("operator_token_file = '/etc/contourd/op.token'"), std::string::npos)
      << c.to_toml();
  // Defaults: group contourd (which may not exist), status closed.
  const auto d = contourd::daemon::Config{};
  EXPECT_EQ(d.auth.unix_operator_groups, (std::vector<std::string>{"contourd"}));
  EXPECT_FALSE(d.auth.unix_operator_groups_set);
  EXPECT_FALSE(d.auth.allow_unauthenticated_status);
  EXPECT_EQ(d.auth.token_failure_burst, 10U);
  EXPECT_DOUBLE_EQ(d.auth.token_failures_per_minute, 6.0);
  const char* bad[] = {"contourd", "--token-failure-burst", "0"};
  EXPECT_THROW(contourd::daemon::parse_command_line(3, bad, cmd), ConfigError);
  AuthConfig unknown;
  unknown.unix_viewer_groups = {"no-such-group-contourd-test"};
  EXPECT_THROW(Authenticator(unknown, {}), ConfigError);
}

}  // namespace
