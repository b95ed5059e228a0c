#pragma once
// contour-web's one connection to the daemon, on a thread of its own: it connects (again every
// second while the daemon is away), subscribes to status, events and points, runs the jobs the
// web side hands it (actions, contour reads, exports) in order, and gives the control lease
// back once the arm is idle after a motion command. The web side never waits on it: every
// result comes back through a callback, which the server posts onto its own io_context.

#include <chrono>
#include <condition_variable>
#include <deque>
#include <functional>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

#include "contour/v1/api.pb.h"
#include "contourd/clients/client.hpp"

namespace contourd::web {

struct LinkOptions {
  clients::Address address;
  clients::TlsOptions tls;
  std::optional<std::string> token;  ///< sent with Authenticate after each connect
  std::string client_name;           ///< AcquireControl.client_name
  double status_rate_hz = 20.0;
  std::chrono::milliseconds retry_interval{1000};
};

/// Callbacks, all called on the link's thread.
struct LinkCallbacks {
  std::function<void(bool connected, const std::string& message)> on_connection;
  std::function<void(const contour::v1::Config&)> on_config;
  std::function<void(const contour::v1::Status&)> on_status;
  std::function<void(const contour::v1::Event&)> on_event;
  std::function<void(const contour::v1::PointsUpdate&)> on_points;
  std::function<void(const contour::v1::ContourList&)> on_contours;
};

/// What a job may do with the connection besides plain calls.
class LinkSession {
 public:
  virtual ~LinkSession() = default;
  virtual clients::Client& client() = 0;
  /// Takes the control lease (AcquireControl with the client name) for a motion command; the
  /// link gives it back when the arm is idle again. @throws clients::ApiError (LEASE_HELD).
  virtual void acquire_lease() = 0;
  /// The stored contours may have changed: read the list again and report it.
  virtual void refresh_contours() = 0;
};

/// A job: `run` on the link's thread with the connection, or `fail` with a reason when there is
/// no connection or it broke during the job. Jobs catch clients::ApiError themselves.
struct LinkJob {
  std::function<void(LinkSession&)> run;
  std::function<void(const std::string& reason)> fail;
  bool urgent = false;  ///< runs before the jobs already waiting (e-stop)
};

class DaemonLink {
 public:
  DaemonLink(LinkOptions options, LinkCallbacks callbacks);
  ~DaemonLink();
  DaemonLink(const DaemonLink&) = delete;
  DaemonLink& operator=(const DaemonLink&) = delete;

  void start();
  /// Stops the thread (after the job it runs, if any). Thread: any.
  void stop();
  /// Queues a job. Thread: any.
  void submit(LinkJob job);

 private:
  class Session;
  void run();
  void serve(clients::Client& client);

  LinkOptions options_;
  LinkCallbacks callbacks_;
  std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<LinkJob> jobs_;
  bool stopping_ = false;
  bool connected_ = false;  // only the link's thread reads or writes it
  std::thread thread_;
};

}  // namespace contourd::web
