# Protocol codecs: byte-for-byte vendor vectors, parsers under garbage, truncation and bad CRCs.
contourd_add_test(drivers_codec_test
  SOURCES
    dynamixel_protocol_test.cpp
    ft300_codec_test.cpp
    canopen_codec_test.cpp
    ati_netft_can_test.cpp
    can_error_frame_test.cpp
    link_timing_test.cpp
    cia402_axis_test.cpp
    canopen_slave_nmt_test.cpp
    canopen_slave_pdo_test.cpp
  LIBS contourd::codecs
  TIMEOUT 60
  LABELS drivers)

# Driver framework pieces: lifecycle, stream buffer, meters, I/O executor, drive setup,
# manual clock and the drivers' timer, in-memory CAN bus.
contourd_add_test(drivers_framework_test
  SOURCES
    stream_buffer_test.cpp
    meters_test.cpp
    io_executor_test.cpp
    drive_setup_test.cpp
    lifecycle_device_test.cpp
    memory_bus_test.cpp
    timer_test.cpp
  LIBS contourd::drivers
  TIMEOUT 60
  LABELS drivers)

# Transports: serial over openpty() pairs, CAN over SOCK_SEQPACKET socketpairs (SocketCAN where
# the kernel has AF_CAN; skipped with the reason otherwise).
contourd_add_test(drivers_transport_test
  SOURCES
    serial_port_test.cpp
    can_channel_test.cpp
  LIBS contourd::drivers
  TIMEOUT 60
  LABELS drivers)

# Fuzz targets (libFuzzer entry points with -DCONTOURD_LIBFUZZER) replayed under GoogleTest.
set(CONTOURD_DRIVERS_FUZZ_SOURCES
  fuzz/fuzz_stats.cpp
  fuzz/dynamixel_status_fuzz.cpp
  fuzz/ft300_stream_fuzz.cpp
  fuzz/canopen_frames_fuzz.cpp)
contourd_add_test(drivers_fuzz_replay_test
  SOURCES fuzz/fuzz_replay_test.cpp ${CONTOURD_DRIVERS_FUZZ_SOURCES}
  LIBS contourd::codecs
  TIMEOUT 120
  LABELS drivers fuzz)

# Optional: real libFuzzer binaries, built with clang++-14 outside the gcc toolchain from the
# sources of contourd::codecs (no third-party library). Off by default. Run e.g.
#   build/fuzz/fuzz_dynamixel_status -max_total_time=60 corpus_dir/
option(CONTOURD_LIBFUZZER "Build the drivers fuzz targets with clang++-14 -fsanitize=fuzzer" OFF)
if(CONTOURD_LIBFUZZER)
  find_program(CONTOURD_CLANGXX NAMES clang++-14 REQUIRED)
  set(_drivers ${CMAKE_SOURCE_DIR}/drivers)
  set(_fuzz ${CMAKE_CURRENT_SOURCE_DIR}/fuzz)
  get_target_property(_codec_dir contourd_codecs SOURCE_DIR)
  get_target_property(_codec_sources contourd_codecs SOURCES)
  list(TRANSFORM _codec_sources PREPEND ${_codec_dir}/)
  set(_fuzzers)
  foreach(name dynamixel_status ft300_stream canopen_frames)
    set(_out ${CMAKE_BINARY_DIR}/fuzz/fuzz_${name})
    add_custom_command(OUTPUT ${_out}
      COMMAND ${CMAKE_COMMAND} -E make_directory ${CMAKE_BINARY_DIR}/fuzz
      COMMAND ${CONTOURD_CLANGXX} -std=c++20 -O1 -g -fsanitize=fuzzer,address,undefined
              -DCONTOURD_LIBFUZZER -I${_drivers}/include -I${_fuzz}
              ${_fuzz}/${name}_fuzz.cpp ${_fuzz}/fuzz_stats.cpp ${_codec_sources} -o ${_out}
      DEPENDS ${_fuzz}/${name}_fuzz.cpp ${_fuzz}/fuzz_stats.cpp ${_fuzz}/fuzz_target.hpp ${_codec_sources}
      COMMENT "libFuzzer target fuzz_${name} (clang++-14)"
      VERBATIM)
    list(APPEND _fuzzers ${_out})
  endforeach()
  add_custom_target(drivers_fuzzers ALL DEPENDS ${_fuzzers})
endif()

# Serial drivers end to end against the emulated cell (Dynamixel chain, FT 300) over ptys.
contourd_add_test(test_dynamixel_driver
  SOURCES test_dynamixel_driver.cpp
  LIBS contourd::drivers contourd::emulators
  TIMEOUT 120
  LABELS drivers serial)
target_compile_definitions(test_dynamixel_driver PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")
contourd_add_test(test_ft300_driver
  SOURCES test_ft300_driver.cpp
  LIBS contourd::drivers contourd::emulators
  TIMEOUT 120
  LABELS drivers serial)
target_compile_definitions(test_ft300_driver PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")

# CANopen master, CiA 402 arm driver and ATI CAN driver against a node played by the test over
# SOCK_SEQPACKET (frames written out from CiA 301/402 and the ATI manual).
contourd_add_test(drivers_can_master_test
  SOURCES
    canopen_master_test.cpp
    canopen_arm_test.cpp
    ati_force_driver_test.cpp
    ati_memory_bus_test.cpp
  LIBS contourd::drivers
  TIMEOUT 60
  LABELS drivers)

# CANopen arm + ATI CAN force drivers end to end against the emulated cell's CAN bus.
contourd_add_test(test_can_drivers
  SOURCES test_can_drivers.cpp
  LIBS contourd::drivers contourd::emulators
  TIMEOUT 120
  LABELS drivers can)
target_compile_definitions(test_can_drivers PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")
target_include_directories(test_can_drivers PRIVATE ${PROJECT_SOURCE_DIR}/sim/src)
