#pragma once
/// @file
/// What `contourctl compare` prints: the stable JSON of a Comparison and an SVG of the two
/// outlines with the reference coloured by the deviation and the features marked.

#include <nlohmann/json.hpp>
#include <ostream>
#include <vector>

#include "contour/v1/api.pb.h"
#include "contourd/clients/export.hpp"

namespace contourd::clients {

/// {"reference_id", "other_id", "rms_mm", "max_out_mm", "max_in_mm", "features": [{"kind",
/// "x_mm", "y_mm", "s_mm", "length_mm", "height_mm"}, ...]}, features largest first.
nlohmann::ordered_json comparison_json(const contour::v1::Comparison& c);

/// The reference (its deviation stations, coloured: red out, blue in, grey within the
/// tolerance) and the other outline (its points in its own frame, moved into the reference's
/// by the inverse of the comparison's alignment), features circled and numbered. Table frame, mm.
void write_comparison_svg(std::ostream& out, const contour::v1::Comparison& c,
                          const std::vector<ExportPoint>& other_points);

}  // namespace contourd::clients
