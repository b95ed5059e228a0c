#include "contourd/daemon/store.hpp"

#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <sqlite3.h>
#include <sys/statvfs.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "contourd/daemon/params_map.hpp"

namespace contourd::daemon {
namespace {

class Stmt {
 public:
  Stmt(sqlite3* db, const char* sql) : db_(db) {
    if (sqlite3_prepare_v2(db, sql, -1, &s_, nullptr) != SQLITE_OK)
      throw StoreError(fmt::format("store: preparing '{}': {}", sql, sqlite3_errmsg(db)),
                       sqlite3_extended_errcode(db));
  }
  ~Stmt() { sqlite3_finalize(s_); }
  Stmt(const Stmt&) = delete;
  Stmt& operator=(const Stmt&) = delete;
  Stmt& bind(int i, std::int64_t v) {
    check(sqlite3_bind_int64(s_, i, v));
    return *this;
  }
  Stmt& bind(int i, double v) {
    check(sqlite3_bind_double(s_, i, v));
    return *this;
  }
  Stmt& bind(int i, const std::string& v) {
    check(sqlite3_bind_text(s_, i, v.data(), static_cast<int>(v.size()), SQLITE_TRANSIENT));
    return *this;
  }
  Stmt& bind_blob(int i, const void* p, int n) {
    check(sqlite3_bind_blob(s_, i, p, n, SQLITE_TRANSIENT));
    return *this;
  }
  /// true: a row is available.
  bool step() {
    const int r = sqlite3_step(s_);
    if (r == SQLITE_ROW) return true;
    if (r == SQLITE_DONE) return false;
    throw StoreError(fmt::format("store: {}", sqlite3_errmsg(db_)), sqlite3_extended_errcode(db_));
  }
  void reset() {
    sqlite3_reset(s_);
    sqlite3_clear_bindings(s_);
  }
  [[nodiscard]] sqlite3_stmt* raw() const noexcept { return s_; }
  std::int64_t i64(int c) { return sqlite3_column_int64(s_, c); }
  double d(int c) { return sqlite3_column_double(s_, c); }
  std::string text(int c) {
    const auto* t = sqlite3_column_text(s_, c);
    return t == nullptr ? std::string() : std::string(reinterpret_cast<const char*>(t));
  }
  const void* blob(int c, int& n) {
    n = sqlite3_column_bytes(s_, c);
    return sqlite3_column_blob(s_, c);
  }

 private:
  void check(int r) {
    if (r != SQLITE_OK)
      throw StoreError(fmt::format("store: bind: {}", sqlite3_errmsg(db_)),
                       sqlite3_extended_errcode(db_));
  }
  sqlite3* db_;
  sqlite3_stmt* s_ = nullptr;
};

constexpr const char* kSchemaV1 = R"sql(
CREATE TABLE contours (
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  name TEXT NOT NULL,
  created_unix_ms INTEGER NOT NULL,
  mode TEXT NOT NULL,
  direction TEXT NOT NULL,
  params_json TEXT NOT NULL,
  start_x_m REAL NOT NULL,
  start_y_m REAL NOT NULL,
  heading_rad REAL NOT NULL,
  backend TEXT NOT NULL,
  object TEXT NOT NULL,
  in_progress INTEGER NOT NULL DEFAULT 1,
  closed INTEGER NOT NULL DEFAULT 0,
  complete INTEGER NOT NULL DEFAULT 0,
  fault INTEGER NOT NULL DEFAULT 0,
  fault_message TEXT NOT NULL DEFAULT '',
  perimeter_m REAL NOT NULL DEFAULT 0,
  duration_s REAL NOT NULL DEFAULT 0,
  point_count INTEGER NOT NULL DEFAULT 0,
  joint_count INTEGER NOT NULL
);
CREATE TABLE points (
  contour_id INTEGER NOT NULL REFERENCES contours(id) ON DELETE CASCADE,
  seq INTEGER NOT NULL,
  t_s REAL NOT NULL,
  x_m REAL NOT NULL, y_m REAL NOT NULL,
  raw_x_m REAL NOT NULL, raw_y_m REAL NOT NULL,
  fx_n REAL NOT NULL, fy_n REAL NOT NULL,
  normal_x REAL NOT NULL, normal_y REAL NOT NULL,
  q_rad BLOB NOT NULL,            -- joint_count little-endian doubles
  PRIMARY KEY (contour_id, seq)
) WITHOUT ROWID;
)sql";

// Locations of a reference go with it; a touch row holds its joints as the points table does.
constexpr const char* kSchemaV2 = R"sql(
CREATE TABLE locations (
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  reference_id INTEGER NOT NULL REFERENCES contours(id) ON DELETE CASCADE,
  created_unix_ms INTEGER NOT NULL,
  done INTEGER NOT NULL DEFAULT 0,
  ok INTEGER NOT NULL DEFAULT 0,
  message TEXT NOT NULL DEFAULT '',
  x_m REAL NOT NULL DEFAULT 0, y_m REAL NOT NULL DEFAULT 0, theta_rad REAL NOT NULL DEFAULT 0,
  sigma_x_m REAL NOT NULL DEFAULT 0, sigma_y_m REAL NOT NULL DEFAULT 0,
  sigma_theta_rad REAL NOT NULL DEFAULT 0,
  x_determined INTEGER NOT NULL DEFAULT 1, y_determined INTEGER NOT NULL DEFAULT 1,
  theta_determined INTEGER NOT NULL DEFAULT 1,
  residual_rms_m REAL NOT NULL DEFAULT 0,
  duration_s REAL NOT NULL DEFAULT 0,
  calibration TEXT NOT NULL DEFAULT 'none',
  method TEXT NOT NULL DEFAULT 'touches',
  trace_id INTEGER NOT NULL DEFAULT 0,
  alternatives_json TEXT NOT NULL DEFAULT '[]'
);
CREATE INDEX locations_by_reference ON locations (reference_id, id);
CREATE TABLE location_touches (
  location_id INTEGER NOT NULL REFERENCES locations(id) ON DELETE CASCADE,
  seq INTEGER NOT NULL,
  found INTEGER NOT NULL,
  x_m REAL NOT NULL, y_m REAL NOT NULL,
  fx_n REAL NOT NULL, fy_n REAL NOT NULL,
  residual_m REAL NOT NULL,
  q_rad BLOB NOT NULL,            -- little-endian doubles, as in points
  PRIMARY KEY (location_id, seq)
) WITHOUT ROWID;
)sql";

// ---- v3, force drift (Store::correct_drift): the drift a contour's points were corrected for.
// A block of its own in the v3 step; the calibrations table's statements go beside it.
constexpr const char* kSchemaV3Drift = R"sql(
ALTER TABLE contours ADD COLUMN force_drift_x_n REAL NOT NULL DEFAULT 0;
ALTER TABLE contours ADD COLUMN force_drift_y_n REAL NOT NULL DEFAULT 0;
)sql";
// ---- end of v3, force drift
// Version 3, calibration: the calibrations made (history: none is ever replaced by another),
// the daemon's settings (the active calibration) and the model each contour was recorded with.
// Per-joint lists are JSON arrays of SI values.
constexpr const char* kSchemaV3Calibration = R"sql(
CREATE TABLE calibrations (
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  created_unix_ms INTEGER NOT NULL,
  done INTEGER NOT NULL DEFAULT 0,
  ok INTEGER NOT NULL DEFAULT 0,
  message TEXT NOT NULL DEFAULT '',
  artefact TEXT NOT NULL DEFAULT '',
  backend TEXT NOT NULL DEFAULT '',
  only INTEGER NOT NULL DEFAULT 0,
  nominal_stiffness_json TEXT NOT NULL DEFAULT '[]',
  stiffness_json TEXT NOT NULL DEFAULT '[]',
  stiffness_sigma_json TEXT NOT NULL DEFAULT '[]',
  nominal_probe_stiffness_n_per_m REAL NOT NULL DEFAULT 0,
  probe_stiffness_n_per_m REAL NOT NULL DEFAULT 0,
  probe_stiffness_sigma REAL NOT NULL DEFAULT 0,
  zero_offset_json TEXT NOT NULL DEFAULT '[]',
  zero_offset_sigma_json TEXT NOT NULL DEFAULT '[]',
  origin_error_json TEXT NOT NULL DEFAULT '[]',
  tool_offset_error_x_m REAL NOT NULL DEFAULT 0,
  tool_offset_error_y_m REAL NOT NULL DEFAULT 0,
  tool_offset_error_z_m REAL NOT NULL DEFAULT 0,
  tip_radius_error_m REAL NOT NULL DEFAULT 0,
  condition_number REAL NOT NULL DEFAULT 0,
  residual_before_m REAL NOT NULL DEFAULT 0,
  residual_after_m REAL NOT NULL DEFAULT 0,
  unidentifiable_json TEXT NOT NULL DEFAULT '[]',
  warnings_json TEXT NOT NULL DEFAULT '[]',
  compliance_sum_json TEXT NOT NULL DEFAULT '[]',
  compliance_sum_names_json TEXT NOT NULL DEFAULT '[]',
  duration_s REAL NOT NULL DEFAULT 0,
  touches INTEGER NOT NULL DEFAULT 0,
  readings INTEGER NOT NULL DEFAULT 0,
  force_drift_x_n REAL NOT NULL DEFAULT 0,
  force_drift_y_n REAL NOT NULL DEFAULT 0
);
CREATE TABLE settings (
  key TEXT PRIMARY KEY,
  value TEXT NOT NULL
) WITHOUT ROWID;
ALTER TABLE contours ADD COLUMN calibration TEXT NOT NULL DEFAULT 'none';
)sql";

