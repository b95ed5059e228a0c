#include "contourd/fit/compare.hpp"

#include <stdexcept>

namespace contourd::fit {

Comparison compare_outlines(const Outline&, const Outline&, double) {
  throw std::logic_error("compare_outlines: not implemented yet");
}

}  // namespace contourd::fit
