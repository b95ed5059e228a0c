#pragma once
// The continuous trace: a velocity integrated into the set-point every tick, along the tangent
// with a speed law and along the normal from a PI force loop; points every step_m of compensated
// path; a brief dip below f_contact_min rides through, a lasting one starts the stepwise
// bisection rule over time.
#include "core.hpp"
#include "rate_estimator.hpp"

namespace contourd::tracker::detail {

/// PI force loop on the normal with anti-windup: integration stops while the output saturates
/// toward the error. RT-safe.
struct ForcePi {
  double integral_n_s = 0.0;
  void reset() noexcept { *this = {}; }
  /// Normal speed (m/s, positive into the part) for the force error `e_n` = f_touch - |F|.
  /// `wall_ahead`: the predicted error `e_pred_n` caps the speed toward the part.
  [[nodiscard]] double update(double e_n, double e_pred_n, bool wall_ahead, double dt_s,
                              const TrackerParams& p) noexcept;
};

/// Tangential speed scale (min_speed_scale..1): slower far from f_touch (error `e_n`, the
/// predicted one if a wall is ahead) and where the normal turns faster than the corner rate.
[[nodiscard]] double speed_scale(double e_n, double turn_rate_rad_s,
                                 const TrackerParams& p) noexcept;

struct ContinuousState {
  bool lost = false;              ///< recovering a lost contact
  Vec2 lost_target_m;             ///< where the current recovery move goes
  double lost_arrived_t_s = 0.0;  ///< when the set-point last arrived there
  double sp_arrived_t_s = -1.0;   ///< when the set-point first reached the target (< 0: not yet)
  Vec2 c_last_contact_m;          ///< compensated tip centre at the last contact
  double t_regained_s = -1e9;     ///< when contact was last regained
  double t_begin_s = -1e9;        ///< when the trace began (after the acquire)
  double t_below_s = -1.0;        ///< since when |F| < f_contact_min (< 0: it is not)
  double v_t_m_s = 0.0;           ///< tangential speed
  double t_reflex_s = -1.0;       ///< when the impact reflex now holding began (< 0: none)
  double f_reflex_peak_n = 0.0;   ///< largest |F| since that reflex
  int reflexes = 0;               ///< impact reflexes in this trace
  ForcePi force_pi;
  RateEstimator rates;

  void reset() noexcept { *this = {}; }
};

class ContinuousTrace {
 public:
  explicit ContinuousTrace(Core& core) noexcept : core_(core) {}
  /// Starts walking along the tangent of the first point's normal.
  void begin() noexcept;
  void run() noexcept;
  /// Past impact_hold_s a reflex goes on holding only while |F| is below this share of its peak
  /// since the reflex (falling: the impact dying out), and never past this many holds.
  static constexpr double kImpactFallShare = 0.85;
  static constexpr double kImpactHoldMaxFactor = 3.0;
  /// |F| `f_n` above f_jam: true if an impact reflex meets it (one starts now, or the one
  /// holding is within impact_hold_s, or past it with |F| falling), false if it is a jam.
  [[nodiscard]] bool absorb_jam(double f_n) noexcept;

 private:
  /// Steps the set-point back along the force from the measured tip and stops the tangential
  /// motion; the trace holds there until |F| is back in the band.
  void start_reflex(double f_n) noexcept;
  /// The stepwise rule over time while contact is lost.
  void run_recovery(double f_n) noexcept;
  void start_recovery() noexcept;

  Core& core_;
  ContinuousState state_;
};

}  // namespace contourd::tracker::detail
