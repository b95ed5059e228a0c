# contourd: the daemon. contourd_daemon_lib holds everything (tests link it); the contourd
# executable's main() only wires it together.
# The parameter-by-name table is generated from TrackerParams so it never misses a field.
set(CONTOURD_PARAMS_HPP ${PROJECT_SOURCE_DIR}/tracker/include/contourd/tracker/params.hpp)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${CONTOURD_PARAMS_HPP})
file(READ ${CONTOURD_PARAMS_HPP} _params_text)
string(FIND "${_params_text}" "struct TrackerParams" _params_begin)
string(SUBSTRING "${_params_text}" ${_params_begin} -1 _params_text)
string(FIND "${_params_text}" "\n};" _params_end)
string(SUBSTRING "${_params_text}" 0 ${_params_end} _params_text)
string(REGEX MATCHALL "\n[ ]+(double|int|bool) [a-z0-9_]+ = " _params_fields "${_params_text}")
set(CONTOURD_PARAM_ENTRIES "")
foreach(_field IN LISTS _params_fields)
  string(REGEX REPLACE "\n[ ]+(double|int|bool) ([a-z0-9_]+) = " "\\1" _kind "${_field}")
  string(REGEX REPLACE "\n[ ]+(double|int|bool) ([a-z0-9_]+) = " "\\2" _name "${_field}")
  string(SUBSTRING ${_kind} 0 1 _k)
  string(TOUPPER ${_k} _k)
  string(APPEND CONTOURD_PARAM_ENTRIES "    CONTOURD_${_k}(${_name}),\n")
endforeach()
configure_file(src/params_table.inc.in ${CMAKE_CURRENT_BINARY_DIR}/gen/params_table.inc @ONLY)

add_library(contourd_daemon_lib STATIC
  src/config.cpp
  src/hardware_config.cpp
  src/hardware_config_can.cpp
  src/params_map.cpp
  src/logging.cpp
  src/notify.cpp
  src/framing.cpp
  src/store.cpp
  src/tracker_thread.cpp
  src/api_convert.cpp
  src/backend.cpp
  src/app.cpp
)
add_library(contourd::daemon ALIAS contourd_daemon_lib)
target_include_directories(contourd_daemon_lib PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
  PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/gen)
target_link_libraries(contourd_daemon_lib
  PUBLIC contourd::proto contourd::tracker contourd::drivers Threads::Threads
  PRIVATE contourd::version contourd_sim Boost::headers SQLite::SQLite3 spdlog::spdlog fmt::fmt tomlplusplus::tomlplusplus
          nlohmann_json::nlohmann_json PkgConfig::SYSTEMD)
target_compile_definitions(contourd_daemon_lib PRIVATE
  CONTOURD_HAVE_SIM=1
  CONTOURD_SOURCE_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")
contourd_target_defaults(contourd_daemon_lib)

add_executable(contourd src/main.cpp)
target_link_libraries(contourd PRIVATE contourd_daemon_lib contourd::version spdlog::spdlog fmt::fmt)
contourd_target_defaults(contourd)
install(TARGETS contourd RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
# GCC 12 warns falsely about Boost 1.74's coroutine frame allocator (awaitable_frame_base's
# sized operator delete); the allocation and deallocation functions do match.
set_source_files_properties(src/app.cpp PROPERTIES COMPILE_OPTIONS -Wno-mismatched-new-delete)
