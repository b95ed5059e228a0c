#pragma once
/// @file
/// Exports of a recorded contour: CSV, JSON, SVG and DXF, and a DXF outline reader.
///
/// The writers work on a neutral value type (ExportContour) that the clients fill from the
/// daemon's API; they know nothing of protobuf or sockets. Every number is written in a
/// locale-independent way (the "C" format whatever the process locale says). Lengths at this
/// edge are in millimetres, as the names say.

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <iosfwd>
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace contourd::clients {

/// A fault that ended a trace or a replay.
struct ExportFault {
  std::string code;     ///< symbolic code, e.g. "JAM" or "LOST_CONTACT"
  std::string message;  ///< human-readable message
};

/// Everything about a contour except its points.
struct ExportMeta {
  std::uint64_t id = 0;
  std::string name;
  std::string mode;  ///< "stepwise" or "continuous"
  /// The tracker parameters the trace ran with (name with unit suffix -> value, SI).
  std::map<std::string, double> params;
  bool closed = false;    ///< the trace came back to its start
  bool complete = false;  ///< every point was stored (false after a crash mid-trace)
  double perimeter_mm = 0.0;
  double duration_s = 0.0;  ///< on the backend's clock (simulated seconds on the simulator)
  std::optional<ExportFault> fault;
  std::chrono::system_clock::time_point created{};
};

/// One recorded point, table frame.
struct ExportPoint {
  std::uint32_t seq = 0;
  double t_s = 0.0;
  double x_mm = 0.0;  ///< compensated contact point
  double y_mm = 0.0;
  double raw_x_mm = 0.0;  ///< contact point from joint sensors and tip radius alone
  double raw_y_mm = 0.0;
  double fx_n = 0.0;  ///< bias-corrected horizontal force on the part
  double fy_n = 0.0;
  std::vector<double> q_rad;  ///< measured joint positions
};

/// A contour as the exports see it.
struct ExportContour {
  ExportMeta meta;
  std::vector<ExportPoint> points;
};

/// Export formats.
enum class ExportFormat { kCsv, kJson, kSvg, kDxf };

/// Parses "csv", "json", "svg" or "dxf". @throws std::invalid_argument naming the bad value.
ExportFormat parse_export_format(std::string_view name);

/// `text` with &, <, >, " and ' escaped for XML or HTML text and attributes; control characters
/// XML 1.0 does not allow become spaces.
std::string xml_escape(std::string_view text);

/// The ISO 8601 UTC form of a time point, e.g. "2026-12-13T20:01:13Z".
std::string format_utc(std::chrono::system_clock::time_point t);

/// The CSV header for `joints` joint columns:
/// `seq,t_s,x_mm,y_mm,raw_x_mm,raw_y_mm,fx_n,fy_n,q1_rad,...,qN_rad`.
std::string csv_header(std::size_t joints);

/// Joint columns a contour needs: the largest q_rad size over its points.
std::size_t joint_count(const ExportContour& contour);

/// Writes the CSV: the header, then one row per point, '\n' line ends. Fixed notation:
/// t_s 6 decimals, mm 4, N 4, rad 8. A point with fewer joints than the header leaves the
/// remaining fields empty.
void write_csv(std::ostream& out, const ExportContour& contour);

/// One CSV row for a point (no line end), as write_csv() writes it.
std::string csv_row(const ExportPoint& point, std::size_t joints);

/// The JSON document: `format` ("contourd.contour"), `version` (1), the metadata fields
/// (`id`, `name`, `mode`, `params`, `closed`, `complete`, `perimeter_mm`, `duration_s`,
/// `fault` (null or {code, message}), `created` (ISO 8601 UTC)), `point_count`, `joints`, and
/// `points`: an array of {seq, t_s, x_mm, y_mm, raw_x_mm, raw_y_mm, fx_n, fy_n, q_rad: [...]}.
/// Non-finite numbers become null.
std::string to_json(const ExportContour& contour, int indent = 2);

/// Options of the SVG picture.
struct SvgOptions {
  /// Colour scale of the contact force, N. Unset: the range of the recorded |F|.
  std::optional<double> force_min_n;
  std::optional<double> force_max_n;
  double margin_mm = 10.0;  ///< blank border around the outline
};

/// The SVG picture, drawn to scale (1 user unit = 1 mm, width and height in mm): a mm grid,
/// a scale bar, the raw outline (`<polyline id="raw">`), the compensated outline
/// (`<polyline id="contour">`, one vertex per point, closed with a `<polygon>` look when the
/// contour closed), one dot per point coloured by |F| with a legend, the start point and the
/// direction of travel, and a caption (name, id, points, perimeter, mode, date).
std::string to_svg(const ExportContour& contour, const SvgOptions& options = {});

/// Writes the DXF (AutoCAD R2000 / AC1015, $INSUNITS = mm) to a file: one LWPOLYLINE on layer
/// "CONTOUR" through the compensated points, flagged closed when the contour closed.
/// @throws std::runtime_error if the file cannot be written; std::invalid_argument if the
/// contour has fewer than 2 points.
void write_dxf(const std::filesystem::path& path, const ExportContour& contour);

/// The DXF as a string (written through a temporary file; dxflib writes files only).
/// @throws as write_dxf().
std::string to_dxf(const ExportContour& contour);

/// Writes `contour` in `format` to `out` (DXF goes through a temporary file).
void write_export(std::ostream& out, const ExportContour& contour, ExportFormat format,
                  const SvgOptions& svg_options = {});

/// An outline read from a DXF file.
struct DxfOutline {
  struct Vertex {
    double x_mm = 0.0;
    double y_mm = 0.0;
  };
  std::vector<Vertex> vertices;
  bool closed = false;  ///< the polyline's closed flag (group 70 bit 1)
  std::string layer;
  /// Polylines in the file (the first one is returned).
  std::size_t polyline_count = 0;
};

/// Reads the first LWPOLYLINE (or POLYLINE) of a DXF file. Units are taken as mm.
/// @throws std::runtime_error naming the file if it cannot be opened or parsed, or holds no
/// polyline.
DxfOutline read_dxf_outline(const std::filesystem::path& path);

/// As read_dxf_outline(), from DXF text; `source_name` names it in errors.
DxfOutline parse_dxf_outline(std::string_view dxf_text, std::string_view source_name);

}  // namespace contourd::clients
