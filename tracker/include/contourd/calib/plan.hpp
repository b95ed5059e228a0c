#pragma once
/// @file
/// The touch plan of a calibration: from the artefact's solids (table frame, counter-clockwise)
/// and the arm, where to touch, from where, in which order, and which moves between touches may
/// stay low. Pure: no I/O, no tracker; the daemon makes the touches.
///
/// A solid without a long straight edge (a disc) is touched from `directions_per_solid`
/// directions evenly round its centroid; a solid with long straight edges (a bar) is touched at
/// `points_per_edge` points spread along each of them. Every touch starts `standoff_m` out from
/// the expected contact along the outward normal and runs in along it. A touch whose start,
/// contact or the point above the start the arm cannot reach (Kinematics::inverse with the probe
/// vertical) is left out and said why. Solids are visited nearest first; the touches of one solid
/// go round it in turn, starting with the one nearest to where the arm comes from.

#include <cstddef>
#include <span>
#include <string>
#include <vector>

#include "contourd/tracker/kinematics.hpp"
#include "contourd/tracker/types.hpp"

namespace contourd::calib {

using tracker::Vec2;

struct PlanOptions {
  std::size_t directions_per_solid = 8;  ///< touches round a solid without a long edge
  std::size_t points_per_edge = 4;       ///< touches along each long straight edge
  double edge_min_m = 0.030;             ///< an edge at least this long is touched along it
  double standoff_m = 0.005;    ///< start: this far from the expected contact (tip surface to wall)
  double overtravel_m = 0.004;  ///< the search runs this far past the expected contact
  double free_margin_m = 0.002;     ///< the last this much before the contact at the touch speed
  double tracing_height_m = 0.010;  ///< tip-centre height of the touches (reachability)
  double safe_height_m = 0.060;     ///< tip-centre height of the moves above the solids
  double low_clearance_m = 0.002;   ///< a low move keeps the tip this far clear of every solid
  double backoff_m = 0.004;  ///< where a touch ends: this far out from its contact (the back-off)
};

struct PlannedTouch {
  std::size_t solid = 0;  ///< index into the solids given
  Vec2 contact_m;         ///< the expected contact point on the solid's boundary
  Vec2 normal;            ///< the solid's outward unit normal there
  Vec2 start_m;           ///< tip-centre start at tracing height
  Vec2 direction;         ///< unit approach direction (-normal)
  double travel_max_m = 0.0;
  double free_m = 0.0;  ///< no contact expected before this along the line
  /// The straight line from where the previous touch ends (backoff_m out from its contact) to
  /// this start keeps clear of every solid: the move may stay at tracing height. Never across
  /// solids: between two solids the arm rises.
  bool low_from_previous = false;
};

struct TouchPlan {
  std::vector<PlannedTouch> touches;   ///< in the order to make them
  std::vector<std::size_t> per_solid;  ///< touches planned on each solid
  std::vector<std::string> left_out;   ///< a touch the arm cannot make, and why
};

/// Plans the touches. `from_m`: where the tip stands now (table frame).
/// @throws std::invalid_argument naming the option or solid at fault (no solids, a solid with
/// fewer than 3 vertices, directions_per_solid or points_per_edge 0, a non-positive or
/// non-finite distance).
TouchPlan plan_touches(const tracker::Kinematics& arm, std::span<const std::vector<Vec2>> solids_m,
                       Vec2 from_m, const PlanOptions& options = {});

/// True if the segment a-b keeps at least `clearance_m` plus the tip radius `tip_radius_m` from
/// every solid (the tip centre moves along it).
bool clear_between(std::span<const std::vector<Vec2>> solids_m, Vec2 a_m, Vec2 b_m,
                   double tip_radius_m, double clearance_m) noexcept;

}  // namespace contourd::calib
