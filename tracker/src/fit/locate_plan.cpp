#include "contourd/fit/locate_plan.hpp"

#include <stdexcept>
#include <utility>

namespace contourd::fit {

LocatePlanner::LocatePlanner(Outline reference, const LocateOptions& options)
    : reference_(std::move(reference)), options_(options) {}

std::optional<PlannedTouch> LocatePlanner::next() { return std::nullopt; }

void LocatePlanner::add(bool, Vec2) {}

const LocateResult& LocatePlanner::result() const { return result_; }

const std::vector<Vec2>& LocatePlanner::contacts() const { return contacts_; }

}  // namespace contourd::fit
