#include "contourd/daemon/api/auth.hpp"

#include <fcntl.h>
#include <fmt/format.h>
#include <grp.h>
#include <spdlog/spdlog.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <cstring>

#include "contourd/daemon/config.hpp"

namespace contourd::daemon::api {

namespace v1 = contour::v1;

const char* role_name(Role r) noexcept {
  switch (r) {
    case Role::kOperator:
      return "operator";
    case Role::kViewer:
      return "viewer";
    case Role::kNone:
      break;
  }
  return "";
}

Role required_role(v1::Request::BodyCase body) noexcept {
  using B = v1::Request::BodyCase;
  // No default: a request type added to api.proto fails to compile here until it is given a
  // role.
  switch (body) {
    case B::kEstop:
    case B::kAuthenticate:
      return Role::kNone;
    case B::kGetStatus:
    case B::kSubscribe:
    case B::kUnsubscribe:
    case B::kListContours:
    case B::kGetContour:
    case B::kGetConfig:
    case B::kGetLocation:
    case B::kListLocations:
    case B::kCompareContours:
    case B::kGetCalibration:
    case B::kListCalibrations:
    case B::kReleaseControl:
    case B::BODY_NOT_SET:  // answered UNKNOWN_REQUEST
      return Role::kViewer;
    case B::kStartTrace:
    case B::kAbort:
    case B::kResetFault:
    case B::kHome:
    case B::kAcquireControl:
    case B::kTakeControl:  // takes a held lease over: logged
    case B::kDeleteContour:
    case B::kStartReplay:
    case B::kLocatePart:
    case B::kCalibrate:
    case B::kUseCalibration:
    case B::kClearCalibration:
    // The simulated part stands for hands at the table: not for a viewer either.
    case B::kSimPlacePart:
    case B::kSimMovePart:
    case B::kSimRemovePart:
      return Role::kOperator;
  }
  return Role::kOperator;  // a body number this build does not know: the strictest
}

Role unix_role(const PeerCredentials& peer, const UnixRolePolicy& policy) noexcept {
  if (peer.uid == 0 || peer.uid == policy.daemon_uid) return Role::kOperator;
  const auto member = [&](const std::vector<gid_t>& gids) {
    for (const gid_t g : gids) {
      if (peer.gid == g) return true;
      if (std::find(peer.groups.begin(), peer.groups.end(), g) != peer.groups.end()) return true;
    }
    return false;
  };
  if (member(policy.operator_gids)) return Role::kOperator;
  if (member(policy.viewer_gids)) return Role::kViewer;
  return Role::kNone;
}

ConnectionAuth capture_peer(int fd, bool unix_socket) {
  ConnectionAuth a;
  a.unix_socket = unix_socket;
  if (!unix_socket) return a;
  ucred cred{};
  socklen_t len = sizeof cred;
  if (::getsockopt(fd, SOL_SOCKET, SO_PEERCRED, &cred, &len) != 0) return a;
  PeerCredentials p;
  p.pid = cred.pid;
  p.uid = cred.uid;
  p.gid = cred.gid;
  std::array<gid_t, 256> groups{};
  socklen_t glen = sizeof groups;
  if (::getsockopt(fd, SOL_SOCKET, SO_PEERGROUPS, groups.data(), &glen) == 0)
    p.groups.assign(groups.begin(), groups.begin() + glen / sizeof(gid_t));
  a.peer = std::move(p);
  return a;
}

bool tokens_equal(std::string_view expected, std::string_view given) noexcept {
  // Every byte of `expected` is compared whatever `given` holds; no early exit.
  volatile unsigned char diff = expected.size() == given.size() ? 0 : 1;
  for (std::size_t i = 0; i < expected.size(); ++i) {
    const unsigned char g =
        i < given.size() ? static_cast<unsigned char>(given[i]) : static_cast<unsigned char>(0);
    diff = static_cast<unsigned char>(diff | (static_cast<unsigned char>(expected[i]) ^ g));
  }
  return diff == 0 && !expected.empty();
}

FailurePenalty failure_penalty(std::uint32_t failures) noexcept {
  FailurePenalty p;
  p.delay = kFailureDelay * static_cast<int>(std::min(failures, kMaxFailures));
  p.locked = failures >= kMaxFailures;
  return p;
}

namespace {

GuessBudget::Clock::duration guess_interval(double per_minute) noexcept {
  return std::chrono::duration_cast<GuessBudget::Clock::duration>(
      std::chrono::duration<double>(60.0 / per_minute));
}

}  // namespace

// Kept as the time at which the budget is full again (`full_at_`), each guess pushing it one
// interval on: whole durations, so no refill is lost to rounding.
GuessBudget::GuessBudget(std::uint32_t burst, double per_minute, Clock::time_point now) noexcept
    : burst_(burst),
      per_minute_(per_minute),
      interval_(guess_interval(per_minute)),
      full_at_(now) {}

GuessBudget::Clock::duration GuessBudget::spent(Clock::time_point now) const noexcept {
  return full_at_ > now ? full_at_ - now : Clock::duration::zero();
}

bool GuessBudget::try_take(Clock::time_point now) noexcept {
  const Clock::duration after = spent(now) + interval_;
  if (after > interval_ * static_cast<Clock::rep>(burst_)) return false;
  full_at_ = now + after;
  return true;
}

void GuessBudget::give_back() noexcept { full_at_ -= interval_; }

std::uint32_t GuessBudget::left(Clock::time_point now) const noexcept {
  const Clock::duration room = interval_ * static_cast<Clock::rep>(burst_) - spent(now);
  return static_cast<std::uint32_t>(room / interval_);
}

double GuessBudget::wait_s(Clock::time_point now) const noexcept {
  const Clock::duration over = spent(now) + interval_ - interval_ * static_cast<Clock::rep>(burst_);
  return over > Clock::duration::zero() ? std::chrono::duration<double>(over).count() : 0.0;
}

std::string read_token_file(const std::string& path, const std::string& key) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NOFOLLOW);
  if (fd < 0)
    throw ConfigError(fmt::format("auth.{} {}: cannot open: {}", key, path, std::strerror(errno)));
  struct stat st {};
  if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
    ::close(fd);
    throw ConfigError(fmt::format("auth.{} {}: not a regular file", key, path));
  }
  const auto mode = static_cast<unsigned>(st.st_mode & 07777);
  if ((mode & 077) != 0) {
    ::close(fd);
    throw ConfigError(
        fmt::format("auth.{} {}: mode {:04o} lets group or others read or change the token; "
                    "chmod 600 {} (owned by the daemon's user)",
                    key, path, mode, path));
  }
  std::string text;
  std::array<char, 4096> buf{};
  for (;;) {
    const ssize_t n = ::read(fd, buf.data(), buf.size());
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    text.append(buf.data(), static_cast<std::size_t>(n));
    if (text.size() > 65536) break;
  }
  ::close(fd);
  const auto nl = text.find('\n');
  if (nl != std::string::npos) text.resize(nl);
  const auto ws = " \t\r";
  const auto b = text.find_first_not_of(ws);
  const auto e = text.find_last_not_of(ws);
  text = b == std::string::npos ? std::string() : text.substr(b, e - b + 1);
  if (text.size() < kMinTokenChars)
    throw ConfigError(fmt::format(
        "auth.{} {}: the token (first line) has {} characters, at least {} are needed; make "
        "one with: head -c 32 /dev/urandom | base64 > {}",
        key, path, text.size(), kMinTokenChars, path));
  return text;
}

