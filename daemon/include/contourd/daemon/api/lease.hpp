#pragma once
/// @file
/// The control lease: at most one client session may move the arm. Requests that move it
/// (StartTrace, Abort, ResetFault, Home, StartReplay) need it; EStop never does.
///
/// A holder whose connection is lost while its motion runs does not lose the lease at once: the
/// lease is kept for it ("orphaned"), nobody else can use it, and the holder's session token (a
/// secret given in the Control reply) takes it back from a new connection. The request handler
/// watches the grace ([lease] grace_s) and aborts the motion when it runs out. An operator may
/// take the lease over from anyone (TakeControl). Thread: the I/O thread.

#include <fmt/format.h>

#include <cstdint>
#include <functional>
#include <random>
#include <string>
#include <utility>

namespace contourd::daemon::api {

class Lease {
 public:
  /// Session ids start at 1; 0 means nobody.
  static constexpr std::uint64_t kNobody = 0;

  /// True while the holder's motion runs (a lost connection then keeps the lease for it).
  using MotionRunning = std::function<bool()>;
  /// Called once the lease is orphaned, with generation() of that moment.
  using Orphaned = std::function<void(std::uint64_t generation)>;

  void set_hooks(MotionRunning running, Orphaned orphaned) {
    running_ = std::move(running);
    orphaned_hook_ = std::move(orphaned);
  }

  [[nodiscard]] std::uint64_t holder() const noexcept { return holder_; }
  [[nodiscard]] bool held() const noexcept { return holder_ != kNobody; }
  /// An orphaned lease is held by nobody who can use it.
  [[nodiscard]] bool held_by(std::uint64_t session) const noexcept {
    return !orphaned_ && holder_ == session && session != kNobody;
  }
  [[nodiscard]] bool orphaned() const noexcept { return orphaned_; }
  /// Changes whenever the holder does (a grace watch knows whether its orphan is still there).
  [[nodiscard]] std::uint64_t generation() const noexcept { return generation_; }
  /// The holder's session token (empty when nobody holds the lease).
  [[nodiscard]] const std::string& token() const noexcept { return token_; }
  /// Who holds the lease, as Status.lease_holder shows it (empty when nobody does).
  [[nodiscard]] const std::string& holder_name() const noexcept { return holder_name_; }
  /// Names the holder; ignored while nobody holds the lease. Taking, resuming or clearing the
  /// lease forgets the name.
  void set_holder_name(std::string name) {
    if (held()) holder_name_ = std::move(name);
  }

  /// Takes the lease for `session` unless another one holds it. True if `session` holds it
  /// now; `newly` tells whether it just took it.
  bool acquire(std::uint64_t session, bool& newly) {
    newly = false;
    if (held() && !held_by(session)) return false;
    newly = !held_by(session);
    if (newly) give(session);
    return true;
  }
  /// Gives the lease up if `session` holds it; true if it did.
  bool release(std::uint64_t session) noexcept {
    if (!held_by(session)) return false;
    clear();
    return true;
  }

  /// `session`'s connection ended. Its lease is kept for it (orphaned) while its motion runs,
  /// else released. True if it held the lease.
  bool disconnected(std::uint64_t session) {
    if (!held_by(session)) return false;
    if (running_ && running_()) {
      orphaned_ = true;
      ++generation_;
      if (orphaned_hook_) orphaned_hook_(generation_);
    } else {
      clear();
    }
    return true;
  }

  /// The orphaned lease back to `session` if `token` is its holder's: true if it took it.
  bool resume(std::uint64_t session, const std::string& token) noexcept {
    if (!orphaned_ || token.empty() || !same(token, token_)) return false;
    holder_ = session;
    orphaned_ = false;
    holder_name_.clear();
    ++generation_;
    return true;
  }

  /// Gives the lease to `session`, whoever holds it (or nobody); returns the previous holder.
  std::uint64_t take(std::uint64_t session) {
    const std::uint64_t previous = holder_;
    give(session);
    return previous;
  }

  /// Ends an orphaned lease (its grace ran out, or its motion ended).
  void drop_orphan() noexcept {
    if (orphaned_) clear();
  }

  /// Empty if `session` holds the lease, else why `what` cannot be done.
  [[nodiscard]] std::string refusal(std::uint64_t session, const char* what) const {
    if (held_by(session)) return {};
    if (orphaned_)
      return fmt::format(
          "{} needs the control lease, which client {} holds: its connection was lost during "
          "its motion and the lease waits for it to come back (TakeControl takes it over)",
          what, holder_);
    return held()
               ? fmt::format(
                     "{} needs the control lease, which client {} holds (TakeControl, contourctl "
                     "--take-control, takes it over)",
                     what, holder_)
               : fmt::format("{} needs the control lease: send AcquireControl first", what);
  }

 private:
  void give(std::uint64_t session) {
    holder_ = session;
    orphaned_ = false;
    token_ = make_token();
    holder_name_.clear();
    ++generation_;
  }
  void clear() noexcept {
    holder_ = kNobody;
    orphaned_ = false;
    token_.clear();
    holder_name_.clear();
    ++generation_;
  }
  /// 128 random bits as hex.
  static std::string make_token() {
    std::random_device rd;
    std::string s;
    for (int i = 0; i < 4; ++i) s += fmt::format("{:08x}", rd());
    return s;
  }
  /// Compares in time independent of where the strings differ.
  static bool same(const std::string& a, const std::string& b) noexcept {
    if (a.size() != b.size()) return false;
    unsigned char d = 0;
    for (std::size_t i = 0; i < a.size(); ++i) d |= static_cast<unsigned char>(a[i] ^ b[i]);
    return d == 0;
  }

  std::uint64_t holder_ = kNobody;
  bool orphaned_ = false;
  std::uint64_t generation_ = 0;
  std::string token_;
  std::string holder_name_;
  MotionRunning running_;
  Orphaned orphaned_hook_;
};

}  // namespace contourd::daemon::api
