#include "friction_estimator.hpp"

#include <algorithm>
#include <cmath>

#include "geometry.hpp"

namespace contourd::tracker::detail {

void FrictionEstimator::add(Vec2 c_m, Vec2 u, const TrackerParams& p) noexcept {
  recent_[head_] = RecentPoint{c_m, u};
  head_ = (head_ + 1) % kRecent;
  count_ = std::min(count_ + 1, kRecent);
  if (!p.estimate_friction || count_ < 3) return;
  // Newest first, then walk back until the chord is long enough.
  std::size_t back = 0;
  for (std::size_t b = 2; b < count_; ++b) {
    if ((at(0).c_m - at(b).c_m).norm() >= p.friction_window_m) {
      back = b;
      break;
    }
  }
  if (back < 2) return;
  const std::size_t mid = back / 2;
  const Vec2 chord = at(0).c_m - at(back).c_m;
  const Vec2 h1 = at(mid).c_m - at(back).c_m;
  const Vec2 h2 = at(0).c_m - at(mid).c_m;
  if (h1.norm() <= 0.0 || h2.norm() <= 0.0) return;
  // Only on a smooth stretch (no corner inside the window).
  if (std::fabs(angle_between_rad(h1.normalized(), h2.normalized())) > 0.12) return;
  const Vec2 t_true = chord.normalized();
  const Vec2 n_true = normal_from_tangent(t_true, p.direction);
  // The mid point's force, or the mean of the two around the middle for an odd count.
  Vec2 u_mid = at(mid).u;
  if (back % 2 == 1) u_mid = (at(mid).u + at(mid + 1).u).normalized();
  const double phi_rad = direction_sign(p.direction) * angle_between_rad(n_true, u_mid);
  const double mu_inst =
      std::clamp(std::tan(std::clamp(phi_rad, -1.2, 1.2)), -p.friction_mu_max, p.friction_mu_max);
  mu_ += p.friction_filter * (mu_inst - mu_);
  mu_ = std::clamp(mu_, 0.0, p.friction_mu_max);
}

}  // namespace contourd::tracker::detail
