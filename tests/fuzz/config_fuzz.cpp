// Fuzz target: the daemon's configuration reader (TOML: [daemon], [api], [store], [loop],
// [trace], [backend], [hardware.*], [sim]) on a file holding the input. Invariants: the reader
// either accepts or throws ConfigError (nothing else escapes, nothing crashes), and an accepted
// file's effective configuration (to_toml() after resolve_paths(), what --check-config prints)
// reads back to itself.

#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "contourd/daemon/config.hpp"
#include "fuzz_target.hpp"
#include "scratch_dir.hpp"

namespace {

const std::string& config_path() {
  static const std::string p = (contourd::fuzz::scratch_dir() /
                                ("contourd-fuzz-config-" + std::to_string(::getpid()) + ".toml"))
                                   .string();
  return p;
}

void write_file(const std::string& path, const char* data, std::size_t size) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f.write(data, static_cast<std::streamsize>(size));
  if (!f) std::abort();
}

}  // namespace

CONTOURD_FUZZ_TARGET(config_toml) {
  const std::string& path = config_path();
  write_file(path, reinterpret_cast<const char*>(data), size);
  contourd::daemon::Config c;
  try {
    c = contourd::daemon::load_config_file(path);
  } catch (const contourd::daemon::ConfigError& e) {
    CONTOURD_FUZZ_CHECK(std::string(e.what()).rfind(path, 0) == 0);  // names the file
    return 0;
  }
  ++contourd_fuzz_stats().configs_accepted;
  std::vector<std::string> notes;
  contourd::daemon::resolve_paths(c, notes);
  const std::string effective = c.to_toml();
  write_file(path, effective.data(), effective.size());
  contourd::daemon::Config again;
  try {
    again = contourd::daemon::load_config_file(path);
  } catch (const contourd::daemon::ConfigError& e) {
    std::fprintf(stderr, "effective configuration does not read back: %s\n%s\n", e.what(),
                 effective.c_str());
    std::abort();
  }
  CONTOURD_FUZZ_CHECK(again.to_toml() == effective);
  return 0;
}
