# The whole chain through scripts/emulated-cell: the device emulators (contour-sim emulate) and
# the built contourd on its hardware backend, driven with the built contourctl.
add_test(NAME cell_serial_trace
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_cell_serial.py)
# The serial lines are Unix sockets (scripts/emulated-cell --serial-transport unix): no kernel
# worker between the emulator and the driver that load can delay (sim/README.md "Stalls").
set_tests_properties(cell_serial_trace PROPERTIES
  TIMEOUT 240 LABELS "cell;integration"
  ENVIRONMENT "CONTOURD_BUILD_DIR=${CMAKE_BINARY_DIR};CONTOURD_SOURCE_DIR=${PROJECT_SOURCE_DIR}")
# A stepwise trace through the chain takes about 110 s (label slow: ctest -LE slow skips it).
add_test(NAME cell_serial_trace_stepwise
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_cell_serial.py
          SerialCell.test_1_the_daemon_runs_on_the_hardware_backend_wired_to_the_emulators
          SerialCell.test_2_traces_close_within_the_simulator_bounds)
set_tests_properties(cell_serial_trace_stepwise PROPERTIES
  TIMEOUT 300 LABELS "cell;integration;slow"
  ENVIRONMENT "CONTOURD_BUILD_DIR=${CMAKE_BINARY_DIR};CONTOURD_SOURCE_DIR=${PROJECT_SOURCE_DIR};CELL_TRACE_MODES=stepwise")
# The same through scripts/emulated-cell can (CiA 402 drives and the ATI box on one emulated
# CAN bus); helpers shared in cell_harness.py.
add_test(NAME cell_can_trace
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_cell_can.py)
set_tests_properties(cell_can_trace PROPERTIES
  TIMEOUT 240 LABELS "cell;integration"
  ENVIRONMENT "CONTOURD_BUILD_DIR=${CMAKE_BINARY_DIR};CONTOURD_SOURCE_DIR=${PROJECT_SOURCE_DIR}")
add_test(NAME cell_can_trace_stepwise
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_cell_can.py
          CanCell.test_1_the_daemon_runs_on_the_hardware_backend_on_the_emulated_can_bus
          CanCell.test_2_traces_close_within_the_simulator_bounds)
set_tests_properties(cell_can_trace_stepwise PROPERTIES
  TIMEOUT 300 LABELS "cell;integration;slow"
  ENVIRONMENT "CONTOURD_BUILD_DIR=${CMAKE_BINARY_DIR};CONTOURD_SOURCE_DIR=${PROJECT_SOURCE_DIR};CELL_TRACE_MODES=stepwise")
add_test(NAME cell_can_trace_pp_stepwise
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_cell_can.py CanCellProfilePosition)
set_tests_properties(cell_can_trace_pp_stepwise PROPERTIES
  TIMEOUT 300 LABELS "cell;integration;slow"
  ENVIRONMENT "CONTOURD_BUILD_DIR=${CMAKE_BINARY_DIR};CONTOURD_SOURCE_DIR=${PROJECT_SOURCE_DIR};CELL_TRACE_MODES=stepwise")

# The fault table's link and drive cases mid-trace (docs/FAULTS.md): each cell's cases share one
# scripts/emulated-cell run, about 65 s (serial) and 55 s (CAN) of real time. Not both at once:
# two real-time cells on a loaded 2-core machine stall each other's devices into faults of
# their own (a lost contact at a corner, a silent force box).
foreach(cell_mode serial can)
  if(cell_mode STREQUAL "serial")
    set(cell_class SerialCellFaults)
  else()
    set(cell_class CanCellFaults)
  endif()
  add_test(NAME cell_faults_${cell_mode}
    COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_cell_faults.py ${cell_class})
  set_tests_properties(cell_faults_${cell_mode} PROPERTIES
    TIMEOUT 300 LABELS "cell;integration" RESOURCE_LOCK emulated_cell_faults
    ENVIRONMENT "CONTOURD_BUILD_DIR=${CMAKE_BINARY_DIR};CONTOURD_SOURCE_DIR=${PROJECT_SOURCE_DIR}")
endforeach()

contourd_add_test(serial_limits_test
  SOURCES serial_limits_test.cpp
  LIBS contourd::sim contourd::tracker
  TIMEOUT 120
  LABELS cell)
target_compile_definitions(serial_limits_test PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")

contourd_add_test(serial_link_figures
  SOURCES serial_link_figures.cpp
  LIBS contourd::drivers contourd::emulators contourd::sim contourd::part
  TIMEOUT 120
  LABELS cell)
target_compile_definitions(serial_link_figures PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")
