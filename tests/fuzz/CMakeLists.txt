# Fuzz targets of the API (a session with the request handler behind it), the configuration
# reader and the part, cell and URDF files; tests/drivers/fuzz holds the device codecs'. Each
# target is a plain function (tests/drivers/fuzz/fuzz_target.hpp): the normal build replays its
# corpus (corpus/<target>/) and mutations of it under GoogleTest; the fuzz preset (clang-14,
# CONTOURD_LIBFUZZER) builds one libFuzzer binary per target into build-fuzz/fuzz/. README.md
# here says how to run them.
set(_common ${PROJECT_SOURCE_DIR}/tests/drivers/fuzz)

contourd_add_test(fuzz_corpus_replay_test
  SOURCES corpus_replay_test.cpp ${_common}/fuzz_stats.cpp
    api_session_fuzz.cpp config_fuzz.cpp part_file_fuzz.cpp cell_file_fuzz.cpp urdf_fuzz.cpp
    ${_common}/canopen_slave_fuzz.cpp
  LIBS contourd::daemon contourd::part contourd::sim contourd::arm_model contourd::codecs
       spdlog::spdlog
  TIMEOUT 300
  LABELS fuzz)
target_include_directories(fuzz_corpus_replay_test PRIVATE ${_common})
target_compile_definitions(fuzz_corpus_replay_test PRIVATE
  CONTOURD_FUZZ_CORPUS_DIR="${CMAKE_CURRENT_SOURCE_DIR}/corpus")
# GCC 12 warns falsely about Boost 1.74's coroutine frame allocator (see daemon/CMakeLists.txt).
set_source_files_properties(api_session_fuzz.cpp PROPERTIES COMPILE_OPTIONS -Wno-mismatched-new-delete)

# libFuzzer binaries: configure with the fuzz preset (CMakePresets.json), build the target
# `fuzzers`. Libraries are compiled with -fsanitize=fuzzer-no-link (coverage) and ASan+UBSan
# (CONTOURD_SANITIZE); only these executables link libFuzzer's main.
option(CONTOURD_LIBFUZZER "Build the libFuzzer targets (needs clang; the fuzz preset)" OFF)
if(CONTOURD_LIBFUZZER)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "CONTOURD_LIBFUZZER needs clang (libFuzzer): configure with "
                        "`cmake --preset fuzz` (clang-14, libclang-rt-14-dev)")
  endif()
  set(_targets)
  foreach(spec
      "dynamixel_status|${_common}/dynamixel_status_fuzz.cpp|contourd::codecs"
      "ft300_stream|${_common}/ft300_stream_fuzz.cpp|contourd::codecs"
      "canopen_frames|${_common}/canopen_frames_fuzz.cpp|contourd::codecs"
      "canopen_slave|${_common}/canopen_slave_fuzz.cpp|contourd::codecs"
      "api_session|api_session_fuzz.cpp|contourd::daemon,spdlog::spdlog"
      "config_toml|config_fuzz.cpp|contourd::daemon"
      "part_file|part_file_fuzz.cpp|contourd::part"
      "cell_file|cell_file_fuzz.cpp|contourd::sim"
      "urdf|urdf_fuzz.cpp|contourd::arm_model")
    string(REPLACE "|" ";" spec "${spec}")
    list(GET spec 0 name)
    list(GET spec 1 source)
    list(GET spec 2 libs)
    string(REPLACE "," ";" libs "${libs}")
    add_executable(fuzz_${name} ${source} ${_common}/fuzz_stats.cpp)
    contourd_target_defaults(fuzz_${name})
    target_include_directories(fuzz_${name} PRIVATE ${_common})
    target_compile_definitions(fuzz_${name} PRIVATE CONTOURD_LIBFUZZER)
    target_link_options(fuzz_${name} PRIVATE -fsanitize=fuzzer)
    target_link_libraries(fuzz_${name} PRIVATE ${libs})
    set_target_properties(fuzz_${name} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/fuzz)
    list(APPEND _targets fuzz_${name})
  endforeach()
  add_custom_target(fuzzers DEPENDS ${_targets})
endif()
