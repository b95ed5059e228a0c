cmake_minimum_required(VERSION 3.25)
project(contourd VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

# Programs land in build/bin so scripts and people find them.
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
set(CMAKE_LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)
set(CMAKE_ARCHIVE_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)

set(CONTOURD_SANITIZE "" CACHE STRING "Sanitizers for project code: '', 'address,undefined' or 'thread'")
option(CONTOURD_BUILD_TESTS "Build the test suites" ON)

include(GNUInstallDirs)
include(cmake/contourd.cmake)
include(cmake/dependencies.cmake)

# contourd::version: the generated contourd/version.hpp (CONTOURD_VERSION from project()).
configure_file(cmake/version.hpp.in ${CMAKE_BINARY_DIR}/gen/version/contourd/version.hpp @ONLY)
add_library(contourd_version INTERFACE)
add_library(contourd::version ALIAS contourd_version)
target_include_directories(contourd_version INTERFACE ${CMAKE_BINARY_DIR}/gen/version)

if(CONTOURD_BUILD_TESTS)
  enable_testing()
  include(GoogleTest)
endif()

# One library target per folder; dependencies point down the table in docs/design.md.
add_subdirectory(textparse)   # header-only, standard library only: below every folder
add_subdirectory(proto)
add_subdirectory(rt)
add_subdirectory(tracker)
add_subdirectory(drivers)
add_subdirectory(sim)
add_subdirectory(daemon)
add_subdirectory(clients)
add_subdirectory(systemd)   # install rules only: unit, sysusers snippet, example configuration
add_subdirectory(bench)     # scripts/bench's programs
if(CONTOURD_BUILD_TESTS)
  add_subdirectory(tests)
endif()
