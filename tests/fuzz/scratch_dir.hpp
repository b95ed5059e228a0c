#pragma once
// Where the fuzz targets keep their scratch files: /dev/shm when there is one (the targets
// write a file or a database per input; on disk that is mostly waiting), else the temporary
// directory.

#include <filesystem>
#include <system_error>

namespace contourd::fuzz {

inline std::filesystem::path scratch_dir() {
  std::error_code ec;
  if (std::filesystem::is_directory("/dev/shm", ec)) return "/dev/shm";
  return std::filesystem::temp_directory_path();
}

}  // namespace contourd::fuzz
