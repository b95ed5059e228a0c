#include "contourd/daemon/tracker_wording.hpp"

#include "contourd/tracker/wording.hpp"

namespace contourd::daemon {

std::string word(const TrackerNote& note) {
  switch (note.kind) {
    case TrackerNote::Kind::kNone:
      return {};
    case TrackerNote::Kind::kTransition:
      return tracker::word_transition(note.transition);
    case TrackerNote::Kind::kShutdown:
      return "contourd stopped during the trace: retreated safely";
    case TrackerNote::Kind::kClientAbort:
      return "aborted by a client";
    case TrackerNote::Kind::kStoreFault:
      return "the store could not write (disk full or I/O error): retreated; the points are "
             "kept in memory and written once the store accepts them";
    case TrackerNote::Kind::kLeaseLost:
      return "the lease holder's connection was lost and it did not come back within the grace: "
             "aborted, retreated safely";
  }
  return {};
}

}  // namespace contourd::daemon
