#pragma once
// Force monitor: which samples are new, the bias and noise measured standing still, and the
// guards that pre-empt a procedure (stale sensor, frozen readings, reading out of range, jam,
// replay force).
#include <cstdint>

#include "contourd/tracker/params.hpp"
#include "contourd/tracker/tracker.hpp"

namespace contourd::tracker::detail {

/// Which guards apply this tick (they depend on the phase).
struct ForceGuards {
  bool sensing = false;  ///< stale and range readings (and a sensor device in fault) are faults
  bool jam = false;      ///< |F| above f_jam_n is a fault
  bool replay = false;   ///< |F| above replay_abort_n is a fault
  double replay_abort_n = 0.0;
  /// Contact is expected (the probe presses on the part and moves): a reading that says contact
  /// and repeats to the last bit while the tip travels is frozen (sensor_frozen_s).
  bool frozen = false;
  Vec2 tip_m;  ///< the measured tip this tick (FK of the encoders), table frame
};

/// The verdict of one tick's force reading.
struct ForceVerdict {
  enum class Kind : std::uint8_t { kOk, kRange, kStale, kReplayForce, kJam, kFrozen };
  Kind kind = Kind::kOk;
  Vec2 reading_n;  ///< kRange: the raw reading
  /// kStale: time since the last fresh sample, s; kFrozen: how long the reading has not changed,
  /// s; kJam/kReplayForce: |F|, N
  double value = 0.0;
  bool sample_valid = true;   ///< kStale: whether the sensor flagged its latest sample valid
  double travel_m = 0.0;      ///< kFrozen: how far the tip moved meanwhile
  bool device_fault = false;  ///< kStale: the sensor's driver is in fault (ForceSample::device_ok)
};

/// Running sums of raw samples taken standing still.
struct BiasAccumulator {
  Vec2 sum_n;
  double sq_sum_n2 = 0.0;
  int count = 0;
  double t_sum_s = 0.0;    ///< sum of the samples' times (their mean: when the bias holds)
  double t_first_s = 0.0;  ///< the first sample's time
  void reset() noexcept { *this = {}; }
};

/// RT-safe: noexcept, no allocation.
class ForceMonitor {
 public:
  /// Forgets the sequence seen and the bias (a new trace or replay); the stale clock restarts at
  /// `t_now_s`.
  void restart(double t_now_s) noexcept;
  /// Restarts only the stale clock (a new sensing stage).
  void restart_stale_clock(double t_now_s) noexcept { last_fresh_t_s_ = t_now_s; }
  /// Forgets the bias and noise measured.
  void clear_bias() noexcept;

  /// Reads this tick's sample and applies the guards.
  [[nodiscard]] ForceVerdict update(const ForceSample& s, double t_now_s, const TrackerParams& p,
                                    const ForceGuards& g) noexcept;

  /// Starts collecting raw samples for the bias.
  void begin_bias() noexcept { bias_acc_.reset(); }
  /// Adds this tick's sample if fresh; true once `samples` are in and the bias and noise are
  /// known.
  [[nodiscard]] bool collect_bias(int samples) noexcept;
  /// As collect_bias(), but until the fresh samples span `window_s` (and at least
  /// `min_samples` are in): a window in time, whatever the sensor's rate.
  [[nodiscard]] bool collect_bias_for(double window_s, int min_samples) noexcept;
  /// Replaces the bias (the force corrected with it follows).
  void set_bias(Vec2 bias_n) noexcept;

  [[nodiscard]] bool fresh() const noexcept { return fresh_; }
  /// While the frozen guard applies: how long the reading has been the same to the last bit, s,
  /// and how far the tip moved meanwhile (0 otherwise). The detector's margins.
  [[nodiscard]] double unchanged_s() const noexcept { return unchanged_s_; }
  [[nodiscard]] double unchanged_travel_m() const noexcept { return unchanged_travel_m_; }
  /// This tick's new sample was finite but beyond f_sensor_range_n (not fresh): its
  /// bias-corrected value, for the safety force that acts on it in every phase.
  [[nodiscard]] bool over_range() const noexcept { return over_range_; }
  [[nodiscard]] Vec2 over_range_corrected_n() const noexcept { return f_over_n_; }
  [[nodiscard]] std::uint64_t last_seq() const noexcept { return last_seq_; }
  [[nodiscard]] Vec2 raw_n() const noexcept { return f_raw_n_; }
  [[nodiscard]] Vec2 corrected_n() const noexcept { return f_corr_n_; }
  [[nodiscard]] Vec2 bias_n() const noexcept { return bias_n_; }
  [[nodiscard]] double noise_sigma_n() const noexcept { return noise_sigma_n_; }
  [[nodiscard]] bool bias_known() const noexcept { return bias_known_; }
  /// When the last bias collected holds: the mean time of its samples (tracker clock), s.
  [[nodiscard]] double bias_t_s() const noexcept { return bias_t_s_; }

 private:
  std::uint64_t last_seq_ = 0;
  bool seq_seen_ = false;
  double last_fresh_t_s_ = 0.0;
  bool fresh_ = false;
  bool over_range_ = false;
  Vec2 f_over_n_;
  Vec2 f_raw_n_;
  Vec2 f_corr_n_;
  Vec2 bias_n_;
  double noise_sigma_n_ = 0.0;
  bool bias_known_ = false;
  double bias_t_s_ = 0.0;
  BiasAccumulator bias_acc_;
  // The frozen-readings watch: the reading the run of identical samples began with, when and
  // where the tip was then.
  bool unchanged_known_ = false;
  Vec2 unchanged_n_;
  double unchanged_t0_s_ = 0.0;
  Vec2 unchanged_tip_m_;
  int unchanged_samples_ = 0;
  double unchanged_s_ = 0.0;
  double unchanged_travel_m_ = 0.0;

  /// Follows the run of identical readings; true once it is frozen by sensor_frozen_s.
  bool watch_unchanged(const ForceSample& s, double t_now_s, const TrackerParams& p,
                       const ForceGuards& g) noexcept;

  /// Adds this tick's fresh sample; false if there was none.
  bool add_bias_sample() noexcept;
  /// The bias and noise from what was collected.
  void finish_bias() noexcept;
};

}  // namespace contourd::tracker::detail
