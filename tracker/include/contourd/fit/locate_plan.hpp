#pragma once
/// @file
/// The touch plan and stopping rule of locating a placed part against a stored reference
/// outline: which touches to make, when the pose is known well enough, and the verdict. Pure
/// (no time, no tracker); the caller makes each touch and hands the result back.

#include <array>
#include <cstddef>
#include <numbers>
#include <optional>
#include <utility>
#include <vector>

#include "contourd/fit/outline.hpp"
#include "contourd/fit/rigid_fit.hpp"

namespace contourd::fit {

struct PlannedTouch {
  Vec2 start_m;         ///< tip-centre start (outside the part, standoff from the expected contact)
  Vec2 direction;       ///< unit, into the part (minus the expected outward normal)
  double travel_max_m;  ///< standoff + search distance beyond the expected contact
  Vec2 expected_m;      ///< where the contact is expected (on the moved reference)
  double s_m;           ///< arc length on the reference
  /// Along the line from the start, no contact within 3 sigma plus a margin up to here: the
  /// tracker may run it fast (still guarded).
  double free_m = 0.0;
  /// Up to here a margin before the expected contact; beyond it the touch speed.
  double slow_from_m = 0.0;
};

struct LocateOptions {
  int touches_max = 8;
  double sigma_xy_max_m = 3e-5;  ///< stop when sigma x, y are below ...
  double sigma_theta_max_rad = 0.03 * std::numbers::pi / 180.0;  ///< ... and sigma theta below
  double min_gain = 0.1;         ///< stop when another touch reduces sigma by less than a tenth
  double residual_max_m = 3e-4;  ///< above: not this part (refused)
  double standoff_m = 0.008;     ///< start this far outside the expected contact
  double search_m = 0.030;       ///< travel beyond the expected contact before a miss
  double tip_radius_m = 0.002;   ///< the tip cannot reach into concave corners tighter than it
  Pose2 near;                    ///< expected pose (default identity)
  double near_sigma_xy_m = 0.030, near_sigma_theta_rad = 0.35;  ///< how rough the placement is
  double measurement_sigma_m = 2e-5;
};

struct LocateResult {
  enum class Verdict { kLocated, kNotThisPart, kMissed, kTooFewTouches };
  Verdict verdict = Verdict::kTooFewTouches;
  FitResult fit;  ///< pose, sigma, determined, residuals of all touches
  /// Equally good poses (a symmetric outline), nearest first; the pose taken is not among them.
  std::vector<Pose2> alternatives;
  std::size_t worst_touch = 0;  ///< for the refusal message
};

/// The touch plan and the stopping rule; pure (no time, no tracker).
class LocatePlanner {
 public:
  /// @throws std::invalid_argument naming a bad option (touches_max < 3, a non-positive
  /// distance or sigma).
  LocatePlanner(Outline reference, const LocateOptions& options);
  /// The next touch to make, or nullopt when done (then result() holds the verdict).
  std::optional<PlannedTouch> next();
  /// The result of the touch next() asked for: found + contact point (m), or a miss.
  void add(bool found, Vec2 contact_m);
  /// As add(), with the compensated tip centre of the touch: the contact point is then taken
  /// where the moved outline's normal meets the tip, not along the measured force (a touch not
  /// square to the edge sticks and tilts the force by up to atan(mu), which would put the point
  /// r_tip (1 - cos tilt) off the wall).
  void add(bool found, Vec2 contact_m, Vec2 centre_m);
  /// Whether the tip can go straight from a to b at tracing height and keep `margin_m` plus
  /// 3 sigma of the part's pose clear of the expected outline.
  [[nodiscard]] bool clear_between(Vec2 a_m, Vec2 b_m, double margin_m) const;
  [[nodiscard]] const LocateResult& result() const;
  [[nodiscard]] const std::vector<Vec2>& contacts() const;

 private:
  struct Candidate {
    double s_m;
    Vec2 p_m;            // on the reference
    Vec2 n_out;          // outward normal there (over a short chord)
    Vec2 tangent;        // along the points' order
    double clearance_m;  // arc length to the nearest corner
    bool usable;         // the tip can come from far out along the normal and touch it cleanly
  };
  void build_candidates();
  void detect_symmetry();
  void update_estimate();
  void refresh_contacts(const Pose2& pose);
  void add_touch(bool found, Vec2 contact_m, std::optional<Vec2> centre_m);
  /// Covariance of the estimate (x, y, theta; row-major) as the start and path planning uses it.
  [[nodiscard]] std::array<double, 9> planning_covariance() const;
  void finish();
  // The best next candidate and the largest normalised sigma predicted after touching it.
  [[nodiscard]] std::optional<std::pair<std::size_t, double>> choose() const;
  /// LM from a grid of starts over the placement's prior, each with the prior; `polish` then
  /// refits each without it (a fit), else keeps the most probable pose (fewer contacts than
  /// components).
  [[nodiscard]] FitResult global_search(bool polish) const;
  [[nodiscard]] double search_cost(const FitResult& f) const;

  Outline reference_;
  LocateOptions options_;
  std::array<bool, 3> free_{true, true, true};
  int free_count_ = 3;
  int symmetry_k_ = 0;  // 0: none; k: the outline repeats after 360/k degrees about its centroid
  std::vector<Candidate> candidates_;
  std::vector<double> excluded_s_m_;  // where a touch missed
  LocateResult result_;
  std::vector<Vec2> contacts_;
  std::vector<std::optional<Vec2>> centres_;  // the tip centre of each contact, when given
  std::vector<PlannedTouch> made_;            // the touch of each contact
  std::vector<double> contact_s_m_;
  Pose2 estimate_;
  bool have_fit_ = false;
  int touches_ = 0;
  int misses_ = 0;
  std::optional<PlannedTouch> pending_;
  bool done_ = false;
};

}  // namespace contourd::fit
