// contourd: main() only wires things together. Exit codes: 0 clean stop, 1 runtime failure
// (--db-check: the store is damaged), 2 bad configuration or command line, or a damaged store
// at start (restarting cannot mend either; the message says what to do).
#include <spdlog/spdlog.h>

#include <csignal>
#include <cstdio>
#include <exception>

#include "contourd/daemon/app.hpp"
#include "contourd/daemon/config.hpp"
#include "contourd/daemon/logging.hpp"
#include "contourd/daemon/store.hpp"
#include "contourd/version.hpp"

int main(int argc, char** argv) {
  using namespace contourd::daemon;
  std::signal(SIGPIPE, SIG_IGN);
  Config config;
  CommandLine cmd;
  try {
    config = parse_command_line(argc, argv, cmd);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "contourd: %s\n", e.what());
    return 2;
  }
  if (cmd.help) {
    std::fputs(usage().c_str(), stdout);
    return 0;
  }
  if (cmd.version) {
    std::printf("contourd %s\n", CONTOURD_VERSION);
    return 0;
  }
  try {
    setup_logging(config.daemon.log_level);
    std::vector<std::string> notes;
    resolve_paths(config, notes);
    if (cmd.db_check) {
      const StoreCheck check = Store::check(config.store.db_path);
      std::printf("%s\n", check.message().c_str());
      return check.ok ? 0 : 1;
    }
    if (cmd.db_recover) {
      const StoreRecovery r = Store::recover(config.store.db_path);
      std::printf(
          "store %s: recovered %llu contour(s), %llu point(s), %llu location(s), %llu "
          "calibration(s); %llu unreadable part(s); the damaged file is %s\n%s\n",
          config.store.db_path.c_str(), static_cast<unsigned long long>(r.contours),
          static_cast<unsigned long long>(r.points), static_cast<unsigned long long>(r.locations),
          static_cast<unsigned long long>(r.calibrations),
          static_cast<unsigned long long>(r.unreadable_rows), r.old_path.c_str(), r.detail.c_str());
      return 0;
    }
    if (cmd.check_config) {
      std::fputs(config.to_toml().c_str(), stdout);
      std::fputc('\n', stdout);
      return 0;
    }
    for (const auto& n : notes) spdlog::info("{}", n);
    spdlog::info("contourd {} starting{}", CONTOURD_VERSION,
                 config.config_file.empty() ? std::string(" (no config file)")
                                            : " with " + config.config_file);
    App app(std::move(config));
    return app.run();
  } catch (const ConfigError& e) {
    spdlog::critical("{}", e.what());
    return 2;
  } catch (const StoreError& e) {
    spdlog::critical("cannot run: {}", e.what());
    return e.damaged() ? 2 : 1;
  } catch (const std::exception& e) {
    spdlog::critical("cannot run: {}", e.what());
    return 1;
  }
}