namespace {

std::vector<gid_t> resolve_groups(const std::vector<std::string>& names, const std::string& key,
                                  bool required) {
  std::vector<gid_t> out;
  for (const auto& name : names) {
    group g{};
    group* found = nullptr;
    std::vector<char> buf(16384);
    const int rc = ::getgrnam_r(name.c_str(), &g, buf.data(), buf.size(), &found);
    if (rc == 0 && found != nullptr) {
      out.push_back(found->gr_gid);
    } else if (required) {
      throw ConfigError(fmt::format(
          "auth.{}: there is no group '{}' on this system (getent group {}); create it or "
          "remove it from the list",
          key, name, name));
    } else {
      spdlog::debug("auth: no group '{}': only root and the daemon's user are operators", name);
    }
  }
  return out;
}

}  // namespace

Authenticator::Authenticator(const AuthConfig& config, const std::vector<ListenAddress>& listen)
    : allow_status_(config.allow_unauthenticated_status) {
  if (!config.operator_token_file.empty())
    operator_token_ = read_token_file(config.operator_token_file, "operator_token_file");
  if (!config.viewer_token_file.empty())
    viewer_token_ = read_token_file(config.viewer_token_file, "viewer_token_file");
  if (!operator_token_.empty() && tokens_equal(operator_token_, viewer_token_))
    throw ConfigError(fmt::format(
        "auth: operator_token_file {} and viewer_token_file {} hold the same token; a viewer "
        "would be an operator: give each role its own token",
        config.operator_token_file, config.viewer_token_file));
  for (const auto& a : listen) {
    if (a.kind == ListenAddress::Kind::kTcp && operator_token_.empty() && viewer_token_.empty())
      throw ConfigError(fmt::format(
          "listen {}: a TCP client can only be let in with a token, and no token is configured; "
          "set auth.operator_token_file and/or auth.viewer_token_file (--operator-token-file "
          "FILE), or listen on a Unix socket only",
          a.to_string()));
  }
  policy_.daemon_uid = ::geteuid();
  policy_.operator_gids = resolve_groups(config.unix_operator_groups, "unix_operator_groups",
                                         config.unix_operator_groups_set);
  policy_.viewer_gids = resolve_groups(config.unix_viewer_groups, "unix_viewer_groups", true);
}