// A calibration keeps the joints' dead bands (whole widths, rad): older ones had none.
constexpr const char* kSchemaV4DeadBand = R"sql(
ALTER TABLE calibrations ADD COLUMN dead_band_json TEXT NOT NULL DEFAULT '[]';
ALTER TABLE calibrations ADD COLUMN dead_band_sigma_json TEXT NOT NULL DEFAULT '[]';
)sql";

/// Each schema version's statements, run in order in the migration's one transaction.
struct SchemaStep {
  std::vector<const char*> blocks;
};

std::string params_json(const tracker::TrackerParams& p) {
  nlohmann::json j = params_to_map(p);
  j["mode"] = to_string(p.mode);
  j["direction"] = to_string(p.direction);
  return j.dump();
}

tracker::TrackerParams params_from_json(const std::string& text) {
  tracker::TrackerParams p;
  const auto j = nlohmann::json::parse(text, nullptr, false);
  if (!j.is_object()) return p;
  for (auto it = j.begin(); it != j.end(); ++it) {
    if (it.key() == "mode")
      p.mode = it.value() == "stepwise" ? tracker::Mode::kStepwise : tracker::Mode::kContinuous;
    else if (it.key() == "direction")
      p.direction = it.value() == "ccw" ? tracker::Direction::kCcw : tracker::Direction::kCw;
    else if (it.value().is_number())
      (void)set_param(p, it.key(), it.value().get<double>());
  }
  return p;
}

constexpr const char* kMetaColumns =
    "id, name, created_unix_ms, mode, direction, params_json, start_x_m, start_y_m, heading_rad, "
    "backend, object, in_progress, closed, complete, fault, fault_message, perimeter_m, "
    "duration_s, "
    "point_count, joint_count, parent_id, location_id, force_drift_x_n, force_drift_y_n, "
    "calibration";

ContourMeta read_meta(Stmt& s) {
  ContourMeta m;
  m.id = s.i64(0);
  m.name = s.text(1);
  m.created_unix_ms = s.i64(2);
  m.params = params_from_json(s.text(5));
  m.params.mode = s.text(3) == "stepwise" ? tracker::Mode::kStepwise : tracker::Mode::kContinuous;
  m.params.direction = s.text(4) == "ccw" ? tracker::Direction::kCcw : tracker::Direction::kCw;
  m.start_x_m = s.d(6);
  m.start_y_m = s.d(7);
  m.heading_rad = s.d(8);
  m.backend = s.text(9);
  m.object = s.text(10);
  m.in_progress = s.i64(11) != 0;
  m.closed = s.i64(12) != 0;
  m.complete = s.i64(13) != 0;
  m.fault = static_cast<int>(s.i64(14));
  m.fault_message = s.text(15);
  m.perimeter_m = s.d(16);
  m.duration_s = s.d(17);
  m.point_count = static_cast<std::uint32_t>(s.i64(18));
  m.joint_count = static_cast<std::uint32_t>(s.i64(19));
  m.parent_id = s.i64(20);
  m.location_id = s.i64(21);
  m.force_drift_n = {s.d(22), s.d(23)};
  m.calibration = s.text(24);
  return m;
}

constexpr const char* kLocationColumns =
    "id, reference_id, created_unix_ms, done, ok, message, x_m, y_m, theta_rad, sigma_x_m, "
    "sigma_y_m, sigma_theta_rad, x_determined, y_determined, theta_determined, residual_rms_m, "
    "duration_s, calibration, method, trace_id, alternatives_json";

std::string alternatives_json(const std::vector<LocationPose>& poses) {
  nlohmann::json j = nlohmann::json::array();
  for (const auto& p : poses) j.push_back({p.x_m, p.y_m, p.theta_rad});
  return j.dump();
}

// The JSON list columns: an array whose elements `add` takes (or skips); anything else reads
// as empty. Written only by this file, so a bad value means a damaged row, not bad input.
template <typename T, typename Add>
std::vector<T> list_from_json(const std::string& text, Add add) {
  std::vector<T> out;
  const auto j = nlohmann::json::parse(text, nullptr, false);
  if (!j.is_array()) return out;
  for (const auto& e : j) add(e, out);
  return out;
}

bool is_triple(const nlohmann::json& e) {
  return e.is_array() && e.size() == 3 && e[0].is_number() && e[1].is_number() && e[2].is_number();
}

std::vector<LocationPose> alternatives_from_json(const std::string& text) {
  return list_from_json<LocationPose>(text, [](const nlohmann::json& e, auto& out) {
    if (is_triple(e)) out.push_back({e[0].get<double>(), e[1].get<double>(), e[2].get<double>()});
  });
}

LocationRecord read_location(Stmt& s) {
  LocationRecord l;
  l.id = s.i64(0);
  l.reference_id = s.i64(1);
  l.created_unix_ms = s.i64(2);
  l.done = s.i64(3) != 0;
  l.ok = s.i64(4) != 0;
  l.message = s.text(5);
  l.pose = {s.d(6), s.d(7), s.d(8)};
  l.sigma_x_m = s.d(9);
  l.sigma_y_m = s.d(10);
  l.sigma_theta_rad = s.d(11);
  l.x_determined = s.i64(12) != 0;
  l.y_determined = s.i64(13) != 0;
  l.theta_determined = s.i64(14) != 0;
  l.residual_rms_m = s.d(15);
  l.duration_s = s.d(16);
  l.calibration = s.text(17);
  l.method = s.text(18);
  l.trace_id = s.i64(19);
  l.alternatives = alternatives_from_json(s.text(20));
  return l;
}

// Binds the location's columns from 2 on (1 is the id or the reference, as the statement says).
void bind_location(Stmt& s, const LocationRecord& l) {
  s.bind(2, l.created_unix_ms)
      .bind(3, static_cast<std::int64_t>(l.done))
      .bind(4, static_cast<std::int64_t>(l.ok))
      .bind(5, l.message)
      .bind(6, l.pose.x_m)
      .bind(7, l.pose.y_m)
      .bind(8, l.pose.theta_rad)
      .bind(9, l.sigma_x_m)
      .bind(10, l.sigma_y_m)
      .bind(11, l.sigma_theta_rad)
      .bind(12, static_cast<std::int64_t>(l.x_determined))
      .bind(13, static_cast<std::int64_t>(l.y_determined))
      .bind(14, static_cast<std::int64_t>(l.theta_determined))
      .bind(15, l.residual_rms_m)
      .bind(16, l.duration_s)
      .bind(17, l.calibration)
      .bind(18, l.method)
      .bind(19, l.trace_id)
      .bind(20, alternatives_json(l.alternatives));
}

