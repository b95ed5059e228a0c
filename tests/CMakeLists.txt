# Test suites, one folder per area. Each folder registers its GoogleTest binaries with
# contourd_add_test() (cmake/contourd.cmake), so ctest runs them all.
foreach(area support rt tracker fit calib drivers sim daemon clients cell install fuzz web)
  add_subdirectory(${area})
endforeach()

# The sanitizer presets build the test binaries' own sources at CONTOURD_TEST_CODE_FLAGS (-O0:
# a third less compile time; the code under test, in the libraries, keeps the preset's -O1).
set(CONTOURD_TEST_CODE_FLAGS "" CACHE STRING "Extra compile options for the test binaries' own sources")
get_property(_all GLOBAL PROPERTY CONTOURD_TESTS_ALL)
if(CONTOURD_TEST_CODE_FLAGS)
  foreach(t ${_all})
    target_compile_options(${t} PRIVATE ${CONTOURD_TEST_CODE_FLAGS})
  endforeach()
endif()

# The sanitizer suites of .ci/run build only what they run (see scripts/test-sanitizers):
#   sanitizer_suite_asan: every test but the whole-cell traces (label cell), bench, install and
#     the accuracy runs that trace every sample part on the lock-step simulator (error budgets,
#     closed-loop accuracy, the cell's fault detectors' margins: _asan_accuracy below; the same
#     tracker and simulator code runs under ASan in the shorter tests);
#     ctest -LE '^(cell|bench|install|browser)$' (browser: tests/web);
#   sanitizer_suite_tsan: the threaded parts, labels daemon, drivers and web (ctest -L
#     '^(daemon|drivers|web)$' -LE '^fuzz$').
set(_asan_accuracy test_cell_budget test_error_budget test_sim_faults tracker_closed_loop_test)
set(_asan ${_all})
list(REMOVE_ITEM _asan ${_asan_accuracy})
foreach(label cell bench install)
  get_property(_skip GLOBAL PROPERTY CONTOURD_TESTS_LABELLED_${label})
  if(_skip)
    list(REMOVE_ITEM _asan ${_skip})
  endif()
endforeach()
get_property(_daemon GLOBAL PROPERTY CONTOURD_TESTS_LABELLED_daemon)
get_property(_drivers GLOBAL PROPERTY CONTOURD_TESTS_LABELLED_drivers)
get_property(_web GLOBAL PROPERTY CONTOURD_TESTS_LABELLED_web)
get_property(_fuzz GLOBAL PROPERTY CONTOURD_TESTS_LABELLED_fuzz)
set(_tsan ${_daemon} ${_drivers} ${_web})
list(REMOVE_ITEM _tsan ${_fuzz})
# The programs the add_test() tests run (contour-sim, contourd, the Python client).
add_custom_target(sanitizer_suite_asan)
add_dependencies(sanitizer_suite_asan ${_asan} contour-sim contourd contourctl contourd_client_python)
add_custom_target(sanitizer_suite_tsan)
add_dependencies(sanitizer_suite_tsan ${_tsan} contourd contourctl contourd_client_python)
