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

# Fuzz targets (libFuzzer entry points with -DCONTOURD_LIBFUZZER) replayed under GoogleTest;
# canopen_slave_fuzz.cpp is replayed from its corpus by tests/fuzz.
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

# libFuzzer binaries of these targets: tests/fuzz/CMakeLists.txt (the fuzz preset).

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