// Every column but the id, in the order bind_calibration() and read_calibration() use.
constexpr const char* kCalibrationColumns[] = {
    "created_unix_ms",
    "done",
    "ok",
    "message",
    "artefact",
    "backend",
    "only",
    "nominal_stiffness_json",
    "stiffness_json",
    "stiffness_sigma_json",
    "nominal_probe_stiffness_n_per_m",
    "probe_stiffness_n_per_m",
    "probe_stiffness_sigma",
    "zero_offset_json",
    "zero_offset_sigma_json",
    "origin_error_json",
    "tool_offset_error_x_m",
    "tool_offset_error_y_m",
    "tool_offset_error_z_m",
    "tip_radius_error_m",
    "condition_number",
    "residual_before_m",
    "residual_after_m",
    "unidentifiable_json",
    "warnings_json",
    "compliance_sum_json",
    "compliance_sum_names_json",
    "duration_s",
    "touches",
    "readings",
    "force_drift_x_n",
    "force_drift_y_n",
    "dead_band_json",
    "dead_band_sigma_json",
};

std::string calibration_columns() {
  std::string out;
  for (const char* c : kCalibrationColumns) out += out.empty() ? c : fmt::format(", {}", c);
  return out;
}

std::string calibration_marks() {
  std::string out;
  for (std::size_t i = 0; i < std::size(kCalibrationColumns); ++i) out += i == 0 ? "?" : ",?";
  return out;
}

template <typename T>
std::string json_list(const std::vector<T>& v) {
  return nlohmann::json(v).dump();
}

std::string vec3_list_json(const std::vector<tracker::Vec3>& v) {
  nlohmann::json j = nlohmann::json::array();
  for (const auto& e : v) j.push_back({e.x, e.y, e.z});
  return j.dump();
}

// Per-joint lists keep their length (a bad element reads as 0), so joint i stays joint i.
std::vector<double> doubles_from_json(const std::string& text) {
  return list_from_json<double>(text, [](const nlohmann::json& e, auto& out) {
    out.push_back(e.is_number() ? e.get<double>() : 0.0);
  });
}

std::vector<std::string> strings_from_json(const std::string& text) {
  return list_from_json<std::string>(text, [](const nlohmann::json& e, auto& out) {
    if (e.is_string()) out.push_back(e.get<std::string>());
  });
}

std::vector<tracker::Vec3> vec3s_from_json(const std::string& text) {
  return list_from_json<tracker::Vec3>(text, [](const nlohmann::json& e, auto& out) {
    out.push_back(is_triple(e)
                      ? tracker::Vec3{e[0].get<double>(), e[1].get<double>(), e[2].get<double>()}
                      : tracker::Vec3{});
  });
}

// Binds kCalibrationColumns from 1 on.
void bind_calibration(Stmt& s, const CalibrationRecord& r) {
  int i = 0;
  const auto i64 = [&](std::int64_t v) { s.bind(++i, v); };
  const auto real = [&](double v) { s.bind(++i, v); };
  const auto text = [&](const std::string& v) { s.bind(++i, v); };
  i64(r.created_unix_ms);
  i64(r.done ? 1 : 0);
  i64(r.ok ? 1 : 0);
  text(r.message);
  text(r.artefact);
  text(r.backend);
  i64(r.only);
  text(json_list(r.nominal_stiffness_nm_per_rad));
  text(json_list(r.stiffness_nm_per_rad));
  text(json_list(r.stiffness_sigma));
  real(r.nominal_probe_stiffness_n_per_m);
  real(r.probe_stiffness_n_per_m);
  real(r.probe_stiffness_sigma);
  text(json_list(r.zero_offset_rad));
  text(json_list(r.zero_offset_sigma_rad));
  text(vec3_list_json(r.origin_error_m));
  real(r.tool_offset_error_m.x);
  real(r.tool_offset_error_m.y);
  real(r.tool_offset_error_m.z);
  real(r.tip_radius_error_m);
  real(r.condition_number);
  real(r.residual_before_m);
  real(r.residual_after_m);
  text(json_list(r.unidentifiable));
  text(json_list(r.warnings));
  text(json_list(r.compliance_sum_m_per_n));
  text(json_list(r.compliance_sum_names));
  real(r.duration_s);
  i64(r.touches);
  i64(r.readings);
  real(r.force_drift_n.x);
  real(r.force_drift_n.y);
  text(json_list(r.dead_band_rad));
  text(json_list(r.dead_band_sigma_rad));
}

// Reads "id, " then kCalibrationColumns.
CalibrationRecord read_calibration(Stmt& s) {
  CalibrationRecord r;
  int i = 0;
  r.id = s.i64(i++);
  r.created_unix_ms = s.i64(i++);
  r.done = s.i64(i++) != 0;
  r.ok = s.i64(i++) != 0;
  r.message = s.text(i++);
  r.artefact = s.text(i++);
  r.backend = s.text(i++);
  r.only = static_cast<int>(s.i64(i++));
  r.nominal_stiffness_nm_per_rad = doubles_from_json(s.text(i++));
  r.stiffness_nm_per_rad = doubles_from_json(s.text(i++));
  r.stiffness_sigma = doubles_from_json(s.text(i++));
  r.nominal_probe_stiffness_n_per_m = s.d(i++);
  r.probe_stiffness_n_per_m = s.d(i++);
  r.probe_stiffness_sigma = s.d(i++);
  r.zero_offset_rad = doubles_from_json(s.text(i++));
  r.zero_offset_sigma_rad = doubles_from_json(s.text(i++));
  r.origin_error_m = vec3s_from_json(s.text(i++));
  r.tool_offset_error_m.x = s.d(i++);
  r.tool_offset_error_m.y = s.d(i++);
  r.tool_offset_error_m.z = s.d(i++);
  r.tip_radius_error_m = s.d(i++);
  r.condition_number = s.d(i++);
  r.residual_before_m = s.d(i++);
  r.residual_after_m = s.d(i++);
  r.unidentifiable = strings_from_json(s.text(i++));
  r.warnings = strings_from_json(s.text(i++));
  r.compliance_sum_m_per_n = doubles_from_json(s.text(i++));
  r.compliance_sum_names = strings_from_json(s.text(i++));
  r.duration_s = s.d(i++);
  r.touches = static_cast<std::uint32_t>(s.i64(i++));
  r.readings = static_cast<std::uint32_t>(s.i64(i++));
  r.force_drift_n.x = s.d(i++);
  r.force_drift_n.y = s.d(i++);
  r.dead_band_rad = doubles_from_json(s.text(i++));
  r.dead_band_sigma_rad = doubles_from_json(s.text(i++));
  return r;
}

// PRAGMA quick_check's findings ("ok" when none), at most `rows` of them, or why it could not
// run (a file that is not a database fails at the first statement).
std::string quick_check_of(sqlite3* db, int rows) {
  sqlite3_stmt* s = nullptr;
  const std::string sql = fmt::format("PRAGMA quick_check({})", rows);
  if (sqlite3_prepare_v2(db, sql.c_str(), -1, &s, nullptr) != SQLITE_OK) {
    std::string why = sqlite3_errmsg(db);
    sqlite3_finalize(s);
    return why;
  }
  std::string out;
  int r = 0;
  while ((r = sqlite3_step(s)) == SQLITE_ROW) {
    const auto* t = sqlite3_column_text(s, 0);
    if (!out.empty()) out += "; ";
    out += t != nullptr ? reinterpret_cast<const char*>(t) : "?";
  }
  if (r != SQLITE_DONE) out += (out.empty() ? "" : "; ") + std::string(sqlite3_errmsg(db));
  sqlite3_finalize(s);
  return out;
}

}  // namespace

bool StoreError::full() const noexcept { return (code_ & 0xff) == SQLITE_FULL; }

bool StoreError::damaged() const noexcept {
  return (code_ & 0xff) == SQLITE_CORRUPT || (code_ & 0xff) == SQLITE_NOTADB;
}

bool StoreError::transient() const noexcept {
  switch (code_ & 0xff) {
    case SQLITE_FULL:
    case SQLITE_IOERR:
    case SQLITE_BUSY:
    case SQLITE_LOCKED:
    case SQLITE_READONLY:
    case SQLITE_CANTOPEN:
      return true;
    default:
      return false;
  }
}

int control_character_position(std::string_view text) noexcept {
  int chars = 0;
  for (std::size_t i = 0; i < text.size(); ++i) {
    const auto c = static_cast<unsigned char>(text[i]);
    if ((c & 0xc0) == 0x80) continue;  // a UTF-8 continuation byte: same character
    if (c < 0x20 || c == 0x7f) return chars;
    // C1 controls, U+0080..U+009F, are 0xc2 0x80..0x9f in UTF-8.
    if (c == 0xc2 && i + 1 < text.size()) {
      const auto n = static_cast<unsigned char>(text[i + 1]);
      if (n >= 0x80 && n <= 0x9f) return chars;
    }
    ++chars;
  }
  return -1;
}

