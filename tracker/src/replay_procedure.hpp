#pragma once
// The replay and home procedures: following a plan made by plan_replay() (rise, bias, transit,
// descend, blend, follow; in contact mode the follow is ContactReplay's), and moving to the home
// pose (rise, joint move).
#include <cstddef>

#include "contact_replay.hpp"
#include "contourd/tracker/replay.hpp"
#include "core.hpp"

namespace contourd::tracker::detail {

struct ReplayState {
  const ReplayPlan* plan = nullptr;
  std::size_t index = 0;    ///< set-point being followed
  double t0_s = 0.0;        ///< when following began
  double t_follow_s = 0.0;  ///< time along the plan: the ticks' time, capped per tick
  double progress = 0.0;    ///< 0..1

  void reset() noexcept { *this = {}; }
};

class ReplayProcedure {
 public:
  explicit ReplayProcedure(Core& core) noexcept : core_(core), contact_(core) {}
  /// Starts replaying `plan` (non-null, not empty, outlives the replay).
  void begin(const ReplayPlan* plan) noexcept;
  void run() noexcept;
  [[nodiscard]] const ReplayPlan* plan() const noexcept { return state_.plan; }
  [[nodiscard]] double progress() const noexcept { return state_.progress; }

 private:
  Core& core_;
  ReplayState state_;
  ContactReplay contact_;
};

class HomeProcedure {
 public:
  explicit HomeProcedure(Core& core) noexcept : core_(core) {}
  void begin() noexcept;
  void run() noexcept;

 private:
  Core& core_;
};

}  // namespace contourd::tracker::detail
