#include "force_monitor.hpp"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>

#include "geometry.hpp"

namespace contourd::tracker::detail {
namespace {
bool same_bits(Vec2 a, Vec2 b) noexcept {
  return std::bit_cast<std::uint64_t>(a.x) == std::bit_cast<std::uint64_t>(b.x) &&
         std::bit_cast<std::uint64_t>(a.y) == std::bit_cast<std::uint64_t>(b.y);
}
/// Identical samples a frozen verdict needs at least, whatever sensor_frozen_s says: a slow
/// sensor's few samples may repeat by chance (a quantised reading standing still in one step).
constexpr int kFrozenSamplesMin = 10;
}  // namespace

void ForceMonitor::restart(double t_now_s) noexcept {
  seq_seen_ = false;
  last_fresh_t_s_ = t_now_s;
  bias_known_ = false;
  unchanged_known_ = false;
}

void ForceMonitor::clear_bias() noexcept {
  bias_known_ = false;
  bias_n_ = {};
  noise_sigma_n_ = 0.0;
}

ForceVerdict ForceMonitor::update(const ForceSample& s, double t_now_s, const TrackerParams& p,
                                  const ForceGuards& g) noexcept {
  using Kind = ForceVerdict::Kind;
  fresh_ = false;
  over_range_ = false;
  // A device in fault has lost its link or latched an error: whatever it last gave is not to be
  // walked on until sensor_stale_s runs out.
  if (g.sensing && !s.device_ok) {
    return ForceVerdict{Kind::kStale, {}, t_now_s - last_fresh_t_s_, s.valid, 0.0, true};
  }
  if (s.valid && (!seq_seen_ || s.seq != last_seq_)) {
    seq_seen_ = true;
    last_seq_ = s.seq;
    last_fresh_t_s_ = t_now_s;
    if (!finite(s.f_n) || s.f_n.norm() > p.f_sensor_range_n) {
      over_range_ = finite(s.f_n);
      f_over_n_ = s.f_n - bias_n_;
      if (g.sensing) return ForceVerdict{Kind::kRange, s.f_n, 0.0, true};
      return ForceVerdict{};
    }
    fresh_ = true;
    f_raw_n_ = s.f_n;
    f_corr_n_ = f_raw_n_ - bias_n_;
  }
  if (g.sensing && t_now_s - last_fresh_t_s_ > p.sensor_stale_s) {
    return ForceVerdict{Kind::kStale, {}, t_now_s - last_fresh_t_s_, s.valid};
  }
  if (watch_unchanged(s, t_now_s, p, g)) {
    return ForceVerdict{Kind::kFrozen, f_corr_n_, unchanged_s_, true, unchanged_travel_m_};
  }
  if (fresh_ && bias_known_) {
    const double f_n = f_corr_n_.norm();
    if (g.replay && f_n > g.replay_abort_n) return ForceVerdict{Kind::kReplayForce, {}, f_n, true};
    if (g.jam && f_n > p.f_jam_n) return ForceVerdict{Kind::kJam, {}, f_n, true};
  }
  return ForceVerdict{};
}

bool ForceMonitor::watch_unchanged(const ForceSample& s, double t_now_s, const TrackerParams& p,
                                   const ForceGuards& g) noexcept {
  // Only where contact is expected and the reading says contact: out of contact a noise-free
  // sensor legitimately reads one value however the arm moves, and so does one standing still.
  const bool armed = g.frozen && g.sensing && bias_known_ && f_corr_n_.norm() > p.f_contact_min_n;
  if (!armed) {
    unchanged_known_ = false;
    unchanged_s_ = unchanged_travel_m_ = 0.0;
    return false;
  }
  if (fresh_) {
    if (!unchanged_known_ || !same_bits(s.f_n, unchanged_n_)) {
      unchanged_known_ = true;
      unchanged_n_ = s.f_n;
      unchanged_t0_s_ = t_now_s;
      unchanged_tip_m_ = g.tip_m;
      unchanged_samples_ = 1;
    } else {
      ++unchanged_samples_;
    }
  }
  if (!unchanged_known_) return false;
  unchanged_s_ = t_now_s - unchanged_t0_s_;
  const double moved_m = (g.tip_m - unchanged_tip_m_).norm();
  if (unchanged_samples_ == 1) unchanged_travel_m_ = 0.0;
  unchanged_travel_m_ = std::max(unchanged_travel_m_, moved_m);
  return unchanged_samples_ >= kFrozenSamplesMin && unchanged_s_ > p.sensor_frozen_s &&
         unchanged_travel_m_ > p.sensor_frozen_travel_m;
}

bool ForceMonitor::add_bias_sample() noexcept {
  if (!fresh_) return false;
  if (bias_acc_.count == 0) bias_acc_.t_first_s = last_fresh_t_s_;
  bias_acc_.sum_n += f_raw_n_;
  bias_acc_.sq_sum_n2 += f_raw_n_.dot(f_raw_n_);
  bias_acc_.t_sum_s += last_fresh_t_s_;
  ++bias_acc_.count;
  return true;
}

void ForceMonitor::finish_bias() noexcept {
  const double n = bias_acc_.count;
  bias_n_ = bias_acc_.sum_n * (1.0 / n);
  const double var =
      n > 1.0 ? std::max(0.0, (bias_acc_.sq_sum_n2 / n - bias_n_.dot(bias_n_)) * n / (n - 1.0))
              : 0.0;
  noise_sigma_n_ = std::sqrt(0.5 * var);  // per axis
  bias_t_s_ = bias_acc_.t_sum_s / n;
  bias_known_ = true;
  f_corr_n_ = f_raw_n_ - bias_n_;
}

bool ForceMonitor::collect_bias(int samples) noexcept {
  if (!add_bias_sample()) return false;
  if (bias_acc_.count < samples) return false;
  finish_bias();
  return true;
}

bool ForceMonitor::collect_bias_for(double window_s, int min_samples) noexcept {
  if (!add_bias_sample()) return false;
  if (bias_acc_.count < std::max(2, min_samples)) return false;
  if (last_fresh_t_s_ - bias_acc_.t_first_s < window_s) return false;
  finish_bias();
  return true;
}

void ForceMonitor::set_bias(Vec2 bias_n) noexcept {
  bias_n_ = bias_n;
  f_corr_n_ = f_raw_n_ - bias_n_;
}

}  // namespace contourd::tracker::detail