std::string StoreCheck::message() const {
  if (ok) return fmt::format("store {}: quick_check ok", path);
  return fmt::format(
      "store {}: the database is damaged or not a contourd database (PRAGMA quick_check: {}). "
      "Stop contourd and keep a copy of the file; then `contourd --db-recover --db {}` copies "
      "what can be read into a new database and keeps the damaged file beside it as "
      "{}.damaged-<time>, or move the file away to start with an empty store",
      path, detail, path, path);
}

Store::Store(const std::string& path) : Store(path, true) {}

Store::Store(const std::string& path, bool check) : path_(path) {
  if (sqlite3_open_v2(path.c_str(), &db_,
                      SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX,
                      nullptr) != SQLITE_OK) {
    const std::string msg = db_ ? sqlite3_errmsg(db_) : "out of memory";
    const int code = db_ ? sqlite3_extended_errcode(db_) : SQLITE_NOMEM;
    sqlite3_close(db_);
    db_ = nullptr;
    throw StoreError(fmt::format("store {}: cannot open: {}", path, msg), code);
  }
  sqlite3_busy_timeout(db_, 5000);
  // Before anything writes: a damaged file is reported, not migrated or restart-looped on.
  if (check) {
    const std::string found = quick_check_of(db_, 5);
    if (found != "ok") {
      sqlite3_close(db_);
      db_ = nullptr;
      throw StoreError(StoreCheck{false, path, found}.message(), SQLITE_CORRUPT);
    }
  }
  try {
    exec("PRAGMA journal_mode=WAL");
    exec("PRAGMA synchronous=NORMAL");
    exec("PRAGMA foreign_keys=ON");
    migrate();
    add_recording_columns();
  } catch (const std::exception& e) {
    const int code = sqlite3_extended_errcode(db_);
    sqlite3_close(db_);
    db_ = nullptr;
    throw StoreError(fmt::format("store {}: {}", path, e.what()), code);
  }
}

Store::~Store() {
  if (db_ != nullptr) sqlite3_close(db_);
}

void Store::exec(const char* sql) {
  char* err = nullptr;
  if (sqlite3_exec(db_, sql, nullptr, nullptr, &err) != SQLITE_OK) {
    std::string msg = err ? err : "unknown error";
    sqlite3_free(err);
    throw StoreError(msg, sqlite3_extended_errcode(db_));
  }
}

void Store::set_sync(int level) {
  if (level == sync_level_) return;
  exec(level >= 2 ? "PRAGMA synchronous=FULL" : "PRAGMA synchronous=NORMAL");
  sync_level_ = level;
}

void Store::begin(bool full) {
  // Set before BEGIN: the level in force at COMMIT decides whether the WAL is synced there.
  set_sync(full ? 2 : 1);
  exec("BEGIN IMMEDIATE");
}

void Store::commit() {
  exec("COMMIT");
  set_sync(1);
}

void Store::rollback() noexcept {
  if (sqlite3_get_autocommit(db_) == 0)
    (void)sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
  try {
    set_sync(1);
  } catch (const std::exception&) {
    // The next begin() sets the level again.
  }
}

int Store::schema_version() {
  std::lock_guard lock(mutex_);
  Stmt s(db_, "PRAGMA user_version");
  return s.step() ? static_cast<int>(s.i64(0)) : 0;
}

void Store::migrate() {
  int version = 0;
  {
    Stmt s(db_, "PRAGMA user_version");
    if (s.step()) version = static_cast<int>(s.i64(0));
  }
  if (version > kSchemaVersion)
    throw std::runtime_error(
        fmt::format("schema version {} is newer than this contourd ({}); "
                    "use a newer contourd or another --db",
                    version, kSchemaVersion));
  // Each step moves the schema from version i to i + 1 in one transaction.
  static const SchemaStep steps[] = {{{kSchemaV1}},
                                     {{kSchemaV2}},
                                     {{kSchemaV3Calibration, kSchemaV3Drift}},
                                     {{kSchemaV4DeadBand}}};
  for (int v = version; v < kSchemaVersion; ++v) {
    exec("BEGIN IMMEDIATE");
    try {
      for (const char* block : steps[v].blocks) exec(block);
      exec(fmt::format("PRAGMA user_version = {}", v + 1).c_str());
      exec("COMMIT");
    } catch (...) {
      rollback();
      throw;
    }
    spdlog::info("store {}: schema migrated to version {}", path_, v + 1);
  }
}

void Store::add_recording_columns() {
  // A contact replay's recording names the reference it followed and the location it was
  // replayed at. Added where missing, whatever the schema version (0: a trace of its own).
  bool parent = false, location = false;
  {
    Stmt s(db_, "PRAGMA table_info(contours)");
    while (s.step()) {
      const std::string name = s.text(1);
      parent = parent || name == "parent_id";
      location = location || name == "location_id";
    }
  }
  if (!parent) exec("ALTER TABLE contours ADD COLUMN parent_id INTEGER NOT NULL DEFAULT 0");
  if (!location) exec("ALTER TABLE contours ADD COLUMN location_id INTEGER NOT NULL DEFAULT 0");
}

int Store::mark_interrupted() {
  std::lock_guard lock(mutex_);
  begin(true);
  try {
    exec(
        "UPDATE contours SET point_count = (SELECT COUNT(*) FROM points WHERE contour_id = "
        "contours.id) "
        "WHERE in_progress = 1");
    Stmt s(db_,
           "UPDATE contours SET in_progress = 0, complete = 0, fault = ?, "
           "fault_message = 'interrupted: contourd stopped unexpectedly while recording' "
           "WHERE in_progress = 1");
    s.bind(1, static_cast<std::int64_t>(StoredFault::kCrash));
    s.step();
    const int n = sqlite3_changes(db_);
    commit();
    return n;
  } catch (...) {
    rollback();
    throw;
  }
}

std::int64_t Store::create_contour(const ContourMeta& m) {
  if (const int at = control_character_position(m.name); at >= 0)
    throw std::invalid_argument(
        fmt::format("contour name has a control character at position {}", at));
  std::lock_guard lock(mutex_);
  Stmt s(db_,
         "INSERT INTO contours (name, created_unix_ms, mode, direction, params_json, start_x_m, "
         "start_y_m, heading_rad, backend, object, joint_count, parent_id, location_id, "
         "calibration) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?)");
  s.bind(1, m.name)
      .bind(2, m.created_unix_ms)
      .bind(3, std::string(to_string(m.params.mode)))
      .bind(4, std::string(to_string(m.params.direction)))
      .bind(5, params_json(m.params))
      .bind(6, m.start_x_m)
      .bind(7, m.start_y_m)
      .bind(8, m.heading_rad)
      .bind(9, m.backend)
      .bind(10, m.object)
      .bind(11, static_cast<std::int64_t>(m.joint_count))
      .bind(12, m.parent_id)
      .bind(13, m.location_id)
      .bind(14, m.calibration);
  s.step();
  return sqlite3_last_insert_rowid(db_);
}

void Store::append_points(std::int64_t id, std::span<const tracker::ContourPoint> points) {
  if (points.empty()) return;
  std::lock_guard lock(mutex_);
  begin();
  try {
    Stmt s(db_,
           "INSERT OR REPLACE INTO points (contour_id, seq, t_s, x_m, y_m, raw_x_m, raw_y_m, fx_n, "
           "fy_n, normal_x, normal_y, q_rad) VALUES (?,?,?,?,?,?,?,?,?,?,?,?)");
    for (const auto& p : points) {
      s.reset();
      s.bind(1, id)
          .bind(2, static_cast<std::int64_t>(p.seq))
          .bind(3, p.t_s)
          .bind(4, p.p_m.x)
          .bind(5, p.p_m.y)
          .bind(6, p.p_raw_m.x)
          .bind(7, p.p_raw_m.y)
          .bind(8, p.f_table_n.x)
          .bind(9, p.f_table_n.y)
          .bind(10, p.n_in.x)
          .bind(11, p.n_in.y)
          .bind_blob(12, p.q_rad.v.data(), static_cast<int>(p.q_rad.n * sizeof(double)));
      s.step();
    }
    Stmt u(db_, "UPDATE contours SET point_count = point_count + ? WHERE id = ?");
    u.bind(1, static_cast<std::int64_t>(points.size())).bind(2, id);
    u.step();
    commit();
  } catch (...) {
    rollback();
    throw;
  }
}

