#pragma once
/// @file
/// The contour store: SQLite in WAL mode, schema versioned by PRAGMA user_version and migrated
/// on open. Positions and forces are SI (m, N) in the database; the API converts to mm.

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <mutex>
#include <optional>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "contourd/daemon/tracker_wording.hpp"
#include "contourd/rt/spsc_ring.hpp"
#include "contourd/tracker/contour.hpp"
#include "contourd/tracker/kinematics.hpp"
#include "contourd/tracker/params.hpp"

struct sqlite3;

namespace contourd::daemon {

/// Fault codes as stored (and as contour.v1.Fault numbers them): the tracker's FaultCode values
/// plus the daemon's own.
enum class StoredFault : int {
  kNone = 0,
  kShutdown = 13,   ///< the daemon stopped during the trace (safe stop)
  kCrash = 14,      ///< the daemon died during the trace (found in progress on start)
  kStore = 17,      ///< the store could not write (disk full, I/O error): the trace retreated
  kLeaseLost = 18,  ///< the lease holder vanished mid-trace past the grace (safe stop)
};

/// A store failure with SQLite's (extended) result code, so that a caller can tell a full disk
/// from a bug. The message names the database and what failed.
class StoreError : public std::runtime_error {
 public:
  StoreError(const std::string& what, int sqlite_code)
      : std::runtime_error(what), code_(sqlite_code) {}
  /// SQLite's extended result code (SQLITE_FULL, SQLITE_IOERR_WRITE ...).
  [[nodiscard]] int code() const noexcept { return code_; }
  /// The disk (or the database's page limit) is full.
  [[nodiscard]] bool full() const noexcept;
  /// A failure that may pass by itself (full, I/O error, busy, read-only): worth retrying
  /// with the same data rather than dropping it.
  [[nodiscard]] bool transient() const noexcept;
  /// The file is damaged or not a database (quick_check failed at open).
  [[nodiscard]] bool damaged() const noexcept;

