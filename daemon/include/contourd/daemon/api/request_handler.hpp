#pragma once
// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
/// @file
/// The API's requests: checks the control lease, converts and validates (api_convert), asks the
/// tracker thread through the TrackerLink or reads the store (on the store worker), and answers.
/// Also words the tracker's events for the subscribed sessions; an event that ends a contour is
/// pushed once the store has committed its end. Thread: the I/O thread.

#include <boost/asio/awaitable.hpp>
#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "contour/v1/api.pb.h"
#include "contourd/daemon/api/auth.hpp"
#include "contourd/daemon/api/lease.hpp"
#include "contourd/daemon/api/session.hpp"
#include "contourd/daemon/arm_models.hpp"
#include "contourd/daemon/config.hpp"
#include "contourd/daemon/device_health.hpp"
#include "contourd/daemon/notify.hpp"
#include "contourd/daemon/sim_part.hpp"
#include "contourd/daemon/store.hpp"
#include "contourd/daemon/store_worker.hpp"
#include "contourd/daemon/tracker_link.hpp"
#include "contourd/daemon/tracker_thread.hpp"
#include "contourd/tracker/kinematics.hpp"

namespace contourd::daemon::api {

/// What the handler reports about the backend.
struct BackendInfo {
  std::string name;         ///< "sim", "hardware"
  std::string object_name;  ///< sim: the part's name
  std::string object_path;  ///< sim: the part file
};

class RequestHandler final : public RequestSink {
 public:
  /// Everything it uses, all outliving it.
  struct Parts {
    const Config& config;  ///< GetConfig reports all of it; trace defaults, api limits
    /// The arm models; active() is the one commands, conversions and records use.
    ArmModels& models;
    BackendInfo backend;
    TrackerLink& link;
    const TrackerThread& tracker;
    Store& store;
    const StoreWriter& writer;
    DeviceHealth& health;
    Lease& lease;
    Sessions& sessions;  ///< also where a locate's progress events go
    Notifier& notifier;
    std::function<bool()> stopping;  ///< true once the daemon is stopping
    /// The simulated table's part (make_sim_part()); null on hardware: the Sim* requests are
    /// refused with SIM_ONLY.
    SimPart* sim_part = nullptr;
    /// Not empty: why motion is refused (NEEDS_RESET) until an operator's ResetFault (contourd
    /// did not stop cleanly last time).
    std::string needs_reset = {};
    /// Roles and tokens; null: one from config.auth (the token files read here).
    const Authenticator* auth = nullptr;
    /// Where the requests' SQLite work runs (off the I/O thread); null: inline.
    StoreWorker* store_worker = nullptr;
    /// Where the calibration and registration fits run (off the I/O thread); null: inline.
    StoreWorker* fit_worker = nullptr;
  };

  explicit RequestHandler(Parts parts);

  boost::asio::awaitable<void> handle(Session& s, const contour::v1::Request& req) override;
  /// The status, after the tracker's events queued before it were pushed; false while an event
  /// waits for its record to be committed (the status must not overtake it).
  bool fill_status_for(const Session& s, contour::v1::Status& out) override;
  /// Reads the committed points on the store worker (StoreWriter::committed() says how far it
  /// has got: the points reach clients a store batch, [store] batch_interval_s, after the
  /// tracker recorded them). Points are as recorded: a drift measured at the lift-off is taken
  /// out of the stored ones when the contour ends (GetContour then has the corrected ones).
  boost::asio::awaitable<PointsCursor> next_points(PointsCursor from, std::uint32_t max_points,
                                                   contour::v1::PointsUpdate& out) override;

  /// Logs a tracker event, reports it to systemd and words it as the Event pushed to the
  /// sessions subscribed to events (`sessions` is where it goes).
  void publish_event(const TrackerEvent& e, Sessions& sessions);

  /// The Response to `req` from `session` (`s` is used for subscriptions only, may be null for
  /// requests that do not subscribe). What handle() sends.
  boost::asio::awaitable<void> respond(Session* s, std::uint64_t session,
                                       const contour::v1::Request& req, contour::v1::Response& r);
  /// The status as `session` sees it.
  void fill_status(std::uint64_t session, contour::v1::Status& out);