tracker::ContourPoint drift_corrected(const tracker::ContourPoint& p, tracker::Vec2 db_n,
                                      const tracker::Kinematics& kin) noexcept {
  tracker::ContourPoint out = p;
  out.f_table_n = p.f_table_n - db_n;
  // The compensated tip centre is FK plus the deflection under the probe's force, -F: with the
  // force less db it lies C db further out (and the dead bands' sides follow the force).
  const tracker::Vec2 dc =
      kin.deflection_xy(p.q_rad, -out.f_table_n) - kin.deflection_xy(p.q_rad, -p.f_table_n);
  // The normal is the force's direction (friction tilt and all): it turns with the force.
  tracker::Vec2 n = p.n_in;
  if (p.f_table_n.norm() > 0.0 && out.f_table_n.norm() > 0.0) {
    const double turn =
        std::atan2(out.f_table_n.y, out.f_table_n.x) - std::atan2(p.f_table_n.y, p.f_table_n.x);
    n = p.n_in.rotated(turn);
  }
  const tracker::Vec2 dn = (n - p.n_in) * kin.spec().tip_radius_m;
  out.n_in = n;
  out.p_m = p.p_m + dc + dn;
  out.p_raw_m = p.p_raw_m + dn;
  return out;
}

void Store::correct_drift(std::int64_t id, const ForceDrift& d, const tracker::Kinematics& kin) {
  std::lock_guard lock(mutex_);
  begin();
  try {
    Stmt s(db_,
           "SELECT seq, t_s, x_m, y_m, raw_x_m, raw_y_m, fx_n, fy_n, normal_x, normal_y, q_rad "
           "FROM points WHERE contour_id = ? ORDER BY seq");
    s.bind(1, id);
    Stmt u(db_,
           "UPDATE points SET x_m = ?, y_m = ?, raw_x_m = ?, raw_y_m = ?, fx_n = ?, fy_n = ?, "
           "normal_x = ?, normal_y = ? WHERE contour_id = ? AND seq = ?");
    const double span_s = d.t1_s - d.t0_s;
    while (s.step()) {
      tracker::ContourPoint p;
      p.seq = static_cast<std::uint32_t>(s.i64(0));
      p.t_s = s.d(1);
      p.p_m = {s.d(2), s.d(3)};
      p.p_raw_m = {s.d(4), s.d(5)};
      p.f_table_n = {s.d(6), s.d(7)};
      p.n_in = {s.d(8), s.d(9)};
      int n = 0;
      const void* b = s.blob(10, n);
      p.q_rad.n =
          std::min<std::size_t>(static_cast<std::size_t>(n) / sizeof(double), tracker::kMaxJoints);
      if (b != nullptr) std::memcpy(p.q_rad.v.data(), b, p.q_rad.n * sizeof(double));
      const double share = span_s > 0.0 ? std::clamp((p.t_s - d.t0_s) / span_s, 0.0, 1.0) : 1.0;
      const tracker::ContourPoint c = drift_corrected(p, d.drift_n * share, kin);
      u.reset();
      u.bind(1, c.p_m.x)
          .bind(2, c.p_m.y)
          .bind(3, c.p_raw_m.x)
          .bind(4, c.p_raw_m.y)
          .bind(5, c.f_table_n.x)
          .bind(6, c.f_table_n.y)
          .bind(7, c.n_in.x)
          .bind(8, c.n_in.y)
          .bind(9, id)
          .bind(10, static_cast<std::int64_t>(p.seq));
      u.step();
    }
    Stmt m(db_, "UPDATE contours SET force_drift_x_n = ?, force_drift_y_n = ? WHERE id = ?");
    m.bind(1, d.drift_n.x).bind(2, d.drift_n.y).bind(3, id);
    m.step();
    commit();
  } catch (...) {
    rollback();
    throw;
  }
}

void Store::finish_contour(std::int64_t id, bool closed, bool complete, int fault,
                           const std::string& fault_message, double duration_s) {
  std::lock_guard lock(mutex_);
  // FULL: this commit syncs the WAL, and with it every batch of the contour before it.
  begin(true);
  try {
    finish_contour_locked(id, closed, complete, fault, fault_message, duration_s);
    commit();
  } catch (...) {
    rollback();
    throw;
  }
}

void Store::finish_contour_locked(std::int64_t id, bool closed, bool complete, int fault,
                                  const std::string& fault_message, double duration_s) {
  double perimeter = 0.0;
  std::int64_t n = 0;
  {
    Stmt s(db_, "SELECT x_m, y_m FROM points WHERE contour_id = ? ORDER BY seq");
    s.bind(1, id);
    double x0 = 0, y0 = 0, px = 0, py = 0;
    while (s.step()) {
      const double x = s.d(0), y = s.d(1);
      if (n == 0) {
        x0 = x;
        y0 = y;
      } else
        perimeter += std::hypot(x - px, y - py);
      px = x;
      py = y;
      ++n;
    }
    if (closed && n > 2) perimeter += std::hypot(x0 - px, y0 - py);
  }
  Stmt u(db_,
         "UPDATE contours SET in_progress = 0, closed = ?, complete = ?, fault = ?, fault_message "
         "= ?, "
         "duration_s = ?, perimeter_m = ?, point_count = ? WHERE id = ?");
  u.bind(1, static_cast<std::int64_t>(closed))
      .bind(2, static_cast<std::int64_t>(complete))
      .bind(3, static_cast<std::int64_t>(fault))
      .bind(4, fault_message)
      .bind(5, duration_s)
      .bind(6, perimeter)
      .bind(7, n)
      .bind(8, id);
  u.step();
}

std::optional<ContourMeta> Store::get(std::int64_t id) {
  std::lock_guard lock(mutex_);
  Stmt s(db_, fmt::format("SELECT {} FROM contours WHERE id = ?", kMetaColumns).c_str());
  s.bind(1, id);
  if (!s.step()) return std::nullopt;
  return read_meta(s);
}

std::vector<ContourMeta> Store::list(std::uint32_t offset, std::uint32_t limit) {
  std::lock_guard lock(mutex_);
  Stmt s(db_, fmt::format("SELECT {} FROM contours ORDER BY id DESC LIMIT ? OFFSET ?", kMetaColumns)
                  .c_str());
  s.bind(1, static_cast<std::int64_t>(limit)).bind(2, static_cast<std::int64_t>(offset));
  std::vector<ContourMeta> out;
  while (s.step()) out.push_back(read_meta(s));
  return out;
}

std::uint32_t Store::count() {
  std::lock_guard lock(mutex_);
  Stmt s(db_, "SELECT COUNT(*) FROM contours");
  return s.step() ? static_cast<std::uint32_t>(s.i64(0)) : 0;
}

std::vector<tracker::ContourPoint> Store::points(std::int64_t id, std::uint32_t offset,
                                                 std::uint32_t limit) {
  std::lock_guard lock(mutex_);
  Stmt s(db_,
         "SELECT seq, t_s, x_m, y_m, raw_x_m, raw_y_m, fx_n, fy_n, normal_x, normal_y, q_rad FROM "
         "points "
         "WHERE contour_id = ? ORDER BY seq LIMIT ? OFFSET ?");
  s.bind(1, id)
      .bind(2, static_cast<std::int64_t>(limit))
      .bind(3, static_cast<std::int64_t>(offset));
  std::vector<tracker::ContourPoint> out;
  while (s.step()) {
    tracker::ContourPoint p;
    p.seq = static_cast<std::uint32_t>(s.i64(0));
    p.t_s = s.d(1);
    p.p_m = {s.d(2), s.d(3)};
    p.p_raw_m = {s.d(4), s.d(5)};
    p.f_table_n = {s.d(6), s.d(7)};
    p.n_in = {s.d(8), s.d(9)};
    int n = 0;
    const void* b = s.blob(10, n);
    p.q_rad.n =
        std::min<std::size_t>(static_cast<std::size_t>(n) / sizeof(double), tracker::kMaxJoints);
    if (b != nullptr) std::memcpy(p.q_rad.v.data(), b, p.q_rad.n * sizeof(double));
    out.push_back(p);
  }
  return out;
}

