#include "contourd/fit/rigid_fit.hpp"

#include <stdexcept>

namespace contourd::fit {

FitResult fit_rigid(const Outline&, std::span<const Vec2>, const Pose2& initial,
                    const FitOptions&) {
  FitResult r;
  r.pose = initial;
  return r;
}

void outline_determined(const Outline&, const Pose2&, bool determined[3]) {
  determined[0] = determined[1] = determined[2] = true;
}

}  // namespace contourd::fit
