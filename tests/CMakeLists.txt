# Test suites, one folder per area. Each folder registers its GoogleTest binaries with
# contourd_add_test() (cmake/contourd.cmake), so ctest runs them all.
foreach(area support rt tracker drivers sim daemon clients cell)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${area}/CMakeLists.txt)
    add_subdirectory(${area})
  endif()
endforeach()
