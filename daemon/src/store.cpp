#include "contourd/daemon/store.hpp"

#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <sqlite3.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "contourd/daemon/params_map.hpp"

namespace contourd::daemon {
namespace {

class Stmt {
 public:
  Stmt(sqlite3* db, const char* sql) : db_(db) {
    if (sqlite3_prepare_v2(db, sql, -1, &s_, nullptr) != SQLITE_OK)
      throw std::runtime_error(fmt::format("store: preparing '{}': {}", sql, sqlite3_errmsg(db)));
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
    throw std::runtime_error(fmt::format("store: {}", sqlite3_errmsg(db_)));
  }
  void reset() {
    sqlite3_reset(s_);
    sqlite3_clear_bindings(s_);
  }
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
      throw std::runtime_error(fmt::format("store: bind: {}", sqlite3_errmsg(db_)));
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
    "point_count, joint_count, parent_id, location_id";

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
  return m;
}

}  // namespace

Store::Store(const std::string& path) : path_(path) {
  if (sqlite3_open_v2(path.c_str(), &db_,
                      SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX,
                      nullptr) != SQLITE_OK) {
    const std::string msg = db_ ? sqlite3_errmsg(db_) : "out of memory";
    sqlite3_close(db_);
    db_ = nullptr;
    throw std::runtime_error(fmt::format("store {}: cannot open: {}", path, msg));
  }
  sqlite3_busy_timeout(db_, 5000);
  try {
    exec("PRAGMA journal_mode=WAL");
    exec("PRAGMA synchronous=NORMAL");
    exec("PRAGMA foreign_keys=ON");
    migrate();
    add_recording_columns();
  } catch (const std::exception& e) {
    sqlite3_close(db_);
    db_ = nullptr;
    throw std::runtime_error(fmt::format("store {}: {}", path, e.what()));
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
    throw std::runtime_error(msg);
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
  static constexpr const char* kSteps[] = {kSchemaV1};
  for (int v = version; v < kSchemaVersion; ++v) {
    exec("BEGIN IMMEDIATE");
    try {
      exec(kSteps[v]);
      exec(fmt::format("PRAGMA user_version = {}", v + 1).c_str());
      exec("COMMIT");
    } catch (...) {
      exec("ROLLBACK");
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
  exec("BEGIN IMMEDIATE");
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
    exec("COMMIT");
    return n;
  } catch (...) {
    exec("ROLLBACK");
    throw;
  }
}

std::int64_t Store::create_contour(const ContourMeta& m) {
  std::lock_guard lock(mutex_);
  Stmt s(db_,
         "INSERT INTO contours (name, created_unix_ms, mode, direction, params_json, start_x_m, "
         "start_y_m, heading_rad, backend, object, joint_count, parent_id, location_id) "
         "VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?)");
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
      .bind(13, m.location_id);
  s.step();
  return sqlite3_last_insert_rowid(db_);
}

void Store::append_points(std::int64_t id, std::span<const tracker::ContourPoint> points) {
  if (points.empty()) return;
  std::lock_guard lock(mutex_);
  exec("BEGIN IMMEDIATE");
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
    exec("COMMIT");
  } catch (...) {
    exec("ROLLBACK");
    throw;
  }
}

void Store::finish_contour(std::int64_t id, bool closed, bool complete, int fault,
                           const std::string& fault_message, double duration_s) {
  std::lock_guard lock(mutex_);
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
  Stmt s(db_, "DELETE FROM contours WHERE id = ?");
  s.bind(1, id);
  s.step();
  return sqlite3_changes(db_) > 0;
}

// ---------------------------------------------------------------------------------------------

StoreWriter::StoreWriter(Store& store, rt::SpscRing<StoreRecord>& ring, std::uint32_t batch_points,
                         double batch_interval_s)
    : store_(store), ring_(ring), batch_points_(batch_points), batch_interval_s_(batch_interval_s) {
  batch_.reserve(batch_points_);
  thread_ = std::thread([this] { run(); });
}

StoreWriter::~StoreWriter() { stop(); }

void StoreWriter::stop() {
  stop_.store(true, std::memory_order_release);
  if (thread_.joinable()) thread_.join();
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

// Returns true if it wrote or applied anything.
bool StoreWriter::drain_once() {
  bool did = false;
  auto flush = [&] {
    if (batch_.empty()) return;
    try {
      store_.append_points(batch_id_, batch_);
      if (last_id_.load(std::memory_order_relaxed) != batch_id_) {
        last_committed_.store(0, std::memory_order_relaxed);
        last_id_.store(batch_id_, std::memory_order_release);
      }
      last_committed_.fetch_add(batch_.size(), std::memory_order_acq_rel);
    } catch (const std::exception& e) {
      std::lock_guard lock(error_mutex_);
      error_ = e.what();
      spdlog::error("{}", e.what());
    }
    batch_.clear();
    did = true;
  };
  StoreRecord r;
  while (ring_.try_pop(r)) {
    if (r.kind == StoreRecord::Kind::kPoint) {
      if (r.contour_id != batch_id_) {
        flush();
        batch_id_ = r.contour_id;
      }
      batch_.push_back(r.point);
      if (batch_.size() >= batch_points_) flush();
    } else {
      flush();
      try {
        store_.finish_contour(r.contour_id, r.closed, r.complete, r.fault, word(r.note),
                              r.duration_s);
      } catch (const std::exception& e) {
        std::lock_guard lock(error_mutex_);
        error_ = e.what();
        spdlog::error("{}", e.what());
      }
      ended_.fetch_add(1, std::memory_order_acq_rel);
      did = true;
    }
  }
  flush();
  return did;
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

}  // namespace contourd::daemon
