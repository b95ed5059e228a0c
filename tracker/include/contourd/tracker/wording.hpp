#pragma once
/// @file
/// Words a tracker Transition as the one-line English sentence logs and clients show. Target
/// contourd::tracker_wording: the tracker itself never calls it; the daemon, the simulator and
/// the tests word its events where the text is needed.

#include <cstddef>
#include <string>

#include "contourd/tracker/tracker.hpp"

namespace contourd::tracker {

/// Writes the sentence for `t` into `buf` (NUL-terminated, truncated to `size`); returns its
/// length before truncation. RT-safe: noexcept, no allocation.
std::size_t word_transition(const Transition& t, char* buf, std::size_t size) noexcept;

/// The sentence for `t`, whole (kNone words as ""). Allocates: not for the tracker thread.
std::string word_transition(const Transition& t);

}  // namespace contourd::tracker