  /// Something moves the arm (a trace, replay, homing, locate or calibration).
  [[nodiscard]] bool motion_running() const;
  /// The lease of generation `generation` was orphaned: waits [lease] grace_s of tracker time
  /// for its holder to come back; then aborts the motion (fault LEASE_LOST). Ends early when the
  /// lease is resumed or taken over, or the motion ends.
  boost::asio::awaitable<void> watch_orphaned_lease(std::uint64_t generation);

 private:
  bool need_lease(std::uint64_t session, contour::v1::Response& r, const char* what);
  /// Authenticate: grants the token's role, or counts a failure and answers after its delay.
  boost::asio::awaitable<void> authenticate(Session* s, const contour::v1::Authenticate& m,
                                            contour::v1::Response& r);
  boost::asio::awaitable<void> start_trace(const contour::v1::StartTrace& m,
                                           contour::v1::Response& r);
  boost::asio::awaitable<void> start_replay(const contour::v1::StartReplay& m,
                                            contour::v1::Response& r);
  boost::asio::awaitable<void> simple_command(CommandBody body, contour::v1::Response& r,
                                              const char* what);
  boost::asio::awaitable<void> reset_fault(std::uint64_t session, contour::v1::Response& r);
  /// A request that moves the arm while a reset is needed: refused (true) saying why.
  bool refuse_needs_reset(contour::v1::Response& r, const char* what);
  void take_control(std::uint64_t session, const Session* s, const contour::v1::TakeControl& m,
                    contour::v1::Response& r);
  void fill_control(std::uint64_t session, contour::v1::Response& r);
  void list_contours(const contour::v1::ListContours& m, contour::v1::Response& r);
  void get_contour(const contour::v1::GetContour& m, contour::v1::Response& r);
  void delete_contour(std::uint64_t session, const contour::v1::DeleteContour& m,
                      contour::v1::Response& r);
  void acquire(std::uint64_t session, const Session* s, const contour::v1::AcquireControl& m,
               contour::v1::Response& r);
  /// Status.lease_holder for the lease held by `s`: `client_name`, else its connection, and
  /// its role ("contour-web 127.0.0.1:8080 (operator)").
  static std::string holder_label(std::uint64_t session, const Session* s,
                                  const std::string& client_name);
  void fill_config(contour::v1::Config& out);
  /// SimPlacePart, SimMovePart, SimRemovePart (the request's body case tells which).
  void sim_request(std::uint64_t session, const contour::v1::Request& req,
                   contour::v1::Response& r);

  /// f() on the store worker (inline without one); resumes on the I/O thread.
  boost::asio::awaitable<void> in_store(std::function<void()> f);
  /// f on the fit worker (CPU work of a calibration or a registration); resumes here.
  boost::asio::awaitable<void> in_fit(std::function<void()> f);

  // LocatePart and its records (locate.cpp).
  struct LocateJob;
  /// Validates a LocatePart, stores the location (in progress) and starts run_locate().
  boost::asio::awaitable<void> locate_part(const contour::v1::LocatePart& m,
                                           contour::v1::Response& r);
  /// Touches, fits and stores the verdict; on a miss, traces the placed part and registers it.
  boost::asio::awaitable<void> run_locate(std::shared_ptr<LocateJob> job);
  /// The fallback of a missed touch: a full trace with search, registered onto the reference.
  boost::asio::awaitable<void> locate_by_trace(LocateJob& job, const std::string& why);
  struct TouchAttempt {
    bool ran = false;   ///< false: `error` says why the touch did not end in a reading
    std::string error;  ///< the fault or refusal, worded
    tracker::TouchResult result;
  };
  boost::asio::awaitable<TouchAttempt> touch(const tracker::TouchRequest& request);
  /// Stores the verdict (on the store worker), then pushes the event that ends the locate: a
  /// client that reads the location on that event sees it done.
  boost::asio::awaitable<void> end_locate(LocateJob& job, bool ok, std::string message);
  /// Logs a locate's or a calibration's progress and pushes it as a PHASE_TOUCH event.
  void touch_event(const std::string& text);
  void get_location(const contour::v1::GetLocation& m, contour::v1::Response& r);
  void list_locations(const contour::v1::ListLocations& m, contour::v1::Response& r);
  /// A request that moves the arm while a locate runs: refused (true) naming the location.
  bool refuse_while_locating(contour::v1::Response& r, const char* what);

