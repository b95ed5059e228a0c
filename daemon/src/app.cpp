// The daemon put together: the store, the backend, the tracker thread and its command link,
// the API (listeners, sessions, requests), device health and the daemon's lifecycle, all but
// the tracker and store threads on one io_context.
// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
#include "contourd/daemon/app.hpp"

#include <fcntl.h>
#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <boost/asio/co_spawn.hpp>
#include <boost/asio/detached.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/signal_set.hpp>
#include <boost/asio/ssl/context.hpp>
#include <boost/asio/steady_timer.hpp>
#include <cerrno>
#include <cmath>
#include <csignal>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>
#include <stdexcept>
#include <thread>

#include "contourd/daemon/api/auth.hpp"
#include "contourd/daemon/api/lease.hpp"
#include "contourd/daemon/api/listener.hpp"
#include "contourd/daemon/api/request_handler.hpp"
#include "contourd/daemon/api/session.hpp"
#include "contourd/daemon/api/tls.hpp"
#include "contourd/daemon/backend.hpp"
#include "contourd/daemon/device_health.hpp"
#include "contourd/daemon/lifecycle.hpp"
#include "contourd/daemon/notify.hpp"
#include "contourd/daemon/sim_faults.hpp"
#include "contourd/daemon/sim_part.hpp"
#include "contourd/daemon/stall_backend.hpp"
#include "contourd/daemon/store.hpp"
#include "contourd/daemon/store_worker.hpp"
#include "contourd/daemon/tracker_link.hpp"
#include "contourd/daemon/tracker_thread.hpp"
#include "contourd/version.hpp"

namespace contourd::daemon {

namespace asio = boost::asio;

namespace {

/// Quantised encoders: a move counts as complete when every joint is within move_tolerance_rad
/// of its set-point, which a 4096-count servo (1.5 mrad per count) cannot meet at the default
/// 0.05 mrad. The default is raised to one count; an explicit setting below it is kept, with a
/// warning.
void fit_move_tolerance(TraceDefaults& trace, const BackendSetup& backend) {
  const double step = backend.position_resolution_rad;
  if (step <= trace.params.move_tolerance_rad) return;
  if (trace.param_overrides.count("move_tolerance_rad") == 0) {
    spdlog::info(
        "tracker: move_tolerance_rad {:.5f} rad -> {:.5f} rad (one encoder count of the {})",
        trace.params.move_tolerance_rad, step, backend.arm_description);
    trace.params.move_tolerance_rad = step;
  } else {
    spdlog::warn(
        "tracker: move_tolerance_rad {:.5f} rad is below one encoder count ({:.5f} rad) of the {}: "
        "stepwise moves may never count as complete (TIMEOUT faults)",
        trace.params.move_tolerance_rad, step, backend.arm_description);
  }
}

/// The test hook CONTOURD_DEBUG_STALL_TRACKER=AFTER_S:FOR_S: the backend stalls the tracker
/// thread once (the watchdog test uses it).
void wrap_debug_stall(BackendSetup& backend) {
  const char* text = std::getenv("CONTOURD_DEBUG_STALL_TRACKER");
  if (text == nullptr || *text == '\0') return;
  const auto plan = parse_stall_plan(text);
  if (!plan) {
    spdlog::warn("debug: CONTOURD_DEBUG_STALL_TRACKER='{}' is not AFTER_S:FOR_S; ignored", text);
    return;
  }
  if (!backend.backend->lockstep()) {
    spdlog::warn("debug: CONTOURD_DEBUG_STALL_TRACKER needs a lock-step backend; ignored");
    return;
  }
  spdlog::warn("debug: the tracker thread will stall for {} s after {} s", plan->for_s,
               plan->after_s);
  backend.backend = make_stalling_backend(std::move(backend.backend), *plan);
}

/// The run marker: a file written (and synced) at start and removed at a clean exit. Found at
/// start, it says the last run did not end cleanly (killed, crashed, power lost): the arm may
/// have stopped anywhere, so motion waits for an operator. A start-up that fails before the
/// daemon runs takes its own marker away again (nothing moved under it).
class RunMarker {
 public:
  explicit RunMarker(std::string path) : path_(std::move(path)) {
    std::error_code ec;
    found_ = std::filesystem::exists(path_, ec);
    if (found_) {
      std::ifstream in(path_);
      std::getline(in, previous_);
    }
    const std::string text =
        fmt::format("pid {} started {}\n", ::getpid(), static_cast<long long>(std::time(nullptr)));
    const int fd = ::open(path_.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0640);
    if (fd < 0 || ::write(fd, text.data(), text.size()) != static_cast<ssize_t>(text.size()) ||
        ::fsync(fd) != 0) {
      const int err = errno;
      if (fd >= 0) ::close(fd);
      throw std::runtime_error(fmt::format(
          "cannot write the run marker {}: {} (it records an unclean stop; [restart] marker "
          "sets another path)",
          path_, std::strerror(err)));
    }
    ::close(fd);
    sync_dir();
  }
  ~RunMarker() {
    if (!running_ && !found_) remove();
  }
  RunMarker(const RunMarker&) = delete;
  RunMarker& operator=(const RunMarker&) = delete;

