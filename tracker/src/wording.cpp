#include "contourd/tracker/wording.hpp"

#include <cstdio>
#include <numbers>

namespace contourd::tracker {
namespace {
constexpr double kMm = 1000.0;
constexpr double kMs = 1000.0;
/// As the state machine once computed it, so the rounding stays the same.
double deg(double rad) noexcept { return rad * 180.0 / std::numbers::pi; }
}  // namespace

std::size_t word_transition(const Transition& t, char* buf, std::size_t size) noexcept {
  const double* v = t.value;
  const unsigned n0 = t.count[0], n1 = t.count[1];
  const char* mode = t.mode == Mode::kStepwise ? "stepwise" : "continuous";
  int len = 0;
  switch (t.code) {
    case TransitionCode::kNone:
      len = std::snprintf(buf, size, "%s", "");
      break;
    case TransitionCode::kInitialise:
      len = std::snprintf(buf, size,
                          "initialise: rising to the safe height, then to the start (%.1f, %.1f) "
                          "mm",
                          v[0] * kMm, v[1] * kMm);
      break;
    case TransitionCode::kInitialiseSearch:
      len = std::snprintf(buf, size,
                          "initialise: rising to the safe height, then searching %u lines along "
                          "%.0f deg",
                          n0, deg(v[0]));
      break;
    case TransitionCode::kApproach:
      len = std::snprintf(buf, size,
                          "approach: bias (%.3f, %.3f) N, noise sigma %.4f N over %u samples; %s "
                          "approach along %.0f deg",
                          v[0], v[1], v[2], n0, mode, deg(v[3]));
      break;
    case TransitionCode::kStartBlocked:
      len = std::snprintf(buf, size,
                          "start blocked: the force changed by %.2f N (> f_contact_min %.2f N) "
                          "when the probe came down at the start (%.1f, %.1f) mm: it touches the "
                          "part there; give a start point clear of the part",
                          v[0], v[1], v[2] * kMm, v[3] * kMm);
      break;
    case TransitionCode::kNoise:
      len = std::snprintf(buf, size,
                          "noise: f_contact_min %.3g N is not above %.1f x sigma = %.3g N (sigma "
                          "%.4f N); raise f_contact_min_n",
                          v[0], v[1], v[1] * v[2], v[2]);
      break;
    case TransitionCode::kContact:
      len = std::snprintf(buf, size, "contact at |F| = %.2f N after %.1f mm", v[0], v[1] * kMm);
      break;
    case TransitionCode::kContactSearch:
      len = std::snprintf(buf, size,
                          "contact at |F| = %.2f N after %.1f mm (search) on line %u of %u", v[0],
                          v[1] * kMm, n0, n1);
      break;
    case TransitionCode::kApproachFailed:
      len = std::snprintf(buf, size,
                          "approach failed: no contact within approach_max_distance %.0f mm (|F| "
                          "= %.2f N < f_contact_min %.2f N), retreating",
                          v[0] * kMm, v[1], v[2]);
      break;
    case TransitionCode::kApproachFailedSearch:
      len = std::snprintf(buf, size,
                          "approach failed: no contact on any of %u search lines (|F| stayed "
                          "below f_contact_min %.2f N), retreating",
                          n0, v[0]);
      break;
    case TransitionCode::kTraceBegins:
      len = std::snprintf(buf, size,
                          "trace: |F| = %.2f N in the band (%.2f, %.2f) N after %u acquire moves; "
                          "first point (%.2f, %.2f) mm, %s %s",
                          v[0], v[1], v[2], n0, v[3] * kMm, v[4] * kMm, mode,
                          t.direction == Direction::kCw ? "cw" : "ccw");
      break;
    case TransitionCode::kAcquireFailed:
      len = std::snprintf(buf, size,
                          "acquire: |F| = %.2f N still outside the band (%.2f, %.2f) N after %u "
                          "moves, backing off",
                          v[0], v[1], v[2], n0);
      break;
    case TransitionCode::kClosed:
      len = std::snprintf(buf, size,
                          "closed: re-entered the stop circle (%.1f mm from the start, radius "
                          "%.1f mm) after %.1f mm and %u points",
                          v[0] * kMm, v[1] * kMm, v[2] * kMm, n0);
      break;
    case TransitionCode::kPointLimit:
      len = std::snprintf(buf, size, "limit: %u points (max_points) without closing, backing off",
                          n0);
      break;
    case TransitionCode::kPathLimit:
      len = std::snprintf(buf, size,
                          "limit: path %.0f mm >= max_path_length_m %.0f mm without closing, "
                          "backing off",
                          v[0] * kMm, v[1] * kMm);
      break;
    case TransitionCode::kLostContact:
      len = std::snprintf(buf, size,
                          "lost contact: |F| = %.2f N < f_contact_min %.2f N after %u bisections "
                          "(max_bisections), backing off",
                          v[0], v[1], n0);
      break;
    case TransitionCode::kRetreatClosed:
      len = std::snprintf(buf, size,
                          "retreat: contour closed with %u points; backing off %.1f mm along -n "
                          "and rising",
                          n0, v[0] * kMm);
      break;
    case TransitionCode::kDone:
      len = std::snprintf(buf, size, "done: retreated to the safe height (%u points, %s)", n0,
                          t.flag ? "closed" : "not closed");
      break;
    case TransitionCode::kFaultBackedOff:
      if (!t.flag) {
        len = std::snprintf(buf, size,
                            "fault %s: backed off and at the safe height; reset_fault() to leave",
                            to_string(t.fault));
      } else if (v[2] > v[3] - 0.001) {
        len = std::snprintf(buf, size,
                            "fault %s: joint %u of %u held where it stalled; the others backed off "
                            "%.1f of %.1f mm along the force and rose to the safe height (%.0f "
                            "mm); reset_fault() to leave",
                            to_string(t.fault), n0 + 1, n1, v[0] * kMm, v[1] * kMm, v[2] * kMm);
      } else {
        len = std::snprintf(buf, size,
                            "fault %s: joint %u of %u held where it stalled; the others backed off "
                            "%.1f of %.1f mm along the force and rose only to %.0f mm (safe %.0f "
                            "mm), holding; reset_fault() to leave",
                            to_string(t.fault), n0 + 1, n1, v[0] * kMm, v[1] * kMm, v[2] * kMm,
                            v[3] * kMm);
      }
      break;
    case TransitionCode::kReplay:
      len = std::snprintf(buf, size,
                          "replay: rising to the safe height; plan of %u set-points, %.1f s, "
                          "%.0f mm",
                          n0, v[0], v[1] * kMm);
      break;
    case TransitionCode::kReplayDone:
      len = std::snprintf(buf, size, "replay done: %u set-points in %.2f s; retreating", n0, v[0]);
      break;
    case TransitionCode::kHoming:
      len = std::snprintf(buf, size, "%s",
                          "homing: rising to the safe height, then to the home pose");
      break;
    case TransitionCode::kHomed:
      len = std::snprintf(buf, size, "%s", "idle: at the home pose");
      break;
    case TransitionCode::kArmFault:
      len = std::snprintf(buf, size,
                          "arm: the arm driver reports a fault in %s; holding the measured "
                          "position",
                          to_string(t.phase));
      break;
    case TransitionCode::kAbortHoming:
      len = std::snprintf(buf, size, "%s", "abort: homing stopped; holding");
      break;
    case TransitionCode::kAbort:
      len =
          std::snprintf(buf, size, "abort: %s stopped by request, retreating", to_string(t.phase));
      break;
    case TransitionCode::kSensorRange:
      len = std::snprintf(buf, size,
                          "sensor range: reading (%.3g, %.3g) N is not finite or beyond "
                          "f_sensor_range_n %.0f N, backing off",
                          v[0], v[1], v[2]);
      break;
    case TransitionCode::kSensorStale:
      if (n0 != 0) {
        len = std::snprintf(buf, size,
                            "sensor stale: the force sensor's device is in fault (its driver "
                            "reports it; last fresh sample %.0f ms ago), backing off",
                            v[0] * kMs);
        break;
      }
      len = std::snprintf(buf, size,
                          "sensor stale: no new %sforce sample for %.0f ms (sensor_stale_s %.0f "
                          "ms), backing off",
                          t.flag ? "" : "valid ", v[0] * kMs, v[1] * kMs);
      break;
    case TransitionCode::kReplayForce:
      len = std::snprintf(buf, size,
                          "replay force: |F| = %.2f N > f_abort %.1f N at %.0f %% of the plan, "
                          "backing off",
                          v[0], v[1], v[2] * 100.0);
      break;
    case TransitionCode::kJam:
      len = std::snprintf(buf, size, "jam: |F| = %.1f N > f_jam %.0f N, backing off", v[0], v[1]);
      break;
    case TransitionCode::kSafetyForce:
      len = std::snprintf(buf, size,
                          "safety force: |F| = %.1f N > the cell's f_safety_n %.0f N ([safety]) "
                          "during %s; stopped, backing off along the force (%.1f, %.1f) N",
                          v[0], v[1], to_string(t.phase), v[2], v[3]);
      break;
    case TransitionCode::kDurationTimeout:
      len = std::snprintf(buf, size,
                          "timeout: trace running %.0f s > max_duration_s %.0f s, backing off",
                          v[0], v[1]);
      break;
    case TransitionCode::kMoveTimeout:
      len = std::snprintf(buf, size,
                          t.flag ? "timeout: move not completed within move_timeout_s %.2f s "
                                   "(joint %u error %.5f rad > %.5f rad) during the safe stop: "
                                   "that joint held where it is, the others go on"
                                 : "timeout: move not completed within move_timeout_s %.2f s "
                                   "(joint %u error %.5f rad > %.5f rad), backing off",
                          v[0], n0 + 1, v[1], v[2]);
      break;
    case TransitionCode::kWorkspace:
      len = std::snprintf(buf, size,
                          "workspace: target (%.1f, %.1f, %.1f) mm unreachable or outside the "
                          "joint limits; holding",
                          v[0] * kMm, v[1] * kMm, v[2] * kMm);
      break;
    case TransitionCode::kEStop:
      len =
          std::snprintf(buf, size, "estop: emergency stop, holding the measured position (was %s)",
                        to_string(t.phase));
      break;
    case TransitionCode::kFaultReset:
      len = std::snprintf(buf, size, "idle: fault %s reset", to_string(t.fault));
      break;
    case TransitionCode::kFollowingError:
      if (t.flag) {
        len = std::snprintf(buf, size,
                            "jam: joint %u of %u following error %.3f deg > %.3f deg "
                            "(move_tolerance_rad) for move_timeout_s %.2f s: its motor stalled, "
                            "backing off",
                            n0 + 1, n1, deg(v[0]), deg(v[1]), v[2]);
      } else {
        len = std::snprintf(buf, size,
                            "jam: joint %u of %u following error %.3f deg > %.3f deg "
                            "(following_error_max_rad): its motor stalled, backing off",
                            n0 + 1, n1, deg(v[0]), deg(v[1]));
      }
      break;
    case TransitionCode::kPartSlid:
      len = std::snprintf(buf, size,
                          "part moved: the probe advanced %.2f mm into the part (> "
                          "part_moved_advance_m %.2f mm) at (%.1f, %.1f) mm, so the part slides "
                          "when pushed; clamp it, backing off",
                          v[2] * kMm, v[3] * kMm, v[0] * kMm, v[1] * kMm);
      break;
    case TransitionCode::kClosureMissed:
      len = std::snprintf(buf, size,
                          "part moved: the trace came back past its start at (%.1f, %.1f) mm, "
                          "%.1f mm from the first point (stop circle %.1f mm), so the part moved "
                          "during the trace; backing off",
                          v[0] * kMm, v[1] * kMm, v[2] * kMm, v[3] * kMm);
      break;
    case TransitionCode::kBiasDrift:
      len = std::snprintf(buf, size,
                          "bias drift: the force bias moved %.3f N in %.0f s (> contact margin "
                          "%.3f N = f_contact_min - noise_k_sigma x sigma), so contact could be "
                          "read or lost by drift alone; using the fresh bias (%.3f, %.3f) N; let "
                          "the sensor warm up or calibrate it",
                          v[0], v[2], v[1], v[3], v[4]);
      break;
    case TransitionCode::kTouch:
      len = std::snprintf(buf, size,
                          "touch: rising to the safe height, then to (%.1f, %.1f) mm%s; touching "
                          "along %.0f deg at %.1f mm/s for up to %.1f mm",
                          v[0] * kMm, v[1] * kMm, t.flag ? " to measure the bias" : "", deg(v[2]),
                          v[4] * kMm, v[3] * kMm);
      break;
    case TransitionCode::kTouchApproach:
      len = std::snprintf(buf, size,
                          "touch: bias (%.3f, %.3f) N, noise sigma %.4f N %s; moving along %.0f "
                          "deg",
                          v[0], v[1], v[2], t.flag ? "measured" : "kept from before", deg(v[3]));
      break;
    case TransitionCode::kTouchContact:
      len = std::snprintf(buf, size, "touch: contact at |F| = %.2f N after %.2f mm, stopped", v[0],
                          v[1] * kMm);
      break;
    case TransitionCode::kTouchDone:
      len = std::snprintf(buf, size,
                          "touch done: contact point (%.3f, %.3f) mm at |F| = %.2f N after %.2f "
                          "mm; backed off %.1f mm",
                          v[0] * kMm, v[1] * kMm, v[2], v[3] * kMm, v[4] * kMm);
      break;
    case TransitionCode::kTouchMissed:
      len = std::snprintf(buf, size,
                          "touch missed: no contact within travel_max %.1f mm (|F| %.2f N < "
                          "f_contact_min %.2f N), back at the start (%.1f, %.1f) mm: the part is "
                          "not where expected",
                          v[0] * kMm, v[1], v[2], v[3] * kMm, v[4] * kMm);
      break;
    case TransitionCode::kTouchBlocked:
      len = std::snprintf(buf, size,
                          "touch blocked: |F| = %.2f N > f_contact_min %.2f N on the way to the "
                          "start, stopped at (%.1f, %.1f, %.1f) mm, backing off and rising: the "
                          "part is not where expected",
                          v[0], v[1], v[2] * kMm, v[3] * kMm, v[4] * kMm);
      break;
    case TransitionCode::kImpactReflex:
      len = std::snprintf(buf, size,
                          "impact: |F| = %.1f N > f_jam %.0f N at (%.1f, %.1f) mm; stepped back "
                          "%.2f mm along the force and stopped, going on slowly once in the band "
                          "(reflex %u of %u)",
                          v[0], v[1], v[3] * kMm, v[4] * kMm, v[2] * kMm, t.count[0], t.count[1]);
      break;
    case TransitionCode::kOutsideBox: {
      const char* edge = to_string(static_cast<BoxEdge>(n0 <= 6 ? n0 : 0));
      if (t.flag) {
        len = std::snprintf(buf, size,
                            "outside the cell's workspace box: the measured tip (%.1f, %.1f, "
                            "%.1f) mm is %.1f mm beyond [safety] %s = %.3f m, farther than "
                            "commanded (pushed, or not following) during %s; holding",
                            v[0] * kMm, v[1] * kMm, v[2] * kMm, v[4] * kMm, edge, v[3],
                            to_string(t.phase));
      } else {
        len = std::snprintf(
            buf, size,
            "outside the cell's workspace box: tip (%.1f, %.1f, %.1f) mm beyond "
            "[safety] %s = %.3f m (by %.3f mm) during %s; not sent, holding the "
            "last command inside, %s",
            v[0] * kMm, v[1] * kMm, v[2] * kMm, edge, v[3], v[4] * kMm, to_string(t.phase),
            t.phase == Phase::kRetreat || t.phase == Phase::kHoming || t.phase == Phase::kIdle ||
                    t.phase == Phase::kDone || t.phase == Phase::kFault
                ? "stopped there"
                : "backing off and rising inside the box");
      }
      break;
    }
    case TransitionCode::kSensorFrozen:
      len = std::snprintf(buf, size,
                          "sensor stale: the readings have not changed for %.0f ms "
                          "(sensor_frozen_s %.0f ms) while the arm moved %.1f mm in contact at "
                          "|F| = %.2f N: frozen, backing off",
                          v[0] * kMs, v[1] * kMs, v[2] * kMm, v[4]);
      break;
  }
  return len > 0 ? static_cast<std::size_t>(len) : 0;
}

std::string word_transition(const Transition& t) {
  char buf[256];
  const std::size_t len = word_transition(t, buf, sizeof buf);
  if (len < sizeof buf) return std::string(buf, len);
  std::string text(len, '\0');
  (void)word_transition(t, text.data(), len + 1);
  return text;
}

}  // namespace contourd::tracker
