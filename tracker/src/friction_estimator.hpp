#pragma once
// Friction estimator: the chord method over the last few recorded points. The true tangent of a
// smooth stretch is the chord through the points either side; the measured force at the middle
// point leans off that chord's normal by atan(mu) toward the sliding direction.
#include <array>
#include <cstddef>

#include "contourd/tracker/params.hpp"
#include "contourd/tracker/types.hpp"

namespace contourd::tracker::detail {

/// A recorded point as the estimate needs it.
struct RecentPoint {
  Vec2 c_m;  ///< compensated tip centre
  Vec2 u;    ///< unit direction of the measured table force
};

/// RT-safe: noexcept, no allocation.
class FrictionEstimator {
 public:
  static constexpr std::size_t kRecent = 32;

  void reset() noexcept { *this = {}; }
  /// Adds a recorded point and, with estimate_friction on, updates mu from the longest recent
  /// chord of at least friction_window_m, if the stretch it spans has no corner.
  void add(Vec2 c_m, Vec2 u, const TrackerParams& p) noexcept;
  [[nodiscard]] double mu() const noexcept { return mu_; }

 private:
  /// The point `back` entries before the newest.
  [[nodiscard]] const RecentPoint& at(std::size_t back) const noexcept {
    return recent_[(head_ + kRecent - 1 - back) % kRecent];
  }

  std::array<RecentPoint, kRecent> recent_{};
  std::size_t count_ = 0;
  std::size_t head_ = 0;  ///< next write index
  double mu_ = 0.0;
};

}  // namespace contourd::tracker::detail
