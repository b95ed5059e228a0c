#pragma once
// The approach procedure: initialise (rise, transit, reference read, descend, bias and noise),
// approach (stepwise or continuous, or a raster search) and acquire (force into the band at the
// first contact). It hands over to a trace procedure once the first point is recorded.
#include "contourd/tracker/tracker.hpp"
#include "core.hpp"

namespace contourd::tracker::detail {

struct ApproachState {
  TraceRequest request;
  Vec2 heading{1.0, 0.0};   ///< approach direction (unit)
  Vec2 line_start_m;        ///< start of the present approach line
  double distance_m = 0.0;  ///< approached along the present line
  double speed_m_s = 0.0;   ///< continuous approach
  int line_index = 0;
  int line_count = 1;
  int acquire_moves = 0;
  Vec2 u_last{1.0, 0.0};  ///< force direction at the last acquire read
  StartBias start_bias;   ///< the reference above the start and the bias below it

  void reset() noexcept { *this = {}; }
};

class ApproachProcedure {
 public:
  explicit ApproachProcedure(Core& core) noexcept : core_(core) {}

  /// Starts a trace: resets the trace's state and rises to the safe height.
  void begin(const TraceRequest& request) noexcept;
  void run_initialise() noexcept;
  void run_approach() noexcept;
  /// True once the force is in the band and the first point is recorded: the trace begins.
  [[nodiscard]] bool run_acquire() noexcept;

 private:
  /// Start of search line i (centre out: 0, +1, -1, +2, ...), or the requested start point.
  [[nodiscard]] Vec2 search_line_start(int i) const noexcept;
  [[nodiscard]] double approach_limit_m() const noexcept;
  void begin_approach() noexcept;
  void next_approach_step() noexcept;
  void contact_made(Vec2 f_n) noexcept;
  void approach_missed() noexcept;

  Core& core_;
  ApproachState state_;
};

}  // namespace contourd::tracker::detail
