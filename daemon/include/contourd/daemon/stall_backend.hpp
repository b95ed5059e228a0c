#pragma once
/// @file
/// A test backend: wraps a lock-step backend and stalls the tracker thread once, inside
/// advance(), so tests can watch the systemd watchdog withhold its pings. contourd wraps its
/// backend in it when CONTOURD_DEBUG_STALL_TRACKER=AFTER_S:FOR_S is set.

#include <memory>
#include <optional>
#include <string>

#include "contourd/drivers/device.hpp"

namespace contourd::daemon {

struct StallPlan {
  double after_s = 0.0;  ///< wall time from the first advance() to the stall
  double for_s = 0.0;    ///< how long the tracker thread sleeps
};

/// Parses "AFTER_S:FOR_S"; nullopt if it is not two numbers with FOR_S > 0.
std::optional<StallPlan> parse_stall_plan(const std::string& text);

/// Forwards everything to `inner`; its advance() sleeps `plan.for_s` once, `plan.after_s` after
/// its first call. Only lock-step backends are advanced, so only they can be stalled.
std::unique_ptr<drivers::Backend> make_stalling_backend(std::unique_ptr<drivers::Backend> inner,
                                                        StallPlan plan);

}  // namespace contourd::daemon
