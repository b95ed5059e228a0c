#pragma once
// Rate estimator: least-squares slopes of |F| and of the contact normal's angle over the last
// few fresh samples (a two-sample difference would be mostly noise at 500 Hz).
#include <array>
#include <cstddef>

#include "contourd/tracker/types.hpp"

namespace contourd::tracker::detail {

/// RT-safe: noexcept, no allocation.
class RateEstimator {
 public:
  static constexpr std::size_t kSamples = 8;
  /// Fewer samples than this give no slope (the rates keep their last value).
  static constexpr std::size_t kMinSamples = 4;

  void reset() noexcept { *this = {}; }
  /// Adds a fresh sample: time, |F| and the unit inward normal. The normal's angle is unwrapped
  /// against the previous sample's.
  void add(double t_s, double f_n, Vec2 n) noexcept;
  /// d|F|/dt, N/s (signed).
  [[nodiscard]] double force_rate_n_s() const noexcept { return force_rate_n_s_; }
  /// |d(angle of n)/dt|, rad/s.
  [[nodiscard]] double turn_rate_rad_s() const noexcept { return turn_rate_rad_s_; }

 private:
  std::array<double, kSamples> t_s_{}, f_n_{}, angle_rad_{};
  std::size_t head_ = 0, count_ = 0;
  Vec2 n_prev_;
  bool n_prev_valid_ = false;
  double force_rate_n_s_ = 0.0;
  double turn_rate_rad_s_ = 0.0;
};

}  // namespace contourd::tracker::detail
