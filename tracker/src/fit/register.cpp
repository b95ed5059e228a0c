#include "contourd/fit/register.hpp"

#include <stdexcept>

namespace contourd::fit {

Registration register_outline(const Outline&, std::span<const Vec2>, const Pose2&,
                              const RegisterOptions&) {
  throw std::logic_error("register_outline: not implemented yet");
}

}  // namespace contourd::fit
