#pragma once
// Fuzz targets are plain functions so that one GoogleTest binary can replay all of them under
// gcc; built with -DCONTOURD_LIBFUZZER (clang -fsanitize=fuzzer), each source also provides
// libFuzzer's entry point LLVMFuzzerTestOneInput.

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>

#define CONTOURD_FUZZ_CHECK(cond)                                                            \
  do {                                                                                       \
    if (!(cond)) {                                                                           \
      std::fprintf(stderr, "%s:%d: fuzz invariant failed: %s\n", __FILE__, __LINE__, #cond); \
      std::abort();                                                                          \
    }                                                                                        \
  } while (0)

#ifdef CONTOURD_LIBFUZZER
#define CONTOURD_FUZZ_ENTRY(name)                                                     \
  extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) { \
    return contourd_fuzz_##name(data, size);                                          \
  }
#else
#define CONTOURD_FUZZ_ENTRY(name)
#endif

/// Declares and starts the definition of fuzz target `name`:
///   CONTOURD_FUZZ_TARGET(x) { ... return 0; }
#define CONTOURD_FUZZ_TARGET(name)                                      \
  int contourd_fuzz_##name(const std::uint8_t* data, std::size_t size); \
  CONTOURD_FUZZ_ENTRY(name)                                             \
  int contourd_fuzz_##name(const std::uint8_t* data, std::size_t size)

/// Inputs each target accepted as valid packets/frames, so the replay can check that it
/// reaches the accepting paths and not only the rejecting ones.
struct ContourdFuzzStats {
  std::size_t dynamixel_packets = 0;
  std::size_t ft300_frames = 0;
  std::size_t modbus_replies = 0;
  std::size_t sdo_messages = 0;
  std::size_t sdo_transfers_done = 0;
  std::size_t emcy = 0;
  std::size_t ati_samples = 0;
  std::size_t sdo_served = 0;
  std::size_t rpdos = 0;
  std::size_t tpdos = 0;
  std::size_t api_requests = 0;
  std::size_t api_answers_not_errors = 0;
  std::size_t configs_accepted = 0;
  std::size_t parts_accepted = 0;
  std::size_t cells_accepted = 0;
  std::size_t urdf_accepted = 0;
};
ContourdFuzzStats& contourd_fuzz_stats();

int contourd_fuzz_dynamixel_status(const std::uint8_t* data, std::size_t size);
int contourd_fuzz_ft300_stream(const std::uint8_t* data, std::size_t size);
int contourd_fuzz_canopen_frames(const std::uint8_t* data, std::size_t size);
int contourd_fuzz_canopen_slave(const std::uint8_t* data, std::size_t size);
// tests/fuzz: the API through a session, the configuration, the part, cell and URDF files.
int contourd_fuzz_api_session(const std::uint8_t* data, std::size_t size);
int contourd_fuzz_config_toml(const std::uint8_t* data, std::size_t size);
int contourd_fuzz_part_file(const std::uint8_t* data, std::size_t size);
int contourd_fuzz_cell_file(const std::uint8_t* data, std::size_t size);
int contourd_fuzz_urdf(const std::uint8_t* data, std::size_t size);
