#pragma once
/// @file
/// The control lease: at most one client session may move the arm. Requests that move it
/// (StartTrace, Abort, ResetFault, Home, StartReplay) need it; EStop never does.

#include <fmt/format.h>

#include <cstdint>
#include <string>

namespace contourd::daemon::api {

class Lease {
 public:
  /// Session ids start at 1; 0 means nobody.
  static constexpr std::uint64_t kNobody = 0;

  [[nodiscard]] std::uint64_t holder() const noexcept { return holder_; }
  [[nodiscard]] bool held() const noexcept { return holder_ != kNobody; }
  [[nodiscard]] bool held_by(std::uint64_t session) const noexcept { return holder_ == session; }

  /// Takes the lease for `session` unless another one holds it. True if `session` holds it
  /// now; `newly` tells whether it just took it.
  bool acquire(std::uint64_t session, bool& newly) noexcept {
    newly = false;
    if (held() && !held_by(session)) return false;
    newly = !held_by(session);
    holder_ = session;
    return true;
  }
  /// Gives the lease up if `session` holds it; true if it did.
  bool release(std::uint64_t session) noexcept {
    if (!held_by(session)) return false;
    holder_ = kNobody;
    return true;
  }

  /// Empty if `session` holds the lease, else why `what` cannot be done.
  [[nodiscard]] std::string refusal(std::uint64_t session, const char* what) const {
    if (held_by(session)) return {};
    return held() ? fmt::format("{} needs the control lease, which client {} holds", what, holder_)
                  : fmt::format("{} needs the control lease: send AcquireControl first", what);
  }

 private:
  std::uint64_t holder_ = kNobody;
};

}  // namespace contourd::daemon::api
