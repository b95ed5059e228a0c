#include "contourd/clients/compare_report.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <numbers>
#include <string>

namespace contourd::clients {

namespace v1 = contour::v1;
using nlohmann::ordered_json;

ordered_json comparison_json(const v1::Comparison& c) {
  ordered_json j;
  j["reference_id"] = c.reference_id();
  j["other_id"] = c.other_id();
  j["rms_mm"] = c.rms_mm();
  j["max_out_mm"] = c.max_out_mm();
  j["max_in_mm"] = c.max_in_mm();
  ordered_json features = ordered_json::array();
  for (const auto& f : c.features()) {
    features.push_back(ordered_json{{"kind", f.kind() == v1::Feature::KIND_IN ? "in" : "out"},
                                    {"x_mm", f.x_mm()},
                                    {"y_mm", f.y_mm()},
                                    {"s_mm", f.s_mm()},
                                    {"length_mm", f.length_mm()},
                                    {"height_mm", f.height_mm()}});
  }
  j["features"] = std::move(features);
  return j;
}

namespace {

// Red out, blue in, grey within the tolerance; the colour deepens to full at 4 tolerances.
std::string deviation_colour(double d_mm, double tol_mm) {
  if (std::abs(d_mm) <= tol_mm) return "#808080";
  const double k = std::clamp(std::abs(d_mm) / (4.0 * tol_mm), 0.25, 1.0);
  const int other = static_cast<int>(std::lround(200.0 * (1.0 - k)));
  return d_mm > 0 ? fmt::format("#ff{:02x}{:02x}", other, other)
                  : fmt::format("#{:02x}{:02x}ff", other, other);
}

}  // namespace

void write_comparison_svg(std::ostream& out, const v1::Comparison& c,
                          const std::vector<ExportPoint>& other_points) {
  // The other outline into the reference's frame: p = R(-theta) (p' - t).
  const double th = c.alignment().theta_deg() * std::numbers::pi / 180.0;
  const double ct = std::cos(th), st = std::sin(th);
  std::vector<std::pair<double, double>> other;
  for (const auto& p : other_points) {
    const double dx = p.x_mm - c.alignment().x_mm(), dy = p.y_mm - c.alignment().y_mm();
    other.emplace_back(ct * dx + st * dy, -st * dx + ct * dy);
  }
  double x0 = INFINITY, y0 = INFINITY, x1 = -INFINITY, y1 = -INFINITY;
  const auto grow = [&](double x, double y) {
    x0 = std::min(x0, x);
    y0 = std::min(y0, y);
    x1 = std::max(x1, x);
    y1 = std::max(y1, y);
  };
  for (const auto& d : c.deviations()) grow(d.x_mm(), d.y_mm());
  for (const auto& [x, y] : other) grow(x, y);
  if (!std::isfinite(x0)) x0 = y0 = x1 = y1 = 0.0;
  const double margin = 0.05 * std::max({x1 - x0, y1 - y0, 1.0}) + 2.0;
  const double w = x1 - x0 + 2 * margin, h = y1 - y0 + 2 * margin;
  const double stroke = std::max(w, h) / 400.0;
  // y up on the table, down in SVG.
  const auto svg_x = [&](double x) { return x - x0 + margin; };
  const auto svg_y = [&](double y) { return y1 + margin - y; };
  out << fmt::format(
      "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
      "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{:.1f}mm\" height=\"{:.1f}mm\" "
      "viewBox=\"0 0 {:.3f} {:.3f}\">\n"
      "<title>contour {} against reference {} ({}): RMS {:.3f} mm, out {:.3f} mm, in {:.3f} "
      "mm, tolerance {:g} mm</title>\n",
      w, h, w, h, c.other_id(), c.reference_id(), c.method(), c.rms_mm(), c.max_out_mm(),
      c.max_in_mm(), c.tolerance_mm());
  if (!other.empty()) {
    out << "<polygon id=\"other\" fill=\"none\" stroke=\"#000000\" stroke-opacity=\"0.5\" "
        << fmt::format("stroke-width=\"{:.4f}\" points=\"", stroke);
    for (const auto& [x, y] : other) out << fmt::format("{:.4f},{:.4f} ", svg_x(x), svg_y(y));
    out << "\"/>\n";
  }
  out << fmt::format("<g id=\"reference\" stroke-width=\"{:.4f}\" stroke-linecap=\"round\">\n",
                     2.0 * stroke);
  const int n = c.deviations_size();
  for (int i = 0; i < n; ++i) {
    const auto& a = c.deviations(i);
    const auto& b = c.deviations((i + 1) % n);
    out << fmt::format(
        "<line x1=\"{:.4f}\" y1=\"{:.4f}\" x2=\"{:.4f}\" y2=\"{:.4f}\" stroke=\"{}\"/>\n",
        svg_x(a.x_mm()), svg_y(a.y_mm()), svg_x(b.x_mm()), svg_y(b.y_mm()),
        deviation_colour(0.5 * (a.d_mm() + b.d_mm()), c.tolerance_mm()));
  }
  out << "</g>\n<g id=\"features\" fill=\"none\">\n";
  for (int i = 0; i < c.features_size(); ++i) {
    const auto& f = c.features(i);
    const double r = std::max(f.length_mm() / 2.0, 4.0 * stroke) + 2.0 * stroke;
    const char* colour = f.kind() == v1::Feature::KIND_IN ? "#0000ff" : "#ff0000";
    out << fmt::format(
        "<circle cx=\"{:.4f}\" cy=\"{:.4f}\" r=\"{:.4f}\" stroke=\"{}\" stroke-width=\"{:.4f}\">"
        "<title>{} {}: {:.3f} mm over {:.2f} mm at ({:.2f}, {:.2f}) mm, s {:.1f} mm</title>"
        "</circle>\n",
        svg_x(f.x_mm()), svg_y(f.y_mm()), r, colour, stroke, i + 1,
        f.kind() == v1::Feature::KIND_IN ? "in" : "out", f.height_mm(), f.length_mm(), f.x_mm(),
        f.y_mm(), f.s_mm());
    out << fmt::format(
        "<text x=\"{:.4f}\" y=\"{:.4f}\" font-size=\"{:.3f}\" fill=\"{}\">{}</text>\n",
        svg_x(f.x_mm()) + r, svg_y(f.y_mm()) - r, 10.0 * stroke, colour, i + 1);
  }
  out << "</g>\n</svg>\n";
}

}  // namespace contourd::clients
