#pragma once
/// @file
/// What the daemon says about the tracker, as a value until a thread that may allocate words it.
/// The tracker thread stores a TrackerNote (trivially copyable, no allocation) in the events,
/// the status, the contour's end record; the I/O and store threads turn it into text.

#include <cstdint>
#include <string>
#include <type_traits>

#include "contourd/tracker/tracker.hpp"

namespace contourd::daemon {

struct TrackerNote {
  enum class Kind : std::uint8_t {
    kNone,         ///< nothing to say: words as ""
    kTransition,   ///< `transition` says it (a kNone transition words as "")
    kShutdown,     ///< contourd stopped during the trace, which retreated safely
    kClientAbort,  ///< a client aborted the trace
    kStoreFault,   ///< the store could not write: the trace retreated
    kLeaseLost,    ///< the lease holder vanished mid-motion past the grace: aborted
  };
  Kind kind = Kind::kNone;
  tracker::Transition transition;

  [[nodiscard]] static TrackerNote of(const tracker::Transition& t) noexcept {
    return {Kind::kTransition, t};
  }
  [[nodiscard]] static TrackerNote of(Kind k) noexcept { return {k, {}}; }
};
static_assert(std::is_trivially_copyable_v<TrackerNote>);

/// The note as the sentence clients and the contour store show.
[[nodiscard]] std::string word(const TrackerNote& note);

}  // namespace contourd::daemon