 private:
  int code_;
};

/// 0-based position of the first control character (below 0x20, or 0x7f) in `text`, or -1.
/// Names that go into the store and on to exports and logs must not carry them.
[[nodiscard]] int control_character_position(std::string_view text) noexcept;

/// What PRAGMA quick_check (or integrity_check) found.
struct StoreCheck {
  bool ok = false;
  std::string path;
  /// "ok", or SQLite's findings (one per line, at most a few), or why it could not open.
  std::string detail;
  /// One paragraph for an operator: the file, what failed and what to do.
  [[nodiscard]] std::string message() const;
};

/// What Store::recover() copied.
struct StoreRecovery {
  std::string old_path;  ///< where the damaged file went
  std::uint64_t contours = 0, points = 0, locations = 0, calibrations = 0;
  std::uint64_t unreadable_rows = 0;  ///< rows (or whole tables) that could not be read
  std::string detail;                 ///< per table: what was copied, what was lost
};

/// One stored contour's metadata.
struct ContourMeta {
  std::int64_t id = 0;
  std::string name;
  std::int64_t created_unix_ms = 0;
  tracker::TrackerParams params;  ///< includes mode and direction
  double start_x_m = 0.0, start_y_m = 0.0, heading_rad = 0.0;
  std::string backend;
  std::string object;
  bool in_progress = true;
  bool closed = false;
  bool complete = false;
  int fault = 0;  ///< tracker::FaultCode value or StoredFault
  std::string fault_message;
  double perimeter_m = 0.0;
  double duration_s = 0.0;
  std::uint32_t point_count = 0;
  std::uint32_t joint_count = 0;
  std::int64_t parent_id = 0;    ///< a contact replay's recording: the reference it followed
  std::int64_t location_id = 0;  ///< ... and the location it was replayed at (0: none)
  /// The force sensor's drift over the trace (bias at the lift-off minus the bias it ran with),
  /// removed from the points (Store::correct_drift); zero when none was measured.
  tracker::Vec2 force_drift_n;
  std::string calibration = "none";  ///< the model it was recorded with: "none", "cal-<id>"
};

/// A trace's force drift as the tracker measured it at the lift-off: the bias drifted by
/// `drift_n` from `t0_s` to `t1_s` (trace time, the clock of the points), linearly.
struct ForceDrift {
  tracker::Vec2 drift_n;
  double t0_s = 0.0;
  double t1_s = 0.0;
};

/// A point corrected for the drift `db_n` of the bias at its time: the force less it, the
/// compensated and raw points and the normal as the tracker would have recorded them with the
/// right bias (C(q) of `kin` at the point's joints; the normal turned as the force turns).
tracker::ContourPoint drift_corrected(const tracker::ContourPoint& p, tracker::Vec2 db_n,
                                      const tracker::Kinematics& kin) noexcept;

/// One touch of a location: the compensated contact point (or where the search ended on a miss),
/// the bias-corrected table force and the joints at the reading, and its residual from the
/// fitted outline.
struct LocationTouch {
  bool found = false;
  double x_m = 0.0, y_m = 0.0;
  double fx_n = 0.0, fy_n = 0.0;
  double residual_m = 0.0;  ///< signed distance from the fitted outline, + outside
  tracker::JointVector q_rad;
};

/// A pose that carries the reference onto the placed part: p' = R(theta) p + t.
struct LocationPose {
  double x_m = 0.0, y_m = 0.0, theta_rad = 0.0;
};

/// A location record (LocatePart): where a placed part like the reference lies, how sure that
/// is, and the touches it came from.
struct LocationRecord {
  std::int64_t id = 0;
  std::int64_t reference_id = 0;
  std::int64_t created_unix_ms = 0;
  bool done = false;  ///< false: still touching
  bool ok = false;    ///< located; only an ok location can be replayed on
  std::string message;
  LocationPose pose;
  double sigma_x_m = 0.0, sigma_y_m = 0.0, sigma_theta_rad = 0.0;  ///< 1 sigma, statistical
  bool x_determined = true, y_determined = true, theta_determined = true;
  double residual_rms_m = 0.0;
  double duration_s = 0.0;
  std::string calibration = "none";
  std::string method = "touches";          ///< or "trace+registration" after a fallback
  std::int64_t trace_id = 0;               ///< the fallback's full trace, else 0
  std::vector<LocationPose> alternatives;  ///< equally good poses (symmetric outlines)
  std::vector<LocationTouch> touches;      ///< list_locations leaves them out
};

/// A calibration (Calibrate): what was identified on which artefact, how well, and whether it
/// may be used. SI throughout; per-joint lists are base first.
struct CalibrationRecord {
  std::int64_t id = 0;
  std::int64_t created_unix_ms = 0;
  bool done = false;  ///< false: still touching or fitting
  bool ok = false;    ///< only an ok, done record can be made active
  std::string message, artefact, backend;
  int only = 0;  ///< contour::v1::Calibrate::Only value
  std::vector<double> nominal_stiffness_nm_per_rad, stiffness_nm_per_rad, stiffness_sigma;
  double nominal_probe_stiffness_n_per_m = 0, probe_stiffness_n_per_m = 0,
         probe_stiffness_sigma = 0;
  std::vector<double> zero_offset_rad, zero_offset_sigma_rad;
  std::vector<tracker::Vec3> origin_error_m;  ///< per joint, added to origin_xyz_m
  tracker::Vec3 tool_offset_error_m;
  double tip_radius_error_m = 0;
  /// Per joint: the dead band (backlash, whole width) and its 1 sigma error; empty or zeros:
  /// none (a calibration stored before the bands were kept).
  std::vector<double> dead_band_rad, dead_band_sigma_rad;
  double condition_number = 0, residual_before_m = 0, residual_after_m = 0;
  std::vector<std::string> unidentifiable, warnings;
  std::vector<double> compliance_sum_m_per_n;
  std::vector<std::string> compliance_sum_names;
  double duration_s = 0;
  std::uint32_t touches = 0, readings = 0;
  tracker::Vec2 force_drift_n;
};

/// Thread: any; a mutex serialises use of the one connection.
class Store {
 public:
  static constexpr int kSchemaVersion = 4;

  /// Opens (creating) the database and migrates it to kSchemaVersion.
  /// @throws std::runtime_error naming the path and SQLite's message.
  explicit Store(const std::string& path);
  /// As above; `check` false skips the PRAGMA quick_check at open (a test's own damage).
  Store(const std::string& path, bool check);
  ~Store();
  Store(const Store&) = delete;
  Store& operator=(const Store&) = delete;

