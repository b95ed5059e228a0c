#pragma once
// The contact part of a contact replay: from the descent beside the start, approach along the
// planned normal until contact, load to the process force, then follow the planned path as
// feed-forward while the force loop moves the set-point along the planned normal, recording
// points as a trace does. Faults: a force above the abort bound is the force monitor's (back
// off, the points so far are kept); a contact lost for good (the search along the normal found
// nothing) backs off too.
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
  Step step = Step::kApproach;
  double tau_s = 0.0;          ///< plan time reached (advances at rate x real time)
  double rate = 0.0;           ///< share of the planned speed, 0..1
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
  void record(Vec2 f_n) noexcept;

  Core& core_;
  const ReplayPlan* plan_ = nullptr;
  ContactReplayState state_;
};

}  // namespace contourd::tracker::detail
