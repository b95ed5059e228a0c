#include "contourd/part/contour_csv.hpp"

#include <charconv>
#include <cmath>
#include <fstream>
#include <sstream>
#include <stdexcept>

namespace contourd::sim {
namespace {

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r'))
    s.remove_suffix(1);
  return s;
}

std::vector<std::string_view> split(std::string_view line) {
  std::vector<std::string_view> out;
  std::size_t start = 0;
  for (;;) {
    const std::size_t comma = line.find(',', start);
    out.push_back(trim(line.substr(
        start, comma == std::string_view::npos ? std::string_view::npos : comma - start)));
    if (comma == std::string_view::npos) break;
    start = comma + 1;
  }
  return out;
}

[[noreturn]] void fail(std::string_view source, std::size_t line, const std::string& what) {
  throw std::invalid_argument(std::string(source) + ":" + std::to_string(line) + ": " + what);
}

}  // namespace

std::vector<tracker::Vec2> parse_contour_csv(std::string_view text, std::string_view source_name,
                                             std::string_view x_column, std::string_view y_column) {
  std::vector<tracker::Vec2> points;
  std::size_t line_no = 0, fields = 0, ix = 0, iy = 0;
  bool have_header = false;
  std::size_t pos = 0;
  while (pos < text.size()) {
    std::size_t end = text.find('\n', pos);
    if (end == std::string_view::npos) end = text.size();
    const std::string_view line = trim(text.substr(pos, end - pos));
    pos = end + 1;
    ++line_no;
    if (line.empty() || line.front() == '#') continue;
    const auto cells = split(line);
    if (!have_header) {
      bool fx = false, fy = false;
      for (std::size_t i = 0; i < cells.size(); ++i) {
        if (cells[i] == x_column) {
          ix = i;
          fx = true;
        }
        if (cells[i] == y_column) {
          iy = i;
          fy = true;
        }
      }
      if (!fx || !fy)
        fail(source_name, line_no,
             "header has no column \"" + std::string(fx ? y_column : x_column) +
                 "\" (expected seq,t_s,x_mm,y_mm,raw_x_mm,raw_y_mm,...)");
      fields = cells.size();
      have_header = true;
      continue;
    }
    if (cells.size() != fields)
      fail(source_name, line_no,
           "expected " + std::to_string(fields) + " fields, got " + std::to_string(cells.size()));
    double v[2] = {0.0, 0.0};
    const std::size_t idx[2] = {ix, iy};
    for (int k = 0; k < 2; ++k) {
      const std::string_view cell = cells[idx[k]];
      const auto r = std::from_chars(cell.data(), cell.data() + cell.size(), v[k]);
      if (r.ec != std::errc() || r.ptr != cell.data() + cell.size() || !std::isfinite(v[k]))
        fail(source_name, line_no,
             "field \"" + std::string(k == 0 ? x_column : y_column) +
                 "\" is not a finite number: \"" + std::string(cell) + "\"");
    }
    points.push_back({v[0] * 1e-3, v[1] * 1e-3});
  }
  if (!have_header) fail(source_name, line_no, "no header line (the file is empty)");
  return points;
}

std::vector<tracker::Vec2> load_contour_csv(const std::filesystem::path& path,
                                            std::string_view x_column, std::string_view y_column) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error(path.string() + ": cannot open contour file");
  std::ostringstream text;
  text << in.rdbuf();
  return parse_contour_csv(text.str(), path.string(), x_column, y_column);
}

}  // namespace contourd::sim
