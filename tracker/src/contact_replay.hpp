#pragma once
// The contact part of a contact replay: from the descent beside the start, approach along the
// planned normal until contact, load to the process force, then follow the planned path as
// feed-forward while the force loop moves the set-point along the planned normal, recording
// points as a trace does. Above the force band a limiter backs the set-point off; a feature the
// plan does not know, met at speed, is passed again slowly (see ContactOptions::feature_*).
// Faults: a force above the abort bound is the force monitor's (back off, the points so far are
// kept); a contact lost for good (the search along the normal found nothing) backs off too.
#include <cstdint>

#include "continuous_trace.hpp"
#include "contourd/tracker/replay.hpp"
#include "core.hpp"

namespace contourd::tracker::detail {

/// The speed share the force error allows: 1 at the process force, down to `min_share` at the
/// band edge (the continuous trace's law, 1 - x^2).
[[nodiscard]] double contact_speed_share(double e_n, const ContactOptions& c) noexcept;

struct ContactReplayState {
  enum class Step : std::uint8_t { kApproach, kLoad, kFollow, kEnd };
  /// The walk while following: on the plan, or stopping, going back and passing a feature
  /// again at the feature speed.
  enum class Pass : std::uint8_t { kPlan, kStop, kBack, kAgain };
  Step step = Step::kApproach;
  Pass pass = Pass::kPlan;
  double tau_s = 0.0;          ///< plan time reached (advances at rate x real time)
  double tau_max_s = 0.0;      ///< the furthest plan time reached (progress)
  double rate = 0.0;           ///< share of the planned speed, -1..1 (< 0: going back)
  double f_ref_n = 0.0;        ///< the force loop's reference (ramps up while loading)
  double tau_back_s = 0.0;     ///< feature: go back to here
  double tau_clear_s = 0.0;    ///< feature: pass slowly at least to here
  int features = 0;            ///< features passed again
  double offset_m = 0.0;       ///< set-point beyond the planned tip centre along n_in
  double t_in_band_s = -1.0;   ///< loading: since when |F| is in the band (< 0: not)
  double t_below_s = -1.0;     ///< since when |F| < f_contact_min (< 0: it is not)
  int contact_count = 0;       ///< approach: fresh samples in a row above f_contact_min
  bool lost = false;           ///< contact lost: crawl and search along the normal
  double lost_offset_m = 0.0;  ///< the offset when the contact was lost
  double t_regained_s = -1e9;
  Vec2 last_centre_m;
  bool have_centre = false;
  ForcePi force_pi;
  TrackerParams params;  ///< the recorder's and the force loop's (copied at begin: no allocation)

  void reset() noexcept { *this = {}; }
};

class ContactReplay {
 public:
  explicit ContactReplay(Core& core) noexcept : core_(core) {}
  /// Starts at the descent point (the set-point is there, at tracing height).
  void begin(const ReplayPlan* plan) noexcept;
  /// True once the path is followed to its end (the caller retreats); a fault raised here has
  /// already started its back-off.
  [[nodiscard]] bool run() noexcept;
  [[nodiscard]] double progress() const noexcept;

 private:
  /// Planned tip centre and inward normal at plan time tau.
  void at(double tau_s, Vec2& p_m, Vec2& n_in) const noexcept;
  /// The plan time `d_m` of path after (d_m > 0) or before (d_m < 0) plan time tau.
  [[nodiscard]] double tau_along(double tau_s, double d_m) const noexcept;
  /// The path length between two plan times (either order).
  [[nodiscard]] double arc_between(double tau_a_s, double tau_b_s) const noexcept;
  /// The walk's rate this tick (the pass logic); false if the walk is not to record.
  bool walk(double e_n, double fm, bool fresh) noexcept;
  void record(Vec2 f_n) noexcept;

  Core& core_;
  const ReplayPlan* plan_ = nullptr;
  ContactReplayState state_;
};

}  // namespace contourd::tracker::detail