  /// The last run left its marker.
  [[nodiscard]] bool found() const noexcept { return found_; }
  /// What it said ("pid N started T").
  [[nodiscard]] const std::string& previous() const noexcept { return previous_; }
  [[nodiscard]] const std::string& path() const noexcept { return path_; }
  /// From here on the marker stays unless clean_exit().
  void running() noexcept { running_ = true; }
  void clean_exit() {
    remove();
    running_ = false;
    found_ = true;  // nothing left for the destructor to do
  }

 private:
  void remove() {
    std::error_code ec;
    std::filesystem::remove(path_, ec);
    if (ec) spdlog::warn("cannot remove the run marker {}: {}", path_, ec.message());
    sync_dir();
  }
  void sync_dir() const {
    const auto dir = std::filesystem::path(path_).parent_path();
    const int fd = ::open(dir.empty() ? "." : dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (fd < 0) return;
    (void)::fsync(fd);
    ::close(fd);
  }

  std::string path_;
  bool found_ = false;
  bool running_ = false;
  std::string previous_;
};
/// The test hook CONTOURD_DEBUG_STALL_IO=AFTER_S:FOR_S: the I/O thread sleeps once (the
/// watchdog test uses it).
void schedule_debug_io_stall(asio::io_context& io) {
  const char* text = std::getenv("CONTOURD_DEBUG_STALL_IO");
  if (text == nullptr || *text == '\0') return;
  const auto plan = parse_stall_plan(text);
  if (!plan) {
    spdlog::warn("debug: CONTOURD_DEBUG_STALL_IO='{}' is not AFTER_S:FOR_S; ignored", text);
    return;
  }
  spdlog::warn("debug: the I/O thread will stall for {} s after {} s", plan->for_s, plan->after_s);
  auto t = std::make_shared<asio::steady_timer>(io);
  t->expires_after(std::chrono::duration_cast<asio::steady_timer::duration>(
      std::chrono::duration<double>(plan->after_s)));
  t->async_wait([t, for_s = plan->for_s](boost::system::error_code ec) {
    if (!ec) std::this_thread::sleep_for(std::chrono::duration<double>(for_s));
  });
}

TrackerThread::Options loop_options(const LoopConfig& loop, const SimConfig& sim, bool lockstep) {
  return TrackerThread::Options{loop, lockstep ? sim.speed : 1.0};
}

}  // namespace

struct App::Impl {
  explicit Impl(Config c);
  ~Impl();
  /// Makes the stored active calibration the model in use (before the tracker thread starts),
  /// or says why the nominal model stays.
  void activate_stored_calibration();