  // Calibration records and the active model (calibration.cpp).
  // GetCalibration and ListCalibrations run on the store worker: `active` is the active
  // calibration's id, read on the I/O thread.
  void get_calibration(const contour::v1::GetCalibration& m, std::int64_t active,
                       contour::v1::Response& r);
  void list_calibrations(const contour::v1::ListCalibrations& m, std::int64_t active,
                         contour::v1::Response& r);
  boost::asio::awaitable<void> use_calibration(std::uint64_t session,
                                               const contour::v1::UseCalibration& m,
                                               contour::v1::Response& r);
  boost::asio::awaitable<void> clear_calibration(std::uint64_t session, contour::v1::Response& r);
  /// While anything moves the model stays: refused (true) with BUSY naming what moves.
  bool refuse_model_swap(contour::v1::Response& r, const char* what);

  // Calibrate (calibrate.cpp).
  struct CalibrateJob;
  /// Validates a Calibrate (artefact, options, reach), stores the record in progress and
  /// starts run_calibrate().
  boost::asio::awaitable<void> calibrate(const contour::v1::Calibrate& m, contour::v1::Response& r);
  /// Makes the planned touches, then finish_calibrate().
  boost::asio::awaitable<void> run_calibrate(std::shared_ptr<CalibrateJob> job);
  /// Fits and applies the refusal rules: why the calibration is refused, or nothing (the
  /// record then holds the accepted parameters and message). Runs on the fit worker: it reads
  /// only the job and the nominal arm; `end_s` is the tracker's clock when the touches ended.
  std::optional<std::string> fit_calibration(CalibrateJob& job, double end_s);
  /// fit_calibration(), then stores the record and activates the model if accepted.
  boost::asio::awaitable<void> finish_calibrate(CalibrateJob& job);
  /// Stores the verdict (on the store worker; `active`: and that the record is the model in
  /// use), then pushes the event that ends the calibration.
  boost::asio::awaitable<void> end_calibrate(CalibrateJob& job, bool ok, std::string message,
                                             bool active = false);
  /// A request that moves the arm while a calibration runs: refused (true) naming it.
  bool refuse_while_calibrating(contour::v1::Response& r, const char* what);

  /// The locate in progress (one at a time; the tracker is between touches while it runs).
  struct Locating {
    bool active = false;
    bool abort = false;  ///< Abort asked: the locate ends refused after the current touch
    std::int64_t location_id = 0;
    std::string message;  ///< the Status message while it runs
  };

  /// The calibration in progress (one at a time, never with a locate).
  struct Calibrating {
    bool active = false;
    bool abort = false;  ///< Abort asked: refused after the current touch, nothing applied
    std::int64_t calibration_id = 0;
    std::string message;  ///< the Status message while it runs
  };

  std::unique_ptr<Authenticator> own_auth_;  ///< when Parts::auth is null
  Parts p_;
  /// Token guesses left to all connections together ([auth] token_failure_burst,
  /// token_failures_per_minute); after p_, from which it is made.
  GuessBudget guesses_{p_.config.auth.token_failure_burst, p_.config.auth.token_failures_per_minute,
                       GuessBudget::Clock::now()};
  /// The spent budget's refusals: the first logged, then one per kBudgetLogInterval_s.
  LogLimiter budget_log_{kBudgetLogInterval_s, 1};
  std::string needs_reset_;  ///< why motion waits for ResetFault; empty: it does not
  std::string lease_lost_;   ///< the LEASE_LOST fault's message until ResetFault
  Locating locating_;
  Calibrating calibrating_;
  /// The search raster of the current or last trace (Status.search_lines); empty: it had none.
  std::vector<tracker::SearchLine> search_lines_;
  std::chrono::steady_clock::time_point started_ = std::chrono::steady_clock::now();
};

}  // namespace contourd::daemon::api
