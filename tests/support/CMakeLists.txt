# Test support: the analytic contact model (no ODE) for closed-loop tracker tests, and a small
# program that prints the analytic-model figures of the tracker (points, errors, speeds).
add_library(contourd_test_analytic_cell STATIC analytic_cell.cpp)
target_include_directories(contourd_test_analytic_cell PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(contourd_test_analytic_cell
  PUBLIC contourd::tracker contourd::tracker_wording contourd::part)
target_compile_definitions(contourd_test_analytic_cell PRIVATE
  CONTOURD_PARTS_DIR="${CMAKE_SOURCE_DIR}/sim/parts")
contourd_target_defaults(contourd_test_analytic_cell)

add_executable(tracker_figures tracker_figures.cpp)
target_link_libraries(tracker_figures PRIVATE contourd_test_analytic_cell)
contourd_target_defaults(tracker_figures)

# The counting operator new of the no-allocation tests (limit_malloc.hpp).
add_library(contourd_test_limit_malloc STATIC limit_malloc.cpp)
target_include_directories(contourd_test_limit_malloc PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
contourd_target_defaults(contourd_test_limit_malloc)
