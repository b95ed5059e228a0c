#include "rate_estimator.hpp"

#include <algorithm>
#include <cmath>

#include "geometry.hpp"

namespace contourd::tracker::detail {

void RateEstimator::add(double t_s, double f_n, Vec2 n) noexcept {
  double ang_rad = std::atan2(n.y, n.x);
  if (n_prev_valid_) {
    ang_rad = angle_rad_[(head_ + kSamples - 1) % kSamples] + angle_between_rad(n_prev_, n);
  }
  t_s_[head_] = t_s;
  f_n_[head_] = f_n;
  angle_rad_[head_] = ang_rad;
  head_ = (head_ + 1) % kSamples;
  count_ = std::min(count_ + 1, kSamples);
  if (count_ >= kMinSamples) {
    double mt = 0, mf = 0, ma = 0;
    for (std::size_t i = 0; i < count_; ++i) {
      mt += t_s_[i];
      mf += f_n_[i];
      ma += angle_rad_[i];
    }
    mt /= count_;
    mf /= count_;
    ma /= count_;
    double stt = 0, stf = 0, sta = 0;
    for (std::size_t i = 0; i < count_; ++i) {
      const double dtt = t_s_[i] - mt;
      stt += dtt * dtt;
      stf += dtt * (f_n_[i] - mf);
      sta += dtt * (angle_rad_[i] - ma);
    }
    if (stt > 0.0) {
      force_rate_n_s_ = stf / stt;
      turn_rate_rad_s_ = std::fabs(sta / stt);
    }
  }
  n_prev_ = n;
  n_prev_valid_ = true;
}

}  // namespace contourd::tracker::detail
