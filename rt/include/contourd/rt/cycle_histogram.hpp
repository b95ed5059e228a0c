#pragma once
/// @file
/// Loop statistics: a fixed-size cycle-time histogram for a periodic real-time loop (the
/// tracker thread's): no allocation, percentiles on demand.

#include <array>
#include <cstddef>
#include <cstdint>

namespace contourd::rt {

/// Thread: owned by one thread. RT-safe: every member function is noexcept and allocation-free.
/// Bins: 0.1 us wide up to 100 us, 10 us wide up to 10 ms, then one overflow bin.
class CycleHistogram {
 public:
  static constexpr int kFineBins = 1000;   // 0 .. 100 us
  static constexpr int kCoarseBins = 990;  // 100 us .. 10 ms
  static constexpr int kBins = kFineBins + kCoarseBins + 1;

  void add(double t_us) noexcept {
    ++count_;
    if (t_us > max_us_) max_us_ = t_us;
    ++bins_[static_cast<std::size_t>(bin_of(t_us))];
  }
  /// Upper edge of the bin holding quantile q (0..1) of the samples; 0 without samples.
  [[nodiscard]] double quantile_us(double q) const noexcept {
    if (count_ == 0) return 0.0;
    const auto target = static_cast<std::uint64_t>(q * static_cast<double>(count_ - 1)) + 1;
    std::uint64_t seen = 0;
    for (int i = 0; i < kBins; ++i) {
      seen += bins_[static_cast<std::size_t>(i)];
      if (seen >= target) return i == kBins - 1 ? max_us_ : upper_edge_us(i);
    }
    return max_us_;
  }
  [[nodiscard]] double max_us() const noexcept { return max_us_; }
  [[nodiscard]] std::uint64_t count() const noexcept { return count_; }

  static int bin_of(double t_us) noexcept {
    if (!(t_us >= 0.0)) return 0;
    if (t_us < 100.0) return static_cast<int>(t_us * 10.0);
    if (t_us < 10000.0) return kFineBins + static_cast<int>((t_us - 100.0) / 10.0);
    return kBins - 1;
  }
  static double upper_edge_us(int bin) noexcept {
    if (bin < kFineBins) return 0.1 * (bin + 1);
    return 100.0 + 10.0 * (bin - kFineBins + 1);
  }

 private:
  std::array<std::uint64_t, kBins> bins_{};
  std::uint64_t count_ = 0;
  double max_us_ = 0.0;
};

}  // namespace contourd::rt
