#pragma once
/// @file
/// The daemon put together: store, backend, tracker thread, API server, signals, systemd
/// notification. main() builds one App from the configuration and runs it.

#include <memory>

#include "contourd/daemon/config.hpp"

namespace contourd::daemon {

class App {
 public:
  /// Opens the store, brings up the backend and binds the listeners.
  /// @throws std::runtime_error / ConfigError naming what failed.
  explicit App(Config config);
  ~App();
  App(const App&) = delete;
  App& operator=(const App&) = delete;

  /// Runs until SIGTERM/SIGINT; then stops safely. Returns the process exit code.
  int run();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace contourd::daemon
