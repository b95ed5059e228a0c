// Fuzz target: the simulator's cell files (parse_cell: the deviations of a real cell from the
// nominal one), for an arm of 3 or 5 joints (the input's first byte). Invariants: the reader
// accepts or throws std::runtime_error naming the origin; nothing else escapes.

#include <stdexcept>
#include <string>
#include <string_view>

#include "contourd/sim/cell.hpp"
#include "fuzz_target.hpp"

CONTOURD_FUZZ_TARGET(cell_file) {
  if (size == 0) return 0;
  const std::size_t joints = (data[0] & 1) ? 5 : 3;
  const std::string_view text(reinterpret_cast<const char*>(data + 1), size - 1);
  try {
    (void)contourd::sim::parse_cell(text, "fuzz-cell.json", joints);
  } catch (const std::runtime_error& e) {
    CONTOURD_FUZZ_CHECK(std::string_view(e.what()).find("fuzz-cell.json") != std::string::npos);
    return 0;
  }
  ++contourd_fuzz_stats().cells_accepted;
  return 0;
}