  Config config;
  asio::io_context io;
  // Signal handlers before anything can be told we are up (a client that sees the socket may
  // send SIGTERM at once), and before a slow backend bring-up.
  asio::signal_set signals{io, SIGTERM, SIGINT, SIGHUP};
  Notifier notifier;
  /// Token files and groups before anything else: a token file others can read stops the start.
  api::Authenticator auth{config.auth, config.api.listen};
  /// [tls] read as early: a key file others can read stops the start too.
  std::unique_ptr<asio::ssl::context> tls =
      config.tls.enabled() ? api::make_tls_context(config.tls) : nullptr;
  /// Every model the tracker thread may point at; outlives the tracker thread.
  ArmModels models{tracker::default_arm()};
  // Store first: a bad path should fail before the arm moves.
  std::unique_ptr<Store> store = std::make_unique<Store>(config.store.db_path);
  // Before the backend's bring-up: a kill during it is an unclean stop too.
  RunMarker marker{config.restart.marker_path};
  rt::SpscRing<StoreRecord> store_ring{16384};
  BackendSetup backend;
  std::unique_ptr<SimPart> sim_part;         ///< null on hardware
  std::unique_ptr<SimFaultFifo> sim_faults;  ///< the test hook CONTOURD_DEBUG_SIM_FAULTS
  std::unique_ptr<StoreWriter> writer;
  /// The API's SQLite work, off the I/O thread.
  std::unique_ptr<StoreWorker> store_worker = std::make_unique<StoreWorker>(io);
  /// The calibration and registration fits, off the I/O thread and the store's worker.
  std::unique_ptr<StoreWorker> fit_worker = std::make_unique<StoreWorker>(io);
  std::unique_ptr<TrackerThread> tracker;
  std::unique_ptr<TrackerLink> link;
  std::unique_ptr<DeviceHealth> health;
  api::Sessions sessions;
  api::Lease lease;
  std::unique_ptr<api::RequestHandler> handler;
  std::unique_ptr<api::Listener> listener;
  std::unique_ptr<Lifecycle> lifecycle;
  bool clean_exit = false;  ///< run() ended with exit code 0
};

App::Impl::Impl(Config c) : config(std::move(c)) {
  if (const int n = store->mark_interrupted(); n > 0)
    spdlog::warn("store: {} contour(s) left in progress by the previous run marked incomplete", n);
  if (const int n = store->mark_locations_interrupted(); n > 0)
    spdlog::warn("store: {} location(s) left unfinished by the previous run marked refused", n);
  if (const int n = store->mark_calibrations_interrupted(); n > 0)
    spdlog::warn("store: {} calibration(s) left unfinished by the previous run marked refused", n);
  backend = make_backend(config, models.nominal().spec());
  activate_stored_calibration();
  fit_move_tolerance(config.trace, backend);
  sim_part = make_sim_part(*backend.backend);  // before a wrapper hides the simulator
  sim_faults = start_debug_sim_faults(
      io, *backend.backend, [this] { return tracker ? tracker->status().t_s : std::nan(""); });
  spdlog::info("backend {} up{}", backend.backend->name(),
               backend.object_path.empty()
                   ? std::string()
                   : fmt::format(" (part '{}' from {})", backend.object_name, backend.object_path));
  wrap_debug_stall(backend);
  drivers::Backend& b = *backend.backend;
  writer = std::make_unique<StoreWriter>(*store, store_ring, config.store.batch_points,
                                         config.store.batch_interval_s, config.store.keep_contours);
  // On the store thread: the trace retreats (the tracker thread ignores it for another contour).
  writer->set_fault_handler([this](std::int64_t id, const std::string&) {
    asio::post(io, [this, id] {
      if (link && !link->post(command::StoreFault{id}))
        spdlog::error("store fault: the tracker thread's command queue is full");
    });
  });
  tracker = std::make_unique<TrackerThread>(
      b, models.active(),
      std::make_unique<tracker::Tracker>(models.active(), config.trace.params,
                                         config.safety.tracker),
      store_ring, loop_options(config.loop, config.sim, b.lockstep()));
  health =
      std::make_unique<DeviceHealth>(io, b, backend.arm_description, backend.force_description);
  // The stored contour names what a device said caused its fault, as the status does; read
  // when the end is written (at the fault, or after the back-off), while the device is down.
  writer->set_fault_cause([this](int fault) {
    using tracker::FaultCode;
    const bool device = fault == static_cast<int>(FaultCode::kArm) ||
                        fault == static_cast<int>(FaultCode::kSensorStale) ||
                        fault == static_cast<int>(FaultCode::kSensorRange);
    return device ? health->describe() : std::string();
  });
  link = std::make_unique<TrackerLink>(io, tracker->channel(), [this](const TrackerEvent& e) {
    handler->publish_event(e, sessions);
  });
  models.set_swap([this](const tracker::Kinematics& arm, std::string& why) {
    // In a fault the tracker thread takes the model once the fault is reset.
    const Activity a = tracker->status().activity;
    if (a != Activity::kIdle && a != Activity::kFault) {
      why = "the arm is moving: the model changes only while it is idle";
      return false;
    }
    if (!link->post(command::SetArm{&arm})) {
      why = "the tracker thread's command queue is full: try again";
      return false;
    }
    return true;
  });
  Lifecycle::Hooks hooks;
  hooks.stop_accepting = [this] { listener->close(); };
  hooks.finish = [this] {
    sim_faults.reset();  // its pending read would keep the io_context running
    sessions.close_all();
    link->stop();
    health->stop();
  };
  lifecycle =
      std::make_unique<Lifecycle>(io, signals, notifier, *tracker, *link, config.config_file,
                                  config.daemon, config.api, std::move(hooks));
  const api::BackendInfo info{b.name(), backend.object_name, backend.object_path};
  std::string needs_reset;
  if (marker.found()) {
    spdlog::warn("contourd did not stop cleanly last time (the run marker {} was left: {})",
                 marker.path(), marker.previous().empty() ? "empty" : marker.previous());
    if (config.restart.require_reset) {
      needs_reset = fmt::format(
          "contourd did not stop cleanly last time (killed, crashed or power lost; run marker "
          "{}): the arm may have stopped anywhere. Check the cell, then send ResetFault "
          "(contourctl reset) to allow motion",
          marker.path());
      spdlog::warn("motion is refused until an operator's ResetFault");
    }
  }
  handler = std::make_unique<api::RequestHandler>(api::RequestHandler::Parts{
      config, models, info, *link, *tracker, *store, *writer, *health, lease, sessions, notifier,
      [this] { return lifecycle->stopping(); }, sim_part.get(), std::move(needs_reset), &auth,
      store_worker.get(), fit_worker.get()});
  lease.set_hooks([this] { return handler->motion_running(); },
                  [this](std::uint64_t generation) {
                    asio::co_spawn(io, handler->watch_orphaned_lease(generation), asio::detached);
                  });
  // An event that ends a contour reaches the clients once the store has committed that end.
  sessions.set_store_ends([this] { return writer->ended(); },
                          std::make_shared<asio::steady_timer>(io));
  listener = std::make_unique<api::Listener>(io, config.api, config.io, *handler, sessions, lease,
                                             tls.get());
}

void App::Impl::activate_stored_calibration() {
  const std::int64_t id = store->active_calibration();
  if (id == 0) {
    spdlog::info("arm model: nominal (no calibration active)");
    return;
  }
  const auto rec = store->get_calibration(id);
  std::string why;
  if (!rec) {
    why = "it is not in the store";
  } else if (rec->backend != backend.backend->name()) {
    why = fmt::format("it was made on the {} backend, this is {}", rec->backend,
                      backend.backend->name());
  } else if (models.activate(*rec, why)) {
    spdlog::info("arm model: calibration {} (artefact {}, residual {:.3f} mm)", id, rec->artefact,
                 rec->residual_after_m * 1e3);
    return;
  }
  spdlog::warn(
      "arm model: nominal: the active calibration {} cannot be used ({}); contourctl "
      "calibration use ID makes another one active",
      id, why);
}

App::Impl::~Impl() {
  if (fit_worker) fit_worker->stop();
  if (store_worker) store_worker->stop();
  if (tracker) tracker->stop();
  if (writer) writer->stop();
  if (backend.backend) {
    (void)backend.backend->arm().deactivate();
    (void)backend.backend->force_sensor().deactivate();
  }
  // Only now, with the drives deactivated: a crash before this is an unclean stop.
  if (clean_exit) marker.clean_exit();
}

App::App(Config config) : impl_(std::make_unique<Impl>(std::move(config))) {}
App::~App() = default;

int App::run() {
  Impl& a = *impl_;
  a.marker.running();
  for (const auto& w : a.tracker->start()) spdlog::warn("{}", w);
  const double speed = a.tracker->options().sim_speed;
  spdlog::info("tracker thread running: period {} ms{}", a.config.loop.period_s * 1e3,
               a.backend.backend->lockstep()
                   ? (speed <= 0.0 ? ", lock-step, as fast as possible"
                                   : fmt::format(", lock-step, {}x real time", speed))
                   : std::string());
  a.listener->start();
  a.link->start();
  asio::co_spawn(a.io, a.health->monitor(), asio::detached);
  a.lifecycle->start();
  schedule_debug_io_stall(a.io);
  std::string where;
  for (const auto& l : a.config.api.listen) where += (where.empty() ? "" : ", ") + l.to_string();
  a.notifier.ready(
      fmt::format("ready: {} backend, listening on {}", a.backend.backend->name(), where));
  spdlog::info("contourd {} ready: listening on {}", CONTOURD_VERSION, where);
  a.io.run();
  a.fit_worker->stop();
  a.store_worker->stop();
  a.tracker->stop();
  a.writer->stop();
  if (const auto err = a.writer->last_error(); !err.empty())
    spdlog::error("store: last error: {}", err);
  const int code = a.lifecycle->exit_code();
  a.clean_exit = code == 0;
  spdlog::info("stopped");
  return code;
}

}  // namespace contourd::daemon
