#pragma once
/// @file
/// Who may do what on the API. Two roles: a viewer reads (status, lists, contours, exports), an
/// operator also moves the arm and changes what is stored; EStop is accepted from every
/// connected client, authenticated or not. A Unix-socket client's role comes from its peer
/// credentials (SO_PEERCRED and SO_PEERGROUPS): root, the daemon's own user and the members of
/// auth.unix_operator_groups (default "contourd") are operators, the members of
/// auth.unix_viewer_groups viewers, anybody else has no role. A TCP client has no role until it
/// sends Authenticate with a bearer token read from auth.operator_token_file or
/// auth.viewer_token_file. A connection without a role gets UNAUTHENTICATED for everything but
/// Authenticate and EStop (and GetStatus, Subscribe, Unsubscribe with
/// auth.allow_unauthenticated_status); a request beyond the role gets PERMISSION_DENIED.
/// Thread: the I/O thread.

#include <sys/types.h>

#include <chrono>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "contour/v1/api.pb.h"

namespace contourd::daemon {
struct AuthConfig;
struct ListenAddress;
}  // namespace contourd::daemon

namespace contourd::daemon::api {

enum class Role : std::uint8_t { kNone, kViewer, kOperator };

/// "operator", "viewer", "" (no role).
const char* role_name(Role r) noexcept;

/// The least role `body` needs. kNone: any connected client (Authenticate, EStop).
Role required_role(contour::v1::Request::BodyCase body) noexcept;

/// Who a Unix-socket peer is, as the kernel says.
struct PeerCredentials {
  pid_t pid = 0;
  uid_t uid = 0;
  gid_t gid = 0;
  std::vector<gid_t> groups;  ///< supplementary groups (SO_PEERGROUPS)
};

/// Which Unix users get which role (resolved group ids).
struct UnixRolePolicy {
  uid_t daemon_uid = 0;
  std::vector<gid_t> operator_gids;
  std::vector<gid_t> viewer_gids;
};

/// The role of a Unix-socket peer: operator for root, the daemon's uid or a primary or
/// supplementary group in operator_gids; viewer for a group in viewer_gids; else kNone.
Role unix_role(const PeerCredentials& peer, const UnixRolePolicy& policy) noexcept;

/// What a connection has proved; held by its Session.
struct ConnectionAuth {
  bool unix_socket = false;
  std::optional<PeerCredentials> peer;  ///< Unix: the credentials read at accept
  bool resolved = false;                ///< role set from the peer credentials
  Role role = Role::kNone;
  std::uint32_t failures = 0;  ///< failed Authenticate requests on this connection
  std::uint32_t refusals = 0;  ///< requests refused for want of a role
};

/// Reads the peer credentials of an accepted socket (`unix_socket`: SO_PEERCRED and
/// SO_PEERGROUPS; TCP: none). Never throws; unreadable credentials give no role.
ConnectionAuth capture_peer(int fd, bool unix_socket);

/// Token equality whose time depends on the length of `expected` only, not on where `given`
/// differs.
bool tokens_equal(std::string_view expected, std::string_view given) noexcept;

/// A failed Authenticate: how long its answer waits and whether the connection is then locked.
struct FailurePenalty {
  std::chrono::milliseconds delay{0};
  bool locked = false;  ///< no more tokens are compared on this connection
};

/// Answers to wrong tokens wait kFailureDelay times the connection's failure count; after
/// kMaxFailures the connection takes no more tokens (Authenticate is refused unread).
inline constexpr std::chrono::milliseconds kFailureDelay{250};
inline constexpr std::uint32_t kMaxFailures = 5;
/// The penalty of the `failures`-th failure (1-based) on one connection.
FailurePenalty failure_penalty(std::uint32_t failures) noexcept;

/// The daemon-wide budget of token guesses, shared by all connections: the per-connection
/// delay alone lets a client with many connections guess on all of them at once. A token is
/// compared only if a guess is left; a wrong one spends it, a right one gives it back. Guesses
/// come back at `per_minute` up to `burst`. With none left Authenticate is answered
/// UNAUTHENTICATED without looking at the token (the right one too: a comparison made then
/// would be a guess beyond the budget). Time is passed in, so tests control it. Thread: the
/// I/O thread.
class GuessBudget {
 public:
  using Clock = std::chrono::steady_clock;

  GuessBudget(std::uint32_t burst, double per_minute, Clock::time_point now) noexcept;

  /// Takes a guess if one is left at `now`; false when the budget is spent.
  bool try_take(Clock::time_point now) noexcept;
  /// A guess that proved right: it was no guess.
  void give_back() noexcept;
  /// Whole guesses left at `now`.
  [[nodiscard]] std::uint32_t left(Clock::time_point now) const noexcept;
  /// Seconds from `now` until the next guess comes back (0 if one is left).
  [[nodiscard]] double wait_s(Clock::time_point now) const noexcept;

  [[nodiscard]] std::uint32_t burst() const noexcept { return burst_; }
  [[nodiscard]] double per_minute() const noexcept { return per_minute_; }

 private:
  /// How much of the budget is used at `now`, as time to wait until it is full.
  [[nodiscard]] Clock::duration spent(Clock::time_point now) const noexcept;

  std::uint32_t burst_;
  double per_minute_;
  Clock::duration interval_;  ///< one guess comes back in this
  Clock::time_point full_at_;
};

/// Daemon-wide refusals for a spent budget log one line per this at most.
inline constexpr double kBudgetLogInterval_s = 10.0;

/// The tokens and the Unix policy, read at start.
class Authenticator {
 public:
  /// Reads the token files and resolves the groups. @throws ConfigError naming the file and
  /// its mode (group- or world-readable), an empty or short token, the same token for both
  /// roles, an unknown configured group, or a TCP listen address with no token file.
  Authenticator(const AuthConfig& config, const std::vector<ListenAddress>& listen);

  /// The role `token` grants (compared in constant time with both tokens), kNone if neither.
  [[nodiscard]] Role check_token(std::string_view token) const noexcept;
  [[nodiscard]] const UnixRolePolicy& unix_policy() const noexcept { return policy_; }
  [[nodiscard]] bool allow_unauthenticated_status() const noexcept { return allow_status_; }

  /// The connection's role (a Unix peer's resolved from its credentials the first time).
  Role role_of(ConnectionAuth& c) const noexcept;

  /// Why the connection may not send `body` (UNAUTHENTICATED or PERMISSION_DENIED, the message
  /// saying what role it needs and how to get it), or nothing when it may.
  [[nodiscard]] std::optional<contour::v1::Error> refusal(ConnectionAuth& c,
                                                          contour::v1::Request::BodyCase body,
                                                          const std::string& what) const;

 private:
  std::string operator_token_;
  std::string viewer_token_;
  UnixRolePolicy policy_;
  bool allow_status_ = false;
};

/// Shortest token accepted in a token file.
inline constexpr std::size_t kMinTokenChars = 16;

/// Reads a token file: a regular file not readable or writable by group or others, its first
/// line (surrounding whitespace removed) at least kMinTokenChars long. `key` names the setting
/// in messages. @throws ConfigError naming the file, its mode and the fix.
std::string read_token_file(const std::string& path, const std::string& key);

}  // namespace contourd::daemon::api
