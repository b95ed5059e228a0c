#pragma once
// The stepwise trace: a step along the tangent per force reading in the band, a normal
// correction alone outside it, and the bisection moves of the paper's Fig. 5 when contact is
// lost.
#include "core.hpp"

namespace contourd::tracker::detail {

struct StepwiseState {
  Vec3 sp_last_contact_m;  ///< set-point of the last move that ended in contact
  void reset() noexcept { *this = {}; }
};

class StepwiseTrace {
 public:
  explicit StepwiseTrace(Core& core) noexcept : core_(core) {}
  /// Starts walking from the acquire move's reading.
  void begin() noexcept;
  void run() noexcept;

 private:
  /// The next move from the force just read (in contact).
  void plan_step(Vec2 f_n) noexcept;
  /// A move in contact, guarded: it stops early if the force climbs well above where it started
  /// and above the band (a wall ahead), so a step cannot run into a jam.
  void issue_step(Vec2 d_m, double f_start_n) noexcept;

  Core& core_;
  StepwiseState state_;
};

}  // namespace contourd::tracker::detail