bool Store::remove(std::int64_t id) {
  std::lock_guard lock(mutex_);
  begin(true);
  try {
    Stmt s(db_, "DELETE FROM contours WHERE id = ?");
    s.bind(1, id);
    s.step();
    const bool found = sqlite3_changes(db_) > 0;
    commit();
    return found;
  } catch (...) {
    rollback();
    throw;
  }
}

void Store::write_touches(std::int64_t location_id, const std::vector<LocationTouch>& touches) {
  Stmt del(db_, "DELETE FROM location_touches WHERE location_id = ?");
  del.bind(1, location_id);
  del.step();
  Stmt s(db_,
         "INSERT INTO location_touches (location_id, seq, found, x_m, y_m, fx_n, fy_n, "
         "residual_m, q_rad) VALUES (?,?,?,?,?,?,?,?,?)");
  for (std::size_t i = 0; i < touches.size(); ++i) {
    const auto& t = touches[i];
    s.reset();
    s.bind(1, location_id)
        .bind(2, static_cast<std::int64_t>(i))
        .bind(3, static_cast<std::int64_t>(t.found))
        .bind(4, t.x_m)
        .bind(5, t.y_m)
        .bind(6, t.fx_n)
        .bind(7, t.fy_n)
        .bind(8, t.residual_m)
        .bind_blob(9, t.q_rad.v.data(), static_cast<int>(t.q_rad.n * sizeof(double)));
    s.step();
  }
}

std::int64_t Store::add_location(const LocationRecord& l) {
  std::lock_guard lock(mutex_);
  begin(true);
  try {
    Stmt s(db_,
           "INSERT INTO locations (reference_id, created_unix_ms, done, ok, message, x_m, y_m, "
           "theta_rad, sigma_x_m, sigma_y_m, sigma_theta_rad, x_determined, y_determined, "
           "theta_determined, residual_rms_m, duration_s, calibration, method, trace_id, "
           "alternatives_json) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)");
    s.bind(1, l.reference_id);
    bind_location(s, l);
    s.step();
    const std::int64_t id = sqlite3_last_insert_rowid(db_);
    write_touches(id, l.touches);
    commit();
    return id;
  } catch (...) {
    rollback();
    throw;
  }
}

bool Store::update_location(const LocationRecord& l) {
  std::lock_guard lock(mutex_);
  begin(true);
  try {
    Stmt s(db_,
           "UPDATE locations SET created_unix_ms = ?2, done = ?3, ok = ?4, message = ?5, x_m = ?6, "
           "y_m = ?7, theta_rad = ?8, sigma_x_m = ?9, sigma_y_m = ?10, sigma_theta_rad = ?11, "
           "x_determined = ?12, y_determined = ?13, theta_determined = ?14, residual_rms_m = "
           "?15, duration_s = ?16, calibration = ?17, method = ?18, trace_id = ?19, "
           "alternatives_json = ?20 WHERE id = ?1");
    s.bind(1, l.id);
    bind_location(s, l);
    s.step();
    const bool found = sqlite3_changes(db_) > 0;
    if (found) write_touches(l.id, l.touches);
    commit();
    return found;
  } catch (...) {
    rollback();
    throw;
  }
}

std::optional<LocationRecord> Store::get_location(std::int64_t id) {
  std::lock_guard lock(mutex_);
  Stmt s(db_, fmt::format("SELECT {} FROM locations WHERE id = ?", kLocationColumns).c_str());
  s.bind(1, id);
  if (!s.step()) return std::nullopt;
  LocationRecord l = read_location(s);
  Stmt t(db_,
         "SELECT found, x_m, y_m, fx_n, fy_n, residual_m, q_rad FROM location_touches WHERE "
         "location_id = ? ORDER BY seq");
  t.bind(1, id);
  while (t.step()) {
    LocationTouch touch;
    touch.found = t.i64(0) != 0;
    touch.x_m = t.d(1);
    touch.y_m = t.d(2);
    touch.fx_n = t.d(3);
    touch.fy_n = t.d(4);
    touch.residual_m = t.d(5);
    int n = 0;
    const void* b = t.blob(6, n);
    touch.q_rad.n =
        std::min<std::size_t>(static_cast<std::size_t>(n) / sizeof(double), tracker::kMaxJoints);
    if (b != nullptr) std::memcpy(touch.q_rad.v.data(), b, touch.q_rad.n * sizeof(double));
    l.touches.push_back(touch);
  }
  return l;
}

std::vector<LocationRecord> Store::list_locations(std::int64_t reference_id, std::uint32_t offset,
                                                  std::uint32_t limit) {
  std::lock_guard lock(mutex_);
  Stmt s(db_, fmt::format("SELECT {} FROM locations WHERE ?1 = 0 OR reference_id = ?1 ORDER BY "
                          "id DESC LIMIT ?2 OFFSET ?3",
                          kLocationColumns)
                  .c_str());
  s.bind(1, reference_id)
      .bind(2, static_cast<std::int64_t>(limit))
      .bind(3, static_cast<std::int64_t>(offset));
  std::vector<LocationRecord> out;
  while (s.step()) out.push_back(read_location(s));
  return out;
}

std::uint32_t Store::count_locations(std::int64_t reference_id) {
  std::lock_guard lock(mutex_);
  Stmt s(db_, "SELECT COUNT(*) FROM locations WHERE ?1 = 0 OR reference_id = ?1");
  s.bind(1, reference_id);
  return s.step() ? static_cast<std::uint32_t>(s.i64(0)) : 0;
}

int Store::mark_locations_interrupted() {
  std::lock_guard lock(mutex_);
  exec(
      "UPDATE locations SET done = 1, ok = 0, message = 'interrupted: contourd stopped while "
      "locating' WHERE done = 0");
  return sqlite3_changes(db_);
}

// ---------------------------------------------------------------------------------------------

StoreWriter::StoreWriter(Store& store, rt::SpscRing<StoreRecord>& ring, std::uint32_t batch_points,
                         double batch_interval_s)
    : StoreWriter(store, ring, batch_points, batch_interval_s, 0) {}

StoreWriter::StoreWriter(Store& store, rt::SpscRing<StoreRecord>& ring, std::uint32_t batch_points,
                         double batch_interval_s, std::uint32_t keep_contours)
    : store_(store),
      ring_(ring),
      batch_points_(batch_points),
      batch_interval_s_(batch_interval_s),
      keep_contours_(keep_contours) {
  batch_.reserve(batch_points_);
  held_.reserve(static_cast<std::size_t>(batch_points_) * 2);
  thread_ = std::thread([this] { run(); });
}

StoreWriter::~StoreWriter() { stop(); }

void StoreWriter::stop() {
  stop_.store(true, std::memory_order_release);
  if (thread_.joinable()) thread_.join();
  if (!held_.empty())
    spdlog::error("store: {} record(s) could not be written before the stop and are lost ({})",
                  held_.size(), last_error());
}

void StoreWriter::set_fault_handler(std::function<void(std::int64_t, const std::string&)> handler) {
  on_fault_ = std::move(handler);
}

void StoreWriter::set_fault_cause(std::function<std::string(int)> cause) {
  fault_cause_ = std::move(cause);
}

std::uint64_t StoreWriter::committed(std::int64_t id) const noexcept {
  return last_id_.load(std::memory_order_acquire) == id
             ? last_committed_.load(std::memory_order_acquire)
             : 0;
}

std::string StoreWriter::last_error() const {
  std::lock_guard lock(error_mutex_);
  return error_;
}

void StoreWriter::note_error(const std::string& what, std::int64_t contour_id, bool held) {
  bool repeated = false;
  {
    std::lock_guard lock(error_mutex_);
    repeated = error_ == what;
    error_ = what;
  }
  retrying_ = retrying_ || held;
  if (!repeated) {  // once per error, not once per retry
    if (held)
      spdlog::error(
          "{} (contour {}: its records are kept in memory and written once the store "
          "accepts them)",
          what, contour_id);
    else
      spdlog::error("{}", what);
  }
  // A contour still recording cannot be kept up with: retreat it (once per contour). One whose
  // end is already held has stopped recording.
  if (!held || !on_fault_ || contour_id == 0 || contour_id == faulted_id_) return;
  const bool ended = std::any_of(held_.begin(), held_.end(), [&](const StoreRecord& r) {
    return r.kind == StoreRecord::Kind::kEnd && r.contour_id == contour_id;
  });
  if (ended) return;
  faulted_id_ = contour_id;
  on_fault_(contour_id, what);
}

