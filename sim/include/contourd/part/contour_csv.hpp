#pragma once
/// @file
/// Reading the project's contour export (CSV: `seq,t_s,x_mm,y_mm,raw_x_mm,raw_y_mm,fx_n,fy_n,
/// q1_rad,...`) for scoring against the true outline.

#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

#include "contourd/tracker/types.hpp"

namespace contourd::sim {

/// Points of a contour export, metres, table frame, in file order.
/// `x_column`/`y_column` name the columns to read (millimetres): "x_mm"/"y_mm" for the
/// compensated points, "raw_x_mm"/"raw_y_mm" for the raw ones. Blank lines and lines starting
/// with '#' are skipped; the first other line is the header.
/// @throws std::invalid_argument "SOURCE:LINE: problem" for a missing header or column, a row
/// with the wrong number of fields, or a field that is not a finite number.
std::vector<tracker::Vec2> parse_contour_csv(std::string_view text, std::string_view source_name,
                                             std::string_view x_column = "x_mm",
                                             std::string_view y_column = "y_mm");

/// parse_contour_csv() of a file. @throws std::runtime_error if it cannot be read.
std::vector<tracker::Vec2> load_contour_csv(const std::filesystem::path& path,
                                            std::string_view x_column = "x_mm",
                                            std::string_view y_column = "y_mm");

}  // namespace contourd::sim