Role Authenticator::check_token(std::string_view token) const noexcept {
  // Both compared always, so the time does not tell which one came close.
  const bool op = tokens_equal(operator_token_, token);
  const bool view = tokens_equal(viewer_token_, token);
  if (op) return Role::kOperator;
  if (view) return Role::kViewer;
  return Role::kNone;
}

Role Authenticator::role_of(ConnectionAuth& c) const noexcept {
  if (c.unix_socket && !c.resolved) {
    c.resolved = true;
    if (c.peer) c.role = std::max(c.role, unix_role(*c.peer, policy_));
  }
  return c.role;
}

std::optional<v1::Error> Authenticator::refusal(ConnectionAuth& c, v1::Request::BodyCase body,
                                                const std::string& what) const {
  using B = v1::Request::BodyCase;
  const Role need = required_role(body);
  const Role have = role_of(c);
  if (have >= need) return std::nullopt;
  if (have == Role::kNone && allow_status_ &&
      (body == B::kGetStatus || body == B::kSubscribe || body == B::kUnsubscribe))
    return std::nullopt;
  v1::Error e;
  if (have == Role::kNone && !c.unix_socket) {
    e.set_code(v1::Error::UNAUTHENTICATED);
    e.set_message(fmt::format(
        "{} needs the {} role: send Authenticate with a token first (contourctl --token-file "
        "FILE or CONTOURD_TOKEN_FILE); only EStop is accepted without one",
        what, role_name(need)));
    return e;
  }
  e.set_code(v1::Error::PERMISSION_DENIED);
  if (have == Role::kNone) {
    const std::string who =
        c.peer ? fmt::format("uid {} gid {}", c.peer->uid, c.peer->gid) : std::string("unknown");
    e.set_message(fmt::format(
        "{} needs the {} role; this Unix-socket peer ({}) has none: add the user to a group of "
        "auth.unix_operator_groups or auth.unix_viewer_groups, or send Authenticate with a "
        "token; only EStop is accepted without a role",
        what, role_name(need), who));
  } else {
    e.set_message(fmt::format(
        "{} needs the {} role; this connection is a {}: use an operator's account or token", what,
        role_name(need), role_name(have)));
  }
  return e;
}

}  // namespace contourd::daemon::api