bool StoreWriter::write_held() {
  std::size_t i = 0;
  bool did = false;
  while (i < held_.size()) {
    const StoreRecord& r = held_[i];
    const std::int64_t id = r.contour_id;
    try {
      if (r.kind == StoreRecord::Kind::kPoint) {
        // One batch: the run of points of this contour, at most batch_points_ of them.
        batch_.clear();
        std::size_t j = i;
        while (j < held_.size() && held_[j].kind == StoreRecord::Kind::kPoint &&
               held_[j].contour_id == id && batch_.size() < batch_points_)
          batch_.push_back(held_[j++].point);
        store_.append_points(id, batch_);
        if (last_id_.load(std::memory_order_relaxed) != id) {
          last_committed_.store(0, std::memory_order_relaxed);
          last_id_.store(id, std::memory_order_release);
        }
        last_committed_.fetch_add(batch_.size(), std::memory_order_acq_rel);
        i = j;
      } else {
        if (r.drift_kin != nullptr) store_.correct_drift(id, r.drift, *r.drift_kin);
        std::string message = word(r.note);
        if (r.fault != 0 && fault_cause_) {
          if (const std::string cause = fault_cause_(r.fault); !cause.empty())
            message += " [" + cause + "]";
        }
        store_.finish_contour(id, r.closed, r.complete, r.fault, message, r.duration_s);
        if (keep_contours_ > 0) {
          if (const int n = store_.apply_retention(keep_contours_); n > 0)
            spdlog::info("store: {} old contour(s) deleted (keep_contours = {})", n,
                         keep_contours_);
        }
        ended_.fetch_add(1, std::memory_order_acq_rel);
        ++i;
      }
      did = true;
    } catch (const StoreError& e) {
      if (e.transient()) {
        note_error(e.what(), id, true);
        break;  // keep this record and every later one, in order, for the next try
      }
      note_error(e.what(), id, false);
      if (r.kind == StoreRecord::Kind::kEnd) ended_.fetch_add(1, std::memory_order_acq_rel);
      i = r.kind == StoreRecord::Kind::kPoint ? i + std::max<std::size_t>(batch_.size(), 1) : i + 1;
      did = true;
    } catch (const std::exception& e) {
      // Not SQLite's (a bug, bad data): retrying the same records cannot help.
      note_error(e.what(), id, false);
      if (r.kind == StoreRecord::Kind::kEnd) ended_.fetch_add(1, std::memory_order_acq_rel);
      i = r.kind == StoreRecord::Kind::kPoint ? i + std::max<std::size_t>(batch_.size(), 1) : i + 1;
      did = true;
    }
  }
  held_.erase(held_.begin(), held_.begin() + static_cast<std::ptrdiff_t>(i));
  held_count_.store(held_.size(), std::memory_order_release);
  if (held_.empty() && did && retrying_) {
    std::lock_guard lock(error_mutex_);
    spdlog::info("store: every held record written; the store accepts writes again after: {}",
                 error_);
    error_.clear();
    retrying_ = false;
  }
  return did;
}

// Returns true if it wrote or applied anything.
bool StoreWriter::drain_once() {
  StoreRecord r;
  while (ring_.try_pop(r)) held_.push_back(r);
  held_count_.store(held_.size(), std::memory_order_release);
  return write_held();
}

void StoreWriter::run() {
  const auto interval = std::chrono::duration<double>(batch_interval_s_);
  auto next = std::chrono::steady_clock::now();
  while (!stop_.load(std::memory_order_acquire)) {
    next += std::chrono::duration_cast<std::chrono::steady_clock::duration>(interval);
    // Wake early if a full batch is waiting.
    while (std::chrono::steady_clock::now() < next && ring_.size_approx() < batch_points_ &&
           !stop_.load(std::memory_order_acquire))
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    drain_once();
    const auto now = std::chrono::steady_clock::now();
    if (next < now) next = now;
  }
  drain_once();
}

std::int64_t Store::create_calibration(const CalibrationRecord& r) {
  std::lock_guard lock(mutex_);
  begin(true);
  try {
    Stmt s(db_, fmt::format("INSERT INTO calibrations ({}) VALUES ({})", calibration_columns(),
                            calibration_marks())
                    .c_str());
    bind_calibration(s, r);
    s.step();
    const std::int64_t id = sqlite3_last_insert_rowid(db_);
    commit();
    return id;
  } catch (...) {
    rollback();
    throw;
  }
}

void Store::update_calibration(const CalibrationRecord& r) {
  std::lock_guard lock(mutex_);
  std::string sets;
  for (const char* c : kCalibrationColumns)
    sets += fmt::format("{}{} = ?", sets.empty() ? "" : ", ", c);
  Stmt s(db_, fmt::format("UPDATE calibrations SET {} WHERE id = ?{}", sets,
                          std::size(kCalibrationColumns) + 1)
                  .c_str());
  begin(true);
  try {
    bind_calibration(s, r);
    s.bind(static_cast<int>(std::size(kCalibrationColumns)) + 1, r.id);
    s.step();
    if (sqlite3_changes(db_) == 0)
      throw std::runtime_error(fmt::format("store: no calibration {} to update", r.id));
    commit();
  } catch (...) {
    rollback();
    throw;
  }
}

std::optional<CalibrationRecord> Store::get_calibration(std::int64_t id) {
  std::lock_guard lock(mutex_);
  Stmt s(
      db_,
      fmt::format("SELECT id, {} FROM calibrations WHERE id = ?", calibration_columns()).c_str());
  s.bind(1, id);
  if (!s.step()) return std::nullopt;
  return read_calibration(s);
}

std::vector<CalibrationRecord> Store::list_calibrations(std::uint32_t offset, std::uint32_t limit) {
  std::lock_guard lock(mutex_);
  Stmt s(db_, fmt::format("SELECT id, {} FROM calibrations ORDER BY id DESC LIMIT ? OFFSET ?",
                          calibration_columns())
                  .c_str());
  s.bind(1, static_cast<std::int64_t>(limit)).bind(2, static_cast<std::int64_t>(offset));
  std::vector<CalibrationRecord> out;
  while (s.step()) out.push_back(read_calibration(s));
  return out;
}

std::uint32_t Store::count_calibrations() {
  std::lock_guard lock(mutex_);
  Stmt s(db_, "SELECT COUNT(*) FROM calibrations");
  return s.step() ? static_cast<std::uint32_t>(s.i64(0)) : 0U;
}

void Store::set_active_calibration(std::int64_t id) {
  std::lock_guard lock(mutex_);
  Stmt s(db_,
         "INSERT INTO settings (key, value) VALUES ('active_calibration', ?) "
         "ON CONFLICT(key) DO UPDATE SET value = excluded.value");
  s.bind(1, std::to_string(id));
  set_sync(2);  // one statement, its own transaction: committed at FULL
  try {
    s.step();
  } catch (...) {
    rollback();
    throw;
  }
  set_sync(1);
}

std::int64_t Store::active_calibration() {
  std::lock_guard lock(mutex_);
  Stmt s(db_, "SELECT value FROM settings WHERE key = 'active_calibration'");
  if (!s.step()) return 0;
  try {
    return std::stoll(s.text(0));
  } catch (const std::exception&) {
    return 0;  // written only by set_active_calibration(); anything else reads as nominal
  }
}

int Store::mark_calibrations_interrupted() {
  std::lock_guard lock(mutex_);
  exec(
      "UPDATE calibrations SET done = 1, ok = 0, message = 'interrupted: contourd stopped "
      "before the calibration ended; nothing was applied' WHERE done = 0");
  return sqlite3_changes(db_);
}

int Store::apply_retention(std::uint32_t keep) {
  if (keep == 0) return 0;
  std::lock_guard lock(mutex_);
  begin(true);
  try {
    // Beyond the newest `keep`: ended contours that no location refers to (as its reference or
    // its fallback trace). Their points go with them (ON DELETE CASCADE).
    Stmt s(db_,
           "DELETE FROM contours WHERE in_progress = 0 "
           "AND id NOT IN (SELECT id FROM contours ORDER BY id DESC LIMIT ?) "
           "AND id NOT IN (SELECT reference_id FROM locations) "
           "AND id NOT IN (SELECT trace_id FROM locations)");
    s.bind(1, static_cast<std::int64_t>(keep));
    s.step();
    const int n = sqlite3_changes(db_);
    commit();
    return n;
  } catch (...) {
    rollback();
    throw;
  }
}

