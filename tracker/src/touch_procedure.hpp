#pragma once
// The touch procedure: one guarded touch (Tracker::start_touch) — rise, go above the start,
// descend to the tracing height, measure the bias (as initialise does) if asked, move along the
// direction at the touch speed until eq. 1 holds, stop, settle, read, record the compensated
// contact point, back off. A miss goes back to the start. The way to the start is guarded too:
// a contact there (a start planned clear of a part that is not where expected) stops, backs off
// and rises, and the touch ends blocked instead of pressing on to a jam. Faults are Core's
// (back-off, kFault).
#include "contour_recorder.hpp"
#include "contourd/tracker/tracker.hpp"
#include "core.hpp"

namespace contourd::tracker::detail {

struct TouchState {
  TouchRequest request;
  Vec2 direction{1.0, 0.0};  ///< unit
  bool measure_bias = true;  ///< this touch measures the bias (asked, or none known)
  StartBias start_bias;
  double distance_m = 0.0;  ///< along the direction from the start, set-point
  double speed_m_s = 0.0;
  double t0_s = 0.0;               ///< when the touch began
  double backoff_m = 0.0;          ///< after a contact: the back-off plus the deflection
  int loads = 0;                   ///< moves made to bring the contact to read_force_n
  std::size_t level = 0;           ///< read_forces_n level being loaded to
  int level_moves = 0;             ///< moves made toward it
  Vec2 load_dir{1.0, 0.0};         ///< unit: the direction loads move along (the mean force so far)
  Vec2 load_sum_n;                 ///< sum of the forces read at this contact
  bool rebias_collecting = false;  ///< rebias: settled, samples going in
  Vec3 blocked_at_m;               ///< set-point where a blocked way to the start stopped
  double blocked_force_n = 0.0;    ///< |F| that stopped it
  TouchResult result;
  bool done = false;  ///< the touch ended this tick (kDone)

  void reset() noexcept { *this = {}; }
};

class TouchProcedure {
 public:
  explicit TouchProcedure(Core& core) noexcept : core_(core) {}

  /// Starts a touch (a request touch_request_issue() accepts).
  void begin(const TouchRequest& request) noexcept;
  void run() noexcept;

  /// True on the tick the touch ended in kDone; result() then holds what it found.
  [[nodiscard]] bool done() const noexcept { return state_.done; }
  [[nodiscard]] const TouchResult& result() const noexcept { return state_.result; }
  /// Called once the tick's output is written.
  void clear_done() noexcept { state_.done = false; }

 private:
  [[nodiscard]] Vec3 on_line(double distance_m, double z_m) const noexcept;
  [[nodiscard]] double line_speed_m_s(double distance_m) const noexcept;
  void begin_run(bool measured) noexcept;
  void run_line() noexcept;
  void contact_made(Vec2 f_n) noexcept;
  void read_contact() noexcept;
  /// Loaded readings: with `f_n` the force just averaged, read at the level or move toward it.
  void load_level(Vec2 f_n) noexcept;
  /// The compensated point of the contact now, under the averaged force `f_n`.
  [[nodiscard]] ContourPoint compensated_point(Vec2 f_n) noexcept;
  /// Off the part along the way it came, by the back-off plus the deflection under `f_n`.
  void back_off(Vec2 f_n) noexcept;
  /// After the back-off or the return: re-measure the bias if asked, else finish.
  void after_backoff() noexcept;
  void run_rebias() noexcept;
  /// On the way to the start (transit, descent): a contact there stops the arm, backs it off
  /// along the force and raises it; the touch then ends blocked. True if it did.
  bool stop_if_blocked() noexcept;
  void finish() noexcept;

  Core& core_;
  TouchState state_;
  /// Its own recorder: the contact point is compensated exactly as a trace's points, without
  /// touching the trace's points, path or stop circle.
  ContourRecorder recorder_;
};

}  // namespace contourd::tracker::detail
