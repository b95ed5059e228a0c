# contourd: the daemon. contourd_daemon_lib holds everything (tests link it); the contourd
# executable's main() only wires it together.

# GCC 12 warns falsely about Boost 1.74's coroutine frame allocator (awaitable_frame_base's
# sized operator delete; the allocation and deallocation functions do match). The sources with
# coroutines build as an object library of their own with that warning off, so the rest keep it
# and both can be unity builds (a source with options of its own never joins one).
add_library(contourd_daemon_coroutines OBJECT
  src/app.cpp
  src/tracker_link.cpp
  src/device_health.cpp
  src/lifecycle.cpp
  src/api/session.cpp
  src/api/listener.cpp
  src/api/tls.cpp
  src/api/request_handler.cpp
  src/api/locate.cpp
  src/api/calibrate.cpp
  src/store_worker.cpp
)
target_compile_options(contourd_daemon_coroutines PRIVATE -Wno-mismatched-new-delete)

add_library(contourd_daemon_lib STATIC
  src/config.cpp
  src/hardware_config.cpp
  src/hardware_config_can.cpp
  src/params_map.cpp
  src/safety.cpp
  src/logging.cpp
  src/notify.cpp
  src/store.cpp
  src/tracker_thread.cpp
  src/tracker_wording.cpp
  src/stall_backend.cpp
  src/api_convert.cpp
  src/api/auth.cpp
  src/api/compare.cpp
  src/api/location_pose.cpp
  src/api/calibration.cpp
  src/arm_models.cpp
  src/locate_options.cpp
  src/calibrate_options.cpp
  src/backend.cpp
  src/sim_part.cpp
  src/sim_faults.cpp
)
# Its option table's names (Option, kOptions) are calibrate_options.cpp's too: not in a batch.
set_source_files_properties(src/locate_options.cpp PROPERTIES SKIP_UNITY_BUILD_INCLUSION ON)
# The object library's files become part of contourd_daemon_lib.
target_link_libraries(contourd_daemon_lib PRIVATE contourd_daemon_coroutines)
add_library(contourd::daemon ALIAS contourd_daemon_lib)
foreach(t contourd_daemon_lib contourd_daemon_coroutines)
  target_include_directories(${t} PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
  target_link_libraries(${t}
    PUBLIC contourd::proto contourd::wire contourd::rt contourd::tracker contourd::drivers
           contourd::fit
           Threads::Threads Boost::headers fmt::fmt
    PRIVATE contourd::version contourd::tracker_wording contourd_sim SQLite::SQLite3 spdlog::spdlog
            tomlplusplus::tomlplusplus
            nlohmann_json::nlohmann_json PkgConfig::SYSTEMD)
  target_compile_definitions(${t} PRIVATE
    CONTOURD_HAVE_SIM=1
    CONTOURD_SOURCE_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")
  # TLS on the TCP listeners: Boost.Asio SSL over Debian's OpenSSL (libssl-dev).
  target_link_libraries(${t} PRIVATE OpenSSL::SSL)
  # Calibrate plans its touches and fits the cell's parameters; the active model applies a
  # stored calibration's parameters.
  target_link_libraries(${t} PUBLIC contourd::calib)
  # CompareContours registers and compares outlines.
  target_link_libraries(${t} PRIVATE contourd::fit)
  contourd_target_defaults(${t})
endforeach()

add_executable(contourd src/main.cpp)
target_link_libraries(contourd PRIVATE contourd_daemon_lib contourd::version spdlog::spdlog fmt::fmt)
contourd_target_defaults(contourd)
install(TARGETS contourd RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
