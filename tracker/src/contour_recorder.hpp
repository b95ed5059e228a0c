#pragma once
// Contour recorder: a contact point from the measured joints and force (compliance compensation,
// friction tilt, tip radius), the points skipped at a vertex, the path length, and the two ends
// of a trace: the stop circle re-entered (closed) or a point / path limit reached.
#include <cstdint>

#include "contourd/tracker/contour.hpp"
#include "contourd/tracker/params.hpp"

namespace contourd::tracker::detail {

/// A turn of the contact normal between two steps above this marks a corner.
constexpr double kVertexTurnRad = 0.25;

/// What a point is recorded from.
struct RecordInput {
  Vec2 f_table_n;  ///< bias-corrected table force
  Vec2 tip_xy_m;   ///< FK of the measured joints
  /// The loaded tip's offset from tip_xy_m under the probe's force (-f_table_n): C(q) F and the
  /// dead bands, Kinematics::deflection_xy at the measured joints.
  Vec2 deflection_m;
  const JointVector* q_rad = nullptr;  ///< the measured joints
  double t_s = 0.0;                    ///< since the trace started
  double mu = 0.0;                     ///< current friction estimate
};

enum class RecordOutcome : std::uint8_t {
  kSkipped,     ///< the normal swung (a vertex): no point
  kRecorded,    ///< point() holds the new point
  kClosed,      ///< recorded, and the stop circle was re-entered
  kPointLimit,  ///< recorded, and max_points is reached without closing
  kPathLimit,   ///< recorded, and max_path_length_m is reached without closing
};

struct RecordResult {
  RecordOutcome outcome = RecordOutcome::kSkipped;
  Vec2 c_m;   ///< compensated tip centre
  Vec2 u;     ///< unit direction of the table force
  Vec2 n_in;  ///< inward normal used (also when skipped)
};

/// RT-safe: noexcept, no allocation.
class ContourRecorder {
 public:
  void reset() noexcept { *this = {}; }
  /// Records (or skips) a contact point; see RecordOutcome.
  [[nodiscard]] RecordResult record(const RecordInput& in, const TrackerParams& p,
                                    double tip_radius_m) noexcept;
  /// Clears the "recorded this tick" flag.
  void clear_recorded() noexcept { point_recorded_ = false; }

  [[nodiscard]] bool point_recorded() const noexcept { return point_recorded_; }
  [[nodiscard]] const ContourPoint& point() const noexcept { return point_; }
  [[nodiscard]] std::uint32_t points() const noexcept { return points_; }
  [[nodiscard]] double path_length_m() const noexcept { return path_length_m_; }
  [[nodiscard]] double distance_to_start_m() const noexcept { return dist_to_start_m_; }
  [[nodiscard]] bool closed() const noexcept { return closed_; }
  /// The stop circle is armed: the probe went stop_arm_distance_m from the first point.
  [[nodiscard]] bool armed() const noexcept { return armed_; }
  /// Compensated tip centre of the last point recorded or skipped.
  [[nodiscard]] Vec2 last_centre_m() const noexcept { return last_rec_c_m_; }

 private:
  Vec2 u_prev_;  ///< force direction of the previous point
  std::uint32_t points_ = 0;
  double path_length_m_ = 0.0;
  Vec2 first_point_m_;
  Vec2 last_point_m_;
  Vec2 last_rec_c_m_;
  bool armed_ = false;
  bool closed_ = false;
  double dist_to_start_m_ = 0.0;
  bool point_recorded_ = false;
  ContourPoint point_;
};

}  // namespace contourd::tracker::detail
