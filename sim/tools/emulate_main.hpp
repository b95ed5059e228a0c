#pragma once
// `contour-sim emulate`, the program's command that serves the emulated cell.

#include <span>
#include <string_view>

namespace contourd::sim {

/// `contour-sim emulate ARGS`: parses the arguments, serves until SIGTERM/SIGINT, returns the
/// exit code. Usage text in emulate_usage().
/// @throws std::invalid_argument for a bad argument.
int emulate_main(std::span<const std::string_view> args);
const char* emulate_usage() noexcept;

}  // namespace contourd::sim