  /// Marks contours left in progress by a previous run as interrupted (incomplete, fault kCrash)
  /// and recounts their points. Returns how many.
  int mark_interrupted();
  /// Inserts a new contour (in progress) and returns its id.
  std::int64_t create_contour(const ContourMeta& meta);
  /// Appends points to a contour in one transaction.
  void append_points(std::int64_t id, std::span<const tracker::ContourPoint> points);
  /// Corrects every point of contour `id` for the force drift `d` (drift_corrected() with the
  /// drift linear in the point's t_s, clamped to t0..t1) and records it on the contour, in one
  /// transaction. `kin`: the model the trace ran with. Before finish_contour (its perimeter).
  void correct_drift(std::int64_t id, const ForceDrift& d, const tracker::Kinematics& kin);
  /// Ends a contour: sets the flags, counts its points and computes the perimeter.
  void finish_contour(std::int64_t id, bool closed, bool complete, int fault,
                      const std::string& fault_message, double duration_s);
  [[nodiscard]] std::optional<ContourMeta> get(std::int64_t id);
  /// Newest first.
  [[nodiscard]] std::vector<ContourMeta> list(std::uint32_t offset, std::uint32_t limit);
  [[nodiscard]] std::uint32_t count();
  /// Points by seq order, `offset` points skipped.
  [[nodiscard]] std::vector<tracker::ContourPoint> points(std::int64_t id, std::uint32_t offset,
                                                          std::uint32_t limit);
  /// Deletes a contour and its points; false if there was none.
  bool remove(std::int64_t id);
  /// Inserts a location record (touches included) and returns its id; `reference_id` must name
  /// a stored contour.
  std::int64_t add_location(const LocationRecord& location);
  /// Replaces the record with `location.id` (its touches too); false if there is none.
  bool update_location(const LocationRecord& location);
  [[nodiscard]] std::optional<LocationRecord> get_location(std::int64_t id);
  /// Newest first, without touches; `reference_id` 0: of every reference.
  [[nodiscard]] std::vector<LocationRecord> list_locations(std::int64_t reference_id,
                                                           std::uint32_t offset,
                                                           std::uint32_t limit);
  [[nodiscard]] std::uint32_t count_locations(std::int64_t reference_id);
  /// Ends locations left unfinished by a previous run (done, not ok, "interrupted"). Returns how
  /// many.
  int mark_locations_interrupted();
  /// Inserts a calibration record and returns its id.
  std::int64_t create_calibration(const CalibrationRecord& r);
  /// Replaces the record with `r.id`.
  /// @throws std::runtime_error if there is none.
  void update_calibration(const CalibrationRecord& r);
  [[nodiscard]] std::optional<CalibrationRecord> get_calibration(std::int64_t id);
  /// Newest first.
  [[nodiscard]] std::vector<CalibrationRecord> list_calibrations(std::uint32_t offset,
                                                                 std::uint32_t limit);
  [[nodiscard]] std::uint32_t count_calibrations();
  /// The calibration in use from the next start on; 0: the nominal model.
  void set_active_calibration(std::int64_t id);
  [[nodiscard]] std::int64_t active_calibration();
  /// Ends calibrations left unfinished by a previous run (done, not ok, "interrupted").
  int mark_calibrations_interrupted();
  [[nodiscard]] int schema_version();
  [[nodiscard]] const std::string& path() const noexcept { return path_; }

  /// Deletes the oldest ended contours beyond the newest `keep` (0: keep all). Never one in
  /// progress, and never the reference of a stored location. One FULL-synchronous
  /// transaction. Returns how many were deleted.
  int apply_retention(std::uint32_t keep);
  /// Bytes free to this process on the file system of the database's directory (statvfs);
  /// nullopt if it cannot be read.
  [[nodiscard]] std::optional<std::uint64_t> free_bytes() const;
  /// Test hook: PRAGMA max_page_count (0 leaves it), to make the database "full".
  void set_max_page_count(std::uint32_t pages);

  /// PRAGMA quick_check of the database at `path` (opened read-only, not migrated).
  [[nodiscard]] static StoreCheck check(const std::string& path);
  /// Copies what can be read of the database at `path` into a fresh one at `path`, keeping
  /// the damaged file as `<path>.damaged-<unix time>` (its -wal and -shm beside it).
  /// @throws StoreError if the old file cannot be opened or renamed, or the new one written.
  static StoreRecovery recover(const std::string& path);