std::optional<std::uint64_t> Store::free_bytes() const {
  std::filesystem::path dir = std::filesystem::path(path_).parent_path();
  if (dir.empty()) dir = ".";
  struct statvfs st {};
  if (::statvfs(dir.c_str(), &st) != 0) return std::nullopt;
  return static_cast<std::uint64_t>(st.f_bavail) * static_cast<std::uint64_t>(st.f_frsize);
}

void Store::set_max_page_count(std::uint32_t pages) {
  std::lock_guard lock(mutex_);
  if (pages == 0) return;
  Stmt s(db_, fmt::format("PRAGMA max_page_count = {}", pages).c_str());
  (void)s.step();
}

StoreCheck Store::check(const std::string& path) {
  StoreCheck out;
  out.path = path;
  if (!std::filesystem::exists(path)) {
    out.detail = "no such file";
    return out;
  }
  sqlite3* db = nullptr;
  if (sqlite3_open_v2(path.c_str(), &db, SQLITE_OPEN_READONLY, nullptr) != SQLITE_OK) {
    out.detail = db ? sqlite3_errmsg(db) : "out of memory";
    sqlite3_close(db);
    return out;
  }
  out.detail = quick_check_of(db, 20);
  out.ok = out.detail == "ok";
  sqlite3_close(db);
  return out;
}

namespace {

struct Copied {
  std::uint64_t rows = 0;
  std::uint64_t refused = 0;  ///< rows read but not accepted by the new schema
  std::string error;          ///< why reading stopped early, empty if it did not
};

std::vector<std::string> column_names(sqlite3* db, const std::string& table) {
  std::vector<std::string> out;
  sqlite3_stmt* s = nullptr;
  const std::string sql = fmt::format("PRAGMA table_info({})", table);
  if (sqlite3_prepare_v2(db, sql.c_str(), -1, &s, nullptr) == SQLITE_OK)
    while (sqlite3_step(s) == SQLITE_ROW)
      out.emplace_back(reinterpret_cast<const char*>(sqlite3_column_text(s, 1)));
  sqlite3_finalize(s);
  return out;
}

// Copies the rows of `table` in `src` (those with `key_column` = `key` if one is named) into
// the same table of `dst`, the columns both have, row by row: a row the new schema refuses is
// counted and skipped; a read error ends the copy there, keeping what came before.
Copied copy_rows(sqlite3* src, sqlite3* dst, const std::string& table, const char* key_column,
                 std::int64_t key) {
  Copied out;
  const auto want = column_names(dst, table);
  const auto have = column_names(src, table);
  std::string cols, marks;
  for (const auto& c : want)
    if (std::find(have.begin(), have.end(), c) != have.end()) {
      cols += (cols.empty() ? "" : ", ") + c;
      marks += marks.empty() ? "?" : ",?";
    }
  if (cols.empty()) {
    out.error = have.empty() ? "not readable (or not there)" : "no columns in common";
    return out;
  }
  std::string select = fmt::format("SELECT {} FROM {}", cols, table);
  if (key_column != nullptr) select += fmt::format(" WHERE {} = ?", key_column);
  sqlite3_stmt* r = nullptr;
  sqlite3_stmt* w = nullptr;
  if (sqlite3_prepare_v2(src, select.c_str(), -1, &r, nullptr) != SQLITE_OK) {
    out.error = sqlite3_errmsg(src);
    sqlite3_finalize(r);
    return out;
  }
  const std::string insert = fmt::format("INSERT INTO {} ({}) VALUES ({})", table, cols, marks);
  if (sqlite3_prepare_v2(dst, insert.c_str(), -1, &w, nullptr) != SQLITE_OK) {
    out.error = sqlite3_errmsg(dst);
    sqlite3_finalize(r);
    sqlite3_finalize(w);
    return out;
  }
  if (key_column != nullptr) sqlite3_bind_int64(r, 1, key);
  const int n = sqlite3_column_count(r);
  int rc = 0;
  while ((rc = sqlite3_step(r)) == SQLITE_ROW) {
    sqlite3_reset(w);
    for (int i = 0; i < n; ++i) sqlite3_bind_value(w, i + 1, sqlite3_column_value(r, i));
    if (sqlite3_step(w) == SQLITE_DONE)
      ++out.rows;
    else
      ++out.refused;
  }
  if (rc != SQLITE_DONE) out.error = sqlite3_errmsg(src);
  sqlite3_finalize(r);
  sqlite3_finalize(w);
  return out;
}

std::vector<std::int64_t> ids_of(sqlite3* db, const char* sql) {
  std::vector<std::int64_t> out;
  sqlite3_stmt* s = nullptr;
  if (sqlite3_prepare_v2(db, sql, -1, &s, nullptr) == SQLITE_OK)
    while (sqlite3_step(s) == SQLITE_ROW) out.push_back(sqlite3_column_int64(s, 0));
  sqlite3_finalize(s);
  return out;
}

}  // namespace

StoreRecovery Store::recover(const std::string& path) {
  namespace fs = std::filesystem;
  StoreRecovery out;
  if (!fs::exists(path))
    throw StoreError(fmt::format("store {}: no such file to recover", path), SQLITE_CANTOPEN);
  out.old_path = fmt::format("{}.damaged-{}", path, static_cast<long long>(std::time(nullptr)));
  // The WAL and its index go with the file: together they are the old database.
  for (const char* suffix : {"", "-wal", "-shm"}) {
    const std::string from = path + suffix;
    std::error_code ec;
    if (!fs::exists(from, ec)) continue;
    fs::rename(from, out.old_path + suffix, ec);
    if (ec)
      throw StoreError(fmt::format("store {}: cannot rename {} to {}: {}", path, from,
                                   out.old_path + suffix, ec.message()),
                       SQLITE_CANTOPEN);
  }
  sqlite3* src = nullptr;
  if (sqlite3_open_v2(out.old_path.c_str(), &src, SQLITE_OPEN_READONLY, nullptr) != SQLITE_OK) {
    const std::string why = src ? sqlite3_errmsg(src) : "out of memory";
    sqlite3_close(src);
    throw StoreError(fmt::format("store {}: cannot open {}: {}", path, out.old_path, why),
                     SQLITE_CANTOPEN);
  }
  Store fresh(path, false);
  std::lock_guard lock(fresh.mutex_);
  sqlite3* dst = fresh.db_;
  std::string detail;
  const auto note = [&](const std::string& what, const Copied& c) {
    out.unreadable_rows += c.refused + (c.error.empty() ? 0 : 1);
    if (!c.error.empty() || c.refused > 0)
      detail += fmt::format("{}: {} copied{}{}\n", what, c.rows,
                            c.refused ? fmt::format(", {} refused", c.refused) : "",
                            c.error.empty() ? "" : ", then unreadable: " + c.error);
  };
  try {
    fresh.begin();
    const Copied contours = copy_rows(src, dst, "contours", nullptr, 0);
    out.contours = contours.rows;
    note("contours", contours);
    // Points contour by contour: damage in one contour's pages leaves the others readable.
    for (const std::int64_t id : ids_of(dst, "SELECT id FROM contours ORDER BY id")) {
      const Copied p = copy_rows(src, dst, "points", "contour_id", id);
      out.points += p.rows;
      note(fmt::format("points of contour {}", id), p);
    }
    fresh.exec(
        "UPDATE contours SET point_count = (SELECT COUNT(*) FROM points WHERE contour_id = "
        "contours.id)");
    const Copied locations = copy_rows(src, dst, "locations", nullptr, 0);
    out.locations = locations.rows;
    note("locations", locations);
    for (const std::int64_t id : ids_of(dst, "SELECT id FROM locations ORDER BY id"))
      note(fmt::format("touches of location {}", id),
           copy_rows(src, dst, "location_touches", "location_id", id));
    const Copied calibrations = copy_rows(src, dst, "calibrations", nullptr, 0);
    out.calibrations = calibrations.rows;
    note("calibrations", calibrations);
    note("settings", copy_rows(src, dst, "settings", nullptr, 0));
    fresh.commit();
  } catch (...) {
    fresh.rollback();
    sqlite3_close(src);
    throw;
  }
  sqlite3_close(src);
  out.detail = detail.empty() ? "every row was read" : detail;
  if (!out.detail.empty() && out.detail.back() == '\n') out.detail.pop_back();
  return out;
}

}  // namespace contourd::daemon
