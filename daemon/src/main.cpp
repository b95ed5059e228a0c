// contourd: main() only wires things together. Exit codes: 0 clean stop, 1 runtime failure,
// 2 bad configuration or command line.
#include <spdlog/spdlog.h>

#include <csignal>
#include <cstdio>
#include <exception>

#include "contourd/daemon/app.hpp"
#include "contourd/daemon/config.hpp"
#include "contourd/daemon/logging.hpp"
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
  } catch (const std::exception& e) {
    spdlog::critical("cannot run: {}", e.what());
    return 1;
  }
}
