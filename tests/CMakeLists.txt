# Test suites, one folder per area. Each folder registers its GoogleTest binaries with
# contourd_add_test() (cmake/contourd.cmake), so ctest runs them all.
foreach(area support rt tracker fit calib drivers sim daemon clients cell install)
  add_subdirectory(${area})
endforeach()
