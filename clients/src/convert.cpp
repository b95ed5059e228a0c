// API messages -> the exports' neutral types, and enum names (contourd/clients/client.hpp).

#include <algorithm>
#include <cctype>
#include <string>

#include "contourd/clients/client.hpp"

namespace contourd::clients {

namespace v1 = contour::v1;

namespace {
// "PHASE_TRACE" -> "trace" with prefix "PHASE_"; unknown numbers -> "<prefix>N".
std::string lower_without_prefix(const std::string& name, std::string_view prefix, int value) {
  if (name.empty()) return std::string(prefix) + std::to_string(value);
  std::string s = name.rfind(prefix, 0) == 0 ? name.substr(prefix.size()) : name;
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}
}  // namespace

std::string mode_name(v1::TraceMode mode) {
  switch (mode) {
    case v1::TRACE_MODE_STEPWISE:
      return "stepwise";
    case v1::TRACE_MODE_CONTINUOUS:
      return "continuous";
    default:
      return "default";
  }
}

std::string direction_name(v1::Direction direction) {
  switch (direction) {
    case v1::DIRECTION_CW:
      return "cw";
    case v1::DIRECTION_CCW:
      return "ccw";
    default:
      return "default";
  }
}

std::string fault_name(v1::Fault fault) {
  const std::string& n = v1::Fault_Name(fault);
  if (n.empty()) return "FAULT_" + std::to_string(static_cast<int>(fault));
  return n.rfind("FAULT_", 0) == 0 ? n.substr(6) : n;
}

std::string phase_name(v1::Phase phase) {
  return lower_without_prefix(v1::Phase_Name(phase), "PHASE_", static_cast<int>(phase));
}

std::string activity_name(v1::Activity activity) {
  return lower_without_prefix(v1::Activity_Name(activity), "ACTIVITY_", static_cast<int>(activity));
}

ExportMeta to_export_meta(const v1::ContourInfo& info) {
  ExportMeta m;
  m.id = info.id();
  m.name = info.name();
  m.mode = mode_name(info.mode());
  for (const auto& [k, v] : info.params()) m.params[k] = v;
  m.closed = info.closed();
  m.complete = info.complete();
  m.perimeter_mm = info.perimeter_mm();
  m.duration_s = info.duration_s();
  if (info.fault() != v1::FAULT_NONE) {
    m.fault = ExportFault{fault_name(info.fault()), info.fault_message()};
  }
  m.created =
      std::chrono::system_clock::time_point(std::chrono::milliseconds(info.created_unix_ms()));
  return m;
}

ExportPoint to_export_point(const v1::ContourPoint& p) {
  ExportPoint e;
  e.seq = p.seq();
  e.t_s = p.t_s();
  e.x_mm = p.x_mm();
  e.y_mm = p.y_mm();
  e.raw_x_mm = p.raw_x_mm();
  e.raw_y_mm = p.raw_y_mm();
  e.fx_n = p.fx_n();
  e.fy_n = p.fy_n();
  e.q_rad.assign(p.q_rad().begin(), p.q_rad().end());
  return e;
}

ExportContour fetch_contour(Client& client, std::uint64_t id) {
  ExportContour c;
  std::uint32_t offset = 0;
  bool first = true;
  for (;;) {
    v1::Request req;
    auto* get = req.mutable_get_contour();
    get->set_id(id);
    get->set_offset(offset);
    get->set_limit(5000);  // the API's largest page (api.proto: GetContour.limit)
    const v1::Response resp = client.call(std::move(req), std::chrono::seconds(30));
    if (!resp.has_contour())
      throw ProtocolError("GetContour: the daemon answered with something else");
    const v1::ContourPage& page = resp.contour();
    if (first) {
      c.meta = to_export_meta(page.info());
      c.points.reserve(page.info().point_count());
      first = false;
    }
    for (const auto& p : page.points()) c.points.push_back(to_export_point(p));
    offset += static_cast<std::uint32_t>(page.points_size());
    if (!page.more() || page.points_size() == 0) break;
  }
  return c;
}

}  // namespace contourd::clients
