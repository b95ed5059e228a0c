#pragma once
/// @file
/// Words a tracker Transition as the one-line English sentence logs and clients show.

#include <cstddef>

#include "contourd/tracker/tracker.hpp"

namespace contourd::tracker {

/// Writes the sentence for `t` into `buf` (NUL-terminated, truncated to `size`); returns its
/// length before truncation. RT-safe: noexcept, no allocation.
std::size_t word_transition(const Transition& t, char* buf, std::size_t size) noexcept;

}  // namespace contourd::tracker
