// CSV, JSON and SVG exports of a contour (contourd/clients/export.hpp).

#include <algorithm>
#include <array>
#include <charconv>
#include <cmath>
#include <ctime>
#include <limits>
#include <nlohmann/json.hpp>
#include <ostream>
#include <sstream>
#include <stdexcept>
#include <string>

#include "contourd/clients/export.hpp"

namespace contourd::clients {
namespace {

// Fixed notation with `decimals` digits after the point, independent of the locale.
std::string fixed(double value, int decimals) {
  std::array<char, 64> buf{};
  const auto result =
      std::to_chars(buf.data(), buf.data() + buf.size(), value, std::chars_format::fixed, decimals);
  if (result.ec != std::errc{}) {
    // Only absurd magnitudes get here (more than 60 digits): fall back to the general format.
    const auto general = std::to_chars(buf.data(), buf.data() + buf.size(), value);
    return {buf.data(), general.ptr};
  }
  std::string s(buf.data(), result.ptr);
  if (s == "-0" || (s.size() > 2 && s.rfind("-0.", 0) == 0 &&
                    s.find_first_not_of("0.", 1) == std::string::npos)) {
    s.erase(0, 1);  // "-0.0000" reads badly and compares unequal as text
  }
  return s;
}

}  // namespace

std::string xml_escape(std::string_view text) {
  std::string out;
  out.reserve(text.size());
  for (const char c : text) {
    switch (c) {
      case '&':
        out += "&amp;";
        break;
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '"':
        out += "&quot;";
        break;
      case '\'':
        out += "&apos;";
        break;
      default:
        // Control characters other than tab/newline are not allowed in XML 1.0.
        if (static_cast<unsigned char>(c) < 0x20 && c != '\t' && c != '\n') {
          out += ' ';
        } else {
          out += c;
        }
    }
  }
  return out;
}

namespace {

constexpr int kTimeDecimals = 6;
constexpr int kMmDecimals = 4;
constexpr int kForceDecimals = 4;
constexpr int kRadDecimals = 8;

}  // namespace

ExportFormat parse_export_format(std::string_view name) {
  if (name == "csv") return ExportFormat::kCsv;
  if (name == "json") return ExportFormat::kJson;
  if (name == "svg") return ExportFormat::kSvg;
  if (name == "dxf") return ExportFormat::kDxf;
  throw std::invalid_argument("unknown export format '" + std::string(name) +
                              "' (expected csv, json, svg or dxf)");
}

std::string format_utc(std::chrono::system_clock::time_point t) {
  const std::time_t secs = std::chrono::system_clock::to_time_t(t);
  std::tm tm{};
  gmtime_r(&secs, &tm);
  std::array<char, 32> buf{};
  const std::size_t n = std::strftime(buf.data(), buf.size(), "%Y-%m-%dT%H:%M:%SZ", &tm);
  return {buf.data(), n};
}

std::string csv_header(std::size_t joints) {
  std::string h = "seq,t_s,x_mm,y_mm,raw_x_mm,raw_y_mm,fx_n,fy_n";
  for (std::size_t i = 0; i < joints; ++i) {
    h += ",q" + std::to_string(i + 1) + "_rad";
  }
  return h;
}

std::size_t joint_count(const ExportContour& contour) {
  std::size_t n = 0;
  for (const auto& p : contour.points) n = std::max(n, p.q_rad.size());
  return n;
}

std::string csv_row(const ExportPoint& p, std::size_t joints) {
  std::string row = std::to_string(p.seq);
  const auto field = [&row](double v, int decimals) {
    row += ',';
    row += fixed(v, decimals);
  };
  field(p.t_s, kTimeDecimals);
  field(p.x_mm, kMmDecimals);
  field(p.y_mm, kMmDecimals);
  field(p.raw_x_mm, kMmDecimals);
  field(p.raw_y_mm, kMmDecimals);
  field(p.fx_n, kForceDecimals);
  field(p.fy_n, kForceDecimals);
  for (std::size_t i = 0; i < joints; ++i) {
    if (i < p.q_rad.size()) {
      field(p.q_rad[i], kRadDecimals);
    } else {
      row += ',';
    }
  }
  return row;
}

void write_csv(std::ostream& out, const ExportContour& contour) {
  const std::size_t joints = joint_count(contour);
  out << csv_header(joints) << '\n';
  for (const auto& p : contour.points) {
    out << csv_row(p, joints) << '\n';
  }
}

std::string to_json(const ExportContour& contour, int indent) {
  using nlohmann::ordered_json;
  const ExportMeta& m = contour.meta;
  ordered_json j;
  j["format"] = "contourd.contour";
  j["version"] = 1;
  j["id"] = m.id;
  j["name"] = m.name;
  j["mode"] = m.mode;
  ordered_json params = ordered_json::object();
  for (const auto& [key, value] : m.params) params[key] = value;
  j["params"] = std::move(params);
  j["closed"] = m.closed;
  j["complete"] = m.complete;
  j["perimeter_mm"] = m.perimeter_mm;
  j["duration_s"] = m.duration_s;
  if (m.fault) {
    j["fault"] = {{"code", m.fault->code}, {"message", m.fault->message}};
  } else {
    j["fault"] = nullptr;
  }
  j["created"] = format_utc(m.created);
  j["point_count"] = contour.points.size();
  j["joints"] = joint_count(contour);
  ordered_json points = ordered_json::array();
  for (const auto& p : contour.points) {
    ordered_json jp;
    jp["seq"] = p.seq;
    jp["t_s"] = p.t_s;
    jp["x_mm"] = p.x_mm;
    jp["y_mm"] = p.y_mm;
    jp["raw_x_mm"] = p.raw_x_mm;
    jp["raw_y_mm"] = p.raw_y_mm;
    jp["fx_n"] = p.fx_n;
    jp["fy_n"] = p.fy_n;
    jp["q_rad"] = p.q_rad;
    points.push_back(std::move(jp));
  }
  j["points"] = std::move(points);
  return j.dump(indent) + "\n";
}

// ---------------------------------------------------------------------------------------------
// SVG

namespace {

struct Rgb {
  double r, g, b;
};

// A perceptually ordered map (close to viridis) from 0..1 to a colour.
Rgb colour_map(double u) {
  static constexpr std::array<Rgb, 5> kStops{
      {{68, 1, 84}, {59, 82, 139}, {33, 145, 140}, {94, 201, 98}, {253, 231, 37}}};
  if (!std::isfinite(u)) u = 0.0;
  u = std::clamp(u, 0.0, 1.0) * (kStops.size() - 1);
  const auto i = std::min<std::size_t>(static_cast<std::size_t>(u), kStops.size() - 2);
  const double f = u - static_cast<double>(i);
  const Rgb& a = kStops[i];
  const Rgb& b = kStops[i + 1];
  return {a.r + (b.r - a.r) * f, a.g + (b.g - a.g) * f, a.b + (b.b - a.b) * f};
}

std::string hex_colour(Rgb c) {
  static constexpr char kHex[] = "0123456789abcdef";
  std::string s = "#";
  for (const double v : {c.r, c.g, c.b}) {
    const int n = std::clamp(static_cast<int>(std::lround(v)), 0, 255);
    s += kHex[n / 16];
    s += kHex[n % 16];
  }
  return s;
}

// The smallest "nice" value (1, 2, 5 x 10^k) not below v.
double nice_at_least(double v) {
  if (!(v > 0.0)) return 1.0;
  const double e = std::pow(10.0, std::floor(std::log10(v)));
  for (const double m : {1.0, 2.0, 5.0, 10.0}) {
    if (m * e >= v * (1.0 - 1e-9)) return m * e;
  }
  return 10.0 * e;
}

// The largest "nice" value not above v.
double nice_at_most(double v) {
  if (!(v > 0.0)) return 1.0;
  const double e = std::pow(10.0, std::floor(std::log10(v)));
  for (const double m : {10.0, 5.0, 2.0, 1.0}) {
    if (m * e <= v * (1.0 + 1e-9)) return m * e;
  }
  return e;
}

std::string num(double v) { return fixed(v, 3); }

}  // namespace

std::string to_svg(const ExportContour& contour, const SvgOptions& options) {
  const ExportMeta& m = contour.meta;
  const auto& pts = contour.points;

  // Bounds of everything drawn (compensated and raw), mm, table frame.
  double x0 = std::numeric_limits<double>::infinity(), y0 = x0;
  double x1 = -x0, y1 = -x0;
  const auto grow = [&](double x, double y) {
    if (!std::isfinite(x) || !std::isfinite(y)) return;
    x0 = std::min(x0, x);
    x1 = std::max(x1, x);
    y0 = std::min(y0, y);
    y1 = std::max(y1, y);
  };
  for (const auto& p : pts) {
    grow(p.x_mm, p.y_mm);
    grow(p.raw_x_mm, p.raw_y_mm);
  }
  if (!(x0 <= x1)) {  // nothing finite to draw: a small empty field round the origin
    x0 = -20.0, x1 = 20.0, y0 = -20.0, y1 = 20.0;
  }
  const double margin = std::max(options.margin_mm, 2.0);
  double vx0 = x0 - margin, vx1 = x1 + margin;
  const double vy0 = y0 - margin, vy1 = y1 + margin;
  constexpr double kMinWidthMm = 120.0;
  if (vx1 - vx0 < kMinWidthMm) {
    const double pad = 0.5 * (kMinWidthMm - (vx1 - vx0));
    vx0 -= pad;
    vx1 += pad;
  }
  const double draw_w = vx1 - vx0;
  const double draw_h = vy1 - vy0;
  constexpr double kFooterMm = 34.0;
  const double width = draw_w;
  const double height = draw_h + kFooterMm;
  // World (x, y) -> SVG (x - vx0, vy1 - y): the drawing group's transform.
  const auto sx = [&](double x) { return x - vx0; };
  const auto sy = [&](double y) { return vy1 - y; };

  // Force range for the colour scale.
  double fmin = std::numeric_limits<double>::infinity(), fmax = -fmin;
  for (const auto& p : pts) {
    const double f = std::hypot(p.fx_n, p.fy_n);
    if (!std::isfinite(f)) continue;
    fmin = std::min(fmin, f);
    fmax = std::max(fmax, f);
  }
  if (!(fmin <= fmax)) fmin = 0.0, fmax = 1.0;
  if (options.force_min_n) fmin = *options.force_min_n;
  if (options.force_max_n) fmax = *options.force_max_n;
  if (!(fmax > fmin)) fmax = fmin + 1.0;
  const auto force_colour = [&](double f) {
    return hex_colour(colour_map((f - fmin) / (fmax - fmin)));
  };

  std::ostringstream o;
  o << "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n";
  o << "<svg xmlns=\"http://www.w3.org/2000/svg\" version=\"1.1\" width=\"" << num(width)
    << "mm\" height=\"" << num(height) << "mm\" viewBox=\"0 0 " << num(width) << ' ' << num(height)
    << "\" font-family=\"DejaVu Sans, Arial, Helvetica, sans-serif\">\n";
  o << "<title>contour " << m.id << ": " << xml_escape(m.name) << "</title>\n";
  o << "<desc>Traced by contourd. Table frame, millimetres; 1 user unit = 1 mm.</desc>\n";
  o << "<defs>\n"
    << "<marker id=\"arrow\" viewBox=\"0 0 10 10\" refX=\"8\" refY=\"5\" markerWidth=\"5\" "
       "markerHeight=\"5\" orient=\"auto\" markerUnits=\"strokeWidth\">"
       "<path d=\"M0,0 L10,5 L0,10 z\" fill=\"#1a9641\"/></marker>\n"
    << "<linearGradient id=\"force-scale\" x1=\"0\" y1=\"0\" x2=\"1\" y2=\"0\">";
  for (int i = 0; i <= 8; ++i) {
    const double u = i / 8.0;
    o << "<stop offset=\"" << num(u) << "\" stop-color=\"" << hex_colour(colour_map(u)) << "\"/>";
  }
  o << "</linearGradient>\n</defs>\n";
  o << "<rect x=\"0\" y=\"0\" width=\"" << num(width) << "\" height=\"" << num(height)
    << "\" fill=\"#ffffff\"/>\n";

  // Grid, in world coordinates.
  const double extent = std::max(draw_w, draw_h);
  double minor = nice_at_least(extent / 60.0);
  minor = std::max(minor, 1.0);
  // Major lines every 10 minor lines (every 5 on a 2-20-200 grid).
  const double leading = minor / std::pow(10.0, std::floor(std::log10(minor) + 1e-9));
  const double major = minor * (std::lround(leading) == 2 ? 5.0 : 10.0);
  o << "<g id=\"grid\" transform=\"matrix(1 0 0 -1 " << num(-vx0) << ' ' << num(vy1)
    << ")\" fill=\"none\">\n";
  const auto grid_lines = [&](double step, const char* colour, double stroke) {
    o << "<path stroke=\"" << colour << "\" stroke-width=\"" << num(stroke) << "\" d=\"";
    for (double x = std::ceil(vx0 / step) * step; x <= vx1 + 1e-9; x += step) {
      o << 'M' << num(x) << ',' << num(vy0) << 'V' << num(vy1);
    }
    for (double y = std::ceil(vy0 / step) * step; y <= vy1 + 1e-9; y += step) {
      o << 'M' << num(vx0) << ',' << num(y) << 'H' << num(vx1);
    }
    o << "\"/>\n";
  };
  grid_lines(minor, "#e8e8e8", 0.1);
  grid_lines(major, "#c8c8c8", 0.2);
  if (vx0 <= 0.0 && 0.0 <= vx1) {
    o << "<line id=\"axis-y\" x1=\"0\" y1=\"" << num(vy0) << "\" x2=\"0\" y2=\"" << num(vy1)
      << "\" stroke=\"#909090\" stroke-width=\"0.3\"/>\n";
  }
  if (vy0 <= 0.0 && 0.0 <= vy1) {
    o << "<line id=\"axis-x\" x1=\"" << num(vx0) << "\" y1=\"0\" x2=\"" << num(vx1)
      << "\" y2=\"0\" stroke=\"#909090\" stroke-width=\"0.3\"/>\n";
  }
  o << "</g>\n";
  // Major grid labels (outside the flipped group so the text reads the right way up).
  o << "<g id=\"grid-labels\" font-size=\"2.2\" fill=\"#808080\">\n";
  for (double x = std::ceil(vx0 / major) * major; x <= vx1 + 1e-9; x += major) {
    if (sx(x) < 5.0 || sx(x) > draw_w - 5.0) continue;  // keep clear of the corner labels
    o << "<text x=\"" << num(sx(x) + 0.5) << "\" y=\"" << num(draw_h - 1.0) << "\">" << fixed(x, 0)
      << "</text>\n";
  }
  for (double y = std::ceil(vy0 / major) * major; y <= vy1 + 1e-9; y += major) {
    if (sy(y) < 3.0 || sy(y) > draw_h - 4.0) continue;
    o << "<text x=\"0.8\" y=\"" << num(sy(y) - 0.5) << "\">" << fixed(y, 0) << "</text>\n";
  }
  o << "</g>\n";

  // The drawing: raw outline, compensated outline, force-coloured points, start, direction.
  o << "<g id=\"drawing\" transform=\"matrix(1 0 0 -1 " << num(-vx0) << ' ' << num(vy1)
    << ")\" fill=\"none\" stroke-linejoin=\"round\" stroke-linecap=\"round\">\n";
  const auto polyline = [&](const char* id, auto x_of, auto y_of, const char* colour, double stroke,
                            const char* extra) {
    o << "<polyline id=\"" << id << "\" stroke=\"" << colour << "\" stroke-width=\"" << num(stroke)
      << "\"" << extra << " points=\"";
    bool first = true;
    for (const auto& p : pts) {
      if (!first) o << ' ';
      first = false;
      o << num(x_of(p)) << ',' << num(y_of(p));
    }
    o << "\"/>\n";
  };
  polyline(
      "raw", [](const ExportPoint& p) { return p.raw_x_mm; },
      [](const ExportPoint& p) { return p.raw_y_mm; }, "#e66101", 0.35,
      " stroke-dasharray=\"1.2 0.8\"");
  polyline(
      "contour", [](const ExportPoint& p) { return p.x_mm; },
      [](const ExportPoint& p) { return p.y_mm; }, "#202020", 0.3, "");
  if (m.closed && pts.size() >= 2) {
    o << "<line id=\"closure\" x1=\"" << num(pts.back().x_mm) << "\" y1=\"" << num(pts.back().y_mm)
      << "\" x2=\"" << num(pts.front().x_mm) << "\" y2=\"" << num(pts.front().y_mm)
      << "\" stroke=\"#202020\" stroke-width=\"0.3\"/>\n";
  }
  o << "<g id=\"force\" stroke=\"none\">\n";
  for (const auto& p : pts) {
    const double f = std::hypot(p.fx_n, p.fy_n);
    o << "<circle cx=\"" << num(p.x_mm) << "\" cy=\"" << num(p.y_mm) << "\" r=\"0.45\" fill=\""
      << force_colour(f) << "\"/>\n";
  }
  o << "</g>\n";
  if (!pts.empty()) {
    const auto& s = pts.front();
    o << "<circle id=\"start\" cx=\"" << num(s.x_mm) << "\" cy=\"" << num(s.y_mm)
      << "\" r=\"1.6\" stroke=\"#1a9641\" stroke-width=\"0.5\"/>\n";
    // Direction: follow the path for a few millimetres from the start.
    double total = 0.0;
    for (std::size_t i = 1; i < pts.size(); ++i) {
      total += std::hypot(pts[i].x_mm - pts[i - 1].x_mm, pts[i].y_mm - pts[i - 1].y_mm);
    }
    const double want = std::clamp(total / 5.0, 0.0, 12.0);
    if (want > 0.5) {
      o << "<polyline id=\"direction\" stroke=\"#1a9641\" stroke-width=\"0.6\" "
           "marker-end=\"url(#arrow)\" points=\""
        << num(s.x_mm) << ',' << num(s.y_mm);
      double run = 0.0;
      for (std::size_t i = 1; i < pts.size() && run < want; ++i) {
        run += std::hypot(pts[i].x_mm - pts[i - 1].x_mm, pts[i].y_mm - pts[i - 1].y_mm);
        o << ' ' << num(pts[i].x_mm) << ',' << num(pts[i].y_mm);
      }
      o << "\"/>\n";
    }
  }
  o << "</g>\n";
  if (!pts.empty()) {
    o << "<text id=\"start-label\" x=\"" << num(sx(pts.front().x_mm) + 2.2) << "\" y=\""
      << num(sy(pts.front().y_mm) - 2.2) << "\" font-size=\"3\" fill=\"#1a9641\">start</text>\n";
  }

  // Footer: scale bar, force legend, caption.
  const double fy = draw_h;  // top of the footer
  o << "<line x1=\"0\" y1=\"" << num(fy) << "\" x2=\"" << num(width) << "\" y2=\"" << num(fy)
    << "\" stroke=\"#909090\" stroke-width=\"0.2\"/>\n";
  const double bar = nice_at_most(std::min(draw_w / 4.0, 100.0));
  const double bx = 6.0, by = fy + 7.0;
  o << "<g id=\"scale-bar\">\n"
    << "<rect x=\"" << num(bx) << "\" y=\"" << num(by) << "\" width=\"" << num(bar)
    << "\" height=\"1.2\" fill=\"#000000\"/>\n"
    << "<rect x=\"" << num(bx) << "\" y=\"" << num(by) << "\" width=\"" << num(bar / 2.0)
    << "\" height=\"1.2\" fill=\"#ffffff\" stroke=\"#000000\" stroke-width=\"0.2\"/>\n"
    << "<text x=\"" << num(bx) << "\" y=\"" << num(by - 1.2) << "\" font-size=\"3\">0</text>\n"
    << "<text x=\"" << num(bx + bar) << "\" y=\"" << num(by - 1.2)
    << "\" font-size=\"3\" text-anchor=\"middle\">" << fixed(bar, 0) << " mm</text>\n"
    << "<text x=\"" << num(bx) << "\" y=\"" << num(by + 4.6)
    << "\" font-size=\"2.4\" fill=\"#606060\">grid " << fixed(minor, 0) << " mm / "
    << fixed(major, 0) << " mm</text>\n"
    << "</g>\n";
  const double lx = std::max(bx + bar + 16.0, width - 50.0), lw = 40.0;
  o << "<g id=\"force-legend\">\n"
    << "<rect x=\"" << num(lx) << "\" y=\"" << num(by) << "\" width=\"" << num(lw)
    << "\" height=\"2\" fill=\"url(#force-scale)\"/>\n"
    << "<text x=\"" << num(lx) << "\" y=\"" << num(by - 1.2) << "\" font-size=\"3\">|F| "
    << fixed(fmin, 2) << " N</text>\n"
    << "<text x=\"" << num(lx + lw) << "\" y=\"" << num(by - 1.2)
    << "\" font-size=\"3\" text-anchor=\"end\">" << fixed(fmax, 2) << " N</text>\n"
    << "<line x1=\"" << num(lx) << "\" y1=\"" << num(by + 4.0) << "\" x2=\"" << num(lx + 6.0)
    << "\" y2=\"" << num(by + 4.0) << "\" stroke=\"#202020\" stroke-width=\"0.3\"/>\n"
    << "<text x=\"" << num(lx + 7.0) << "\" y=\"" << num(by + 5.0)
    << "\" font-size=\"2.6\">compensated</text>\n"
    << "<line x1=\"" << num(lx + 27.0) << "\" y1=\"" << num(by + 4.0) << "\" x2=\""
    << num(lx + 33.0) << "\" y2=\"" << num(by + 4.0)
    << "\" stroke=\"#e66101\" stroke-width=\"0.35\" stroke-dasharray=\"1.2 0.8\"/>\n"
    << "<text x=\"" << num(lx + 34.0) << "\" y=\"" << num(by + 5.0)
    << "\" font-size=\"2.6\">raw</text>\n"
    << "</g>\n";
  std::string status = m.closed ? "closed" : "open";
  if (!m.complete) status += ", incomplete";
  if (m.fault) status += ", fault " + m.fault->code + ": " + m.fault->message;
  o << "<g id=\"caption\" font-size=\"3.5\" fill=\"#000000\">\n"
    << "<text x=\"6\" y=\"" << num(fy + 17.0) << "\" font-weight=\"bold\">"
    << xml_escape(m.name.empty() ? "(unnamed)" : m.name) << " — contour " << m.id << "</text>\n"
    << "<text x=\"6\" y=\"" << num(fy + 22.5) << "\">" << pts.size() << " points, perimeter "
    << fixed(m.perimeter_mm, 1) << " mm, " << xml_escape(m.mode) << " mode, "
    << fixed(m.duration_s, 1) << " s</text>\n"
    << "<text x=\"6\" y=\"" << num(fy + 28.0) << "\">" << format_utc(m.created) << " ("
    << xml_escape(status) << ")</text>\n"
    << "</g>\n";
  o << "</svg>\n";
  return o.str();
}

}  // namespace contourd::clients
