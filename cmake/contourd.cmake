# Project-wide helpers: warnings and sanitizers for our own targets only.

# -Werror is for development (the dev preset turns it on): a distribution's newer or older
# compiler, or GCC 12's -O3 false positives (-Wrestrict, -Wstringop-overflow in libstdc++),
# must not fail a release build.
option(CONTOURD_WERROR "Treat warnings as errors in project code" OFF)
set(CONTOURD_WARNINGS -Wall -Wextra -Wpedantic)
if(CONTOURD_WERROR)
  list(APPEND CONTOURD_WARNINGS -Werror)
endif()

# lld links a test binary in about a third of GNU ld's time, and a build links over a hundred.
set(CONTOURD_LINKER "lld" CACHE STRING "Linker for every target (-fuse-ld=NAME): lld, gold, bfd, or empty for the compiler's default")
if(CONTOURD_LINKER)
  include(CheckLinkerFlag)
  check_linker_flag(CXX "-fuse-ld=${CONTOURD_LINKER}" CONTOURD_LINKER_WORKS_${CONTOURD_LINKER})
  if(CONTOURD_LINKER_WORKS_${CONTOURD_LINKER})
    add_link_options(-fuse-ld=${CONTOURD_LINKER})
  else()
    message(STATUS "contourd: the compiler cannot link with -fuse-ld=${CONTOURD_LINKER}: its default linker is used (Debian package lld for lld)")
  endif()
endif()

# Unity builds of the libraries and programs: a batch of sources parses and instantiates the
# heavy headers they share (Asio, protobuf, Eigen) once, about a third less compile time. The
# test binaries stay one translation unit per source (most have one). OFF for quicker
# incremental rebuilds of one source while working on it.
option(CONTOURD_UNITY_BUILD "Unity builds (batches of CMAKE_UNITY_BUILD_BATCH_SIZE sources) of the libraries and programs" ON)
if(CONTOURD_UNITY_BUILD)
  set(CMAKE_UNITY_BUILD ON)
  # A batch includes its sources as headers, so GCC takes a file-local type inside a type with
  # linkage (a coroutine frame holding one) for the header hazard -Wsubobject-linkage is about;
  # within one translation unit it is none.
  add_compile_options($<$<CXX_COMPILER_ID:GNU>:-Wno-subobject-linkage>)
endif()

if(CONTOURD_SANITIZE)
  set(CONTOURD_SANITIZE_FLAGS -fsanitize=${CONTOURD_SANITIZE} -fno-omit-frame-pointer -fno-sanitize-recover=all)
endif()

# contourd_target_defaults(<target>): the warnings and the chosen sanitizers.
function(contourd_target_defaults target)
  target_compile_options(${target} PRIVATE ${CONTOURD_WARNINGS})
  if(CONTOURD_SANITIZE_FLAGS)
    target_compile_options(${target} PRIVATE ${CONTOURD_SANITIZE_FLAGS})
    target_link_options(${target} PRIVATE ${CONTOURD_SANITIZE_FLAGS})
  endif()
endfunction()

# contourd_add_test(<name> SOURCES ... LIBS ...): a GoogleTest binary registered with ctest.
function(contourd_add_test name)
  cmake_parse_arguments(ARG "" "TIMEOUT" "SOURCES;LIBS;LABELS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  set_target_properties(${name} PROPERTIES UNITY_BUILD OFF)
  contourd_target_defaults(${name})
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} GTest::gtest_main GTest::gmock)
  set_target_properties(${name} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/tests)
  if(NOT ARG_TIMEOUT)
    set(ARG_TIMEOUT 300)
  endif()
  # Per label, so that the sanitizer suites build only the binaries they run (tests/CMakeLists.txt).
  if(NOT ARG_LABELS)
    set(ARG_LABELS_FOR_SUITES unlabeled)
  else()
    set(ARG_LABELS_FOR_SUITES ${ARG_LABELS})
  endif()
  foreach(label ${ARG_LABELS_FOR_SUITES})
    set_property(GLOBAL APPEND PROPERTY CONTOURD_TESTS_LABELLED_${label} ${name})
  endforeach()
  set_property(GLOBAL APPEND PROPERTY CONTOURD_TESTS_ALL ${name})
  gtest_discover_tests(${name}
    WORKING_DIRECTORY ${CMAKE_SOURCE_DIR}
    PROPERTIES TIMEOUT ${ARG_TIMEOUT} LABELS "${ARG_LABELS}"
    DISCOVERY_TIMEOUT 60)
endfunction()