 private:
  void exec(const char* sql);
  /// BEGIN IMMEDIATE; `full`: at synchronous=FULL, for the commits that must survive a power
  /// loss (a contour's end, a location, a calibration, a delete). The caller holds the lock.
  void begin(bool full = false);
  /// COMMIT, then back to synchronous=NORMAL.
  void commit();
  /// Rolls back if a transaction is open, then back to NORMAL; never throws (SQLite may have
  /// rolled back already, as after SQLITE_FULL).
  void rollback() noexcept;
  void set_sync(int level);
  void finish_contour_locked(std::int64_t id, bool closed, bool complete, int fault,
                             const std::string& fault_message, double duration_s);
  void migrate();
  void add_recording_columns();
  /// Replaces a location's touches; the caller holds the lock and the transaction.
  void write_touches(std::int64_t location_id, const std::vector<LocationTouch>& touches);
  std::string path_;
  sqlite3* db_ = nullptr;
  std::mutex mutex_;
  int sync_level_ = 1;  ///< the connection's PRAGMA synchronous (1 NORMAL, 2 FULL)
};

/// What the tracker thread sends to the store thread, in order.
struct StoreRecord {
  enum class Kind : std::uint8_t { kPoint, kEnd };
  Kind kind = Kind::kPoint;
  std::int64_t contour_id = 0;
  tracker::ContourPoint point;  ///< kPoint
  // kEnd
  bool closed = false;
  bool complete = false;
  int fault = 0;
  double duration_s = 0.0;
  TrackerNote note;  ///< how it ended; the store thread words it
  /// The drift measured at the lift-off, corrected for before the end is written (drift_kin
  /// null: none measured). The model lives as long as the daemon.
  ForceDrift drift;
  const tracker::Kinematics* drift_kin = nullptr;
};

/// The store thread: drains StoreRecords from the tracker thread and writes them in batches
/// (every `batch_points` points or `batch_interval_s`, whichever first).
///
/// A write that fails for a reason that may pass (disk full, I/O error, read-only) keeps the
/// records in memory, in order, and retries them on every later batch: nothing is lost while
/// the daemon runs. The first such failure during a contour calls the fault handler (the
/// daemon retreats the trace); last_error() says what failed until a write succeeds again.
class StoreWriter {
 public:
  StoreWriter(Store& store, rt::SpscRing<StoreRecord>& ring, std::uint32_t batch_points,
              double batch_interval_s);
  /// As above; after each contour ends, Store::apply_retention(`keep_contours`) (0: keep all).
  StoreWriter(Store& store, rt::SpscRing<StoreRecord>& ring, std::uint32_t batch_points,
              double batch_interval_s, std::uint32_t keep_contours);
  ~StoreWriter();
  /// Writes everything still queued, then stops the thread.
  void stop();
  /// Points of contour `id` committed so far (0 if not the last one written).
  [[nodiscard]] std::uint64_t committed(std::int64_t id) const noexcept;
  /// Contours ended (kEnd records applied) so far.
  [[nodiscard]] std::uint64_t ended() const noexcept {
    return ended_.load(std::memory_order_acquire);
  }
  /// Last store error, empty if none. Thread: any.
  [[nodiscard]] std::string last_error() const;
  /// Records waiting in memory for a write that failed (0 when the store keeps up). Thread: any.
  [[nodiscard]] std::uint64_t held() const noexcept {
    return held_count_.load(std::memory_order_acquire);
  }
  /// Called on the store thread with the contour's id and the error when a write of a contour
  /// in progress first fails; set before points flow. Must not block.
  void set_fault_handler(std::function<void(std::int64_t, const std::string&)> handler);
  /// Called on the store thread as a contour that ended in a fault (its StoreRecord::fault) is
  /// finished: what caused it beyond the tracker's wording (a device's own text), added to the
  /// stored message in brackets as the status gives it; "" for nothing. Set before points
  /// flow. Must not block.
  void set_fault_cause(std::function<std::string(int)> cause);

 private:
  void run();
  bool drain_once();
  /// Writes held_ in order, stopping at the first transient failure. True if it wrote any.
  bool write_held();
  void note_error(const std::string& what, std::int64_t contour_id, bool held);
  Store& store_;
  rt::SpscRing<StoreRecord>& ring_;
  std::uint32_t batch_points_;
  double batch_interval_s_;
  std::atomic<bool> stop_{false};
  std::atomic<std::int64_t> last_id_{0};
  std::atomic<std::uint64_t> last_committed_{0};
  std::atomic<std::uint64_t> ended_{0};
  mutable std::mutex error_mutex_;
  std::string error_;
  std::vector<tracker::ContourPoint> batch_;
  std::uint32_t keep_contours_ = 0;
  std::vector<StoreRecord> held_;  ///< popped, not yet written (order kept)
  std::atomic<std::uint64_t> held_count_{0};
  std::int64_t faulted_id_ = 0;  ///< the contour the fault handler was called for
  bool retrying_ = false;        ///< held_ waits on a transient failure
  std::function<void(std::int64_t, const std::string&)> on_fault_;
  std::function<std::string(int)> fault_cause_;
  std::thread thread_;
};

}  // namespace contourd::daemon
