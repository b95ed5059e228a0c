# Tests of sim/: the part reader, geometry and scoring (no ODE).
contourd_add_test(test_sim_part
  SOURCES test_part.cpp
  LIBS contourd::part
  LABELS sim)
target_compile_definitions(test_sim_part PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")

# The ODE cell.
contourd_add_test(test_sim_physics
  SOURCES test_sim_physics.cpp
  LIBS contourd::sim
  LABELS sim)
target_compile_definitions(test_sim_physics PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")

contourd_add_test(test_sim_backend
  SOURCES test_sim_backend.cpp
  LIBS contourd::sim
  LABELS sim)
target_compile_definitions(test_sim_backend PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")

# A part of several solids (the calibration plate) in the ODE cell, and the arm's reach round it.
contourd_add_test(test_sim_plate
  SOURCES test_sim_plate.cpp
  LIBS contourd::sim
  LABELS sim)
target_compile_definitions(test_sim_plate PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")

# contour-sim score on a known file: a loop shrunk by 0.5 mm (x_mm) and 1.0 mm (raw).
add_test(NAME ContourSim.ScoresAShrunkLoop
  COMMAND contour-sim score ${PROJECT_SOURCE_DIR}/sim/parts/square-60.json
          ${CMAKE_CURRENT_SOURCE_DIR}/data/square-60-shrunk.csv)
set_tests_properties(ContourSim.ScoresAShrunkLoop PROPERTIES LABELS sim
  PASS_REGULAR_EXPRESSION "rms       0\\.500 mm.*mean      -0\\.500 mm.*closed    yes")
add_test(NAME ContourSim.ScoresRawColumnsAsJson
  COMMAND contour-sim score ${PROJECT_SOURCE_DIR}/sim/parts/square-60.json
          ${CMAKE_CURRENT_SOURCE_DIR}/data/square-60-shrunk.csv --raw --json)
set_tests_properties(ContourSim.ScoresRawColumnsAsJson PROPERTIES LABELS sim
  PASS_REGULAR_EXPRESSION "\"rms_mm\": 1\\.000000.*\"mean_signed_mm\": -1\\.000000.*\"closed\": true")
add_test(NAME ContourSim.RejectsABadCsvWithItsLineNumber
  COMMAND contour-sim score ${PROJECT_SOURCE_DIR}/sim/parts/square-60.json
          ${CMAKE_CURRENT_SOURCE_DIR}/data/bad-contour.csv)
set_tests_properties(ContourSim.RejectsABadCsvWithItsLineNumber PROPERTIES LABELS sim
  WILL_FAIL FALSE PASS_REGULAR_EXPRESSION "bad-contour\\.csv:4: expected 13 fields, got 12")
add_test(NAME ContourSim.RejectsABadPartFile
  COMMAND contour-sim score ${CMAKE_CURRENT_SOURCE_DIR}/data/bowtie.json
          ${CMAKE_CURRENT_SOURCE_DIR}/data/square-60-shrunk.csv)
set_tests_properties(ContourSim.RejectsABadPartFile PROPERTIES LABELS sim
  PASS_REGULAR_EXPRESSION "bowtie\\.json: outline intersects itself")

# Closed loop: the tracker against the ODE cell, lock-step.
contourd_add_test(test_sim_trace
  SOURCES test_sim_trace.cpp
  LIBS contourd::sim
  LABELS sim
  TIMEOUT 300)
target_compile_definitions(test_sim_trace PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")

# The cell's own faults (a jammed motor, a part moved or pushed), lock-step.
contourd_add_test(test_sim_faults
  SOURCES test_sim_faults.cpp
  LIBS contourd::sim
  LABELS sim
  TIMEOUT 300)
target_compile_definitions(test_sim_faults PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")

# Device emulators: vendor frames over the pty, fault switches, contour-sim emulate as a program.
contourd_add_test(test_emulators
  SOURCES test_emulators.cpp
  LIBS contourd::emulators
  LABELS sim serial
  TIMEOUT 120)
target_compile_definitions(test_emulators PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts"
  CONTOUR_SIM_PATH="$<TARGET_FILE:contour-sim>")
add_dependencies(test_emulators contour-sim)
target_include_directories(test_emulators PRIVATE ${PROJECT_SOURCE_DIR}/sim/src)

# The emulated serial line's pacing on given times (sim/src/pty_line.hpp is private to sim/).
contourd_add_test(test_serial_line_pacing
  SOURCES test_serial_line_pacing.cpp
  LIBS contourd::emulators contourd::drivers
  LABELS sim serial)
target_include_directories(test_serial_line_pacing PRIVATE ${PROJECT_SOURCE_DIR}/sim/src)

# The fault-switch language on its own (sim/src/fault_switches.hpp is private to sim/).
contourd_add_test(test_fault_switches
  SOURCES test_fault_switches.cpp
  LIBS contourd::emulators
  LABELS sim)
target_include_directories(test_fault_switches PRIVATE ${PROJECT_SOURCE_DIR}/sim/src)

# The device side of the CiA 402 state machine the emulated drives follow (drivers/canopen).
contourd_add_test(test_cia402_device
  SOURCES test_cia402_device.cpp
  LIBS contourd::drivers
  LABELS sim can)

contourd_add_test(test_canopen_slave_od
  SOURCES test_canopen_slave_od.cpp
  LIBS contourd::drivers
  LABELS sim can)

contourd_add_test(test_sim_mesh
  SOURCES test_sim_mesh.cpp
  LIBS contourd::sim
  LABELS sim)
target_include_directories(test_sim_mesh PRIVATE ${PROJECT_SOURCE_DIR}/sim/src)

# Parts nobody tuned for: seeded outlines from scripts/make-test-parts (stdlib Python), traced in
# continuous mode (tests/sim/EVALUATION.md; scripts/evaluate-parts runs many more).
contourd_add_test(test_unseen_parts
  SOURCES test_unseen_parts.cpp
  LIBS contourd::sim
  LABELS sim
  TIMEOUT 120)
target_compile_definitions(test_unseen_parts PRIVATE
  CONTOURD_MAKE_TEST_PARTS="${PROJECT_SOURCE_DIR}/scripts/make-test-parts"
  CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")

# The CAN bus emulator: CiA 402 drives and the ATI box fed hand-written frames, the hub
# and the fault switches over the Unix socket, contour-sim emulate --arm canopen:unix:PATH.
contourd_add_test(test_can_emulator
  SOURCES test_can_emulator.cpp
  LIBS contourd::emulators
  LABELS sim can
  TIMEOUT 120)
target_include_directories(test_can_emulator PRIVATE ${PROJECT_SOURCE_DIR}/sim/src)
target_compile_definitions(test_can_emulator PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts"
  CONTOUR_SIM_PATH="$<TARGET_FILE:contour-sim>")
add_dependencies(test_can_emulator contour-sim)

# The cell's deviations from the nominal arm and sensor (SimOptions::cell): each one's physical
# signature, and nominal reproducing the ideal cell bit for bit.
contourd_add_test(test_cell_deviations
  SOURCES test_cell_deviations.cpp
  LIBS contourd::sim
  LABELS sim
  TIMEOUT 300)
target_compile_definitions(test_cell_deviations PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")

# The cell file (sim/src/cell.cpp) and the shipped cells; no ODE run.
contourd_add_test(test_cell_file
  SOURCES test_cell_file.cpp
  LIBS contourd::sim
  LABELS sim)
target_compile_definitions(test_cell_file PRIVATE CONTOURD_CELLS_DIR="${PROJECT_SOURCE_DIR}/sim/cells")

# The error budget (sim/src/budget.cpp) on the nominal cell, and contour-sim budget as a program.
contourd_add_test(test_error_budget
  SOURCES test_error_budget.cpp
  LIBS contourd::sim
  LABELS sim
  TIMEOUT 120)
target_compile_definitions(test_error_budget PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")
add_test(NAME ContourSim.BudgetRefusesABadCellFileNamingTheField
  COMMAND contour-sim budget ${PROJECT_SOURCE_DIR}/sim/parts/square-60.json
          --cell ${CMAKE_CURRENT_SOURCE_DIR}/data/bad-cell.json)
set_tests_properties(ContourSim.BudgetRefusesABadCellFileNamingTheField PROPERTIES LABELS sim
  PASS_REGULAR_EXPRESSION "bad-cell\\.json: joints\\[1\\]\\.stiffness_scale: is -0\\.9, must be greater than 0")
add_test(NAME ContourSim.EmulateRefusesABadCellFileBeforeServing
  COMMAND contour-sim emulate --part ${PROJECT_SOURCE_DIR}/sim/parts/square-60.json
          --force ft300:${CMAKE_CURRENT_BINARY_DIR}/never-served --cell ${CMAKE_CURRENT_SOURCE_DIR}/data/bad-cell.json)
set_tests_properties(ContourSim.EmulateRefusesABadCellFileBeforeServing PROPERTIES LABELS sim
  PASS_REGULAR_EXPRESSION "contour-sim emulate: .*bad-cell\\.json: joints\\[1\\]\\.stiffness_scale: is -0\\.9")
add_test(NAME ContourSim.BudgetOnTheNominalCellPrintsEveryGroupAndTheRootSumSquare
  COMMAND contour-sim budget ${PROJECT_SOURCE_DIR}/sim/parts/square-60.json --cell nominal
          --start -110,0 --heading 0)
set_tests_properties(ContourSim.BudgetOnTheNominalCellPrintsEveryGroupAndTheRootSumSquare
  PROPERTIES LABELS sim TIMEOUT 120
  PASS_REGULAR_EXPRESSION "nominal .*stiffness .*kinematics .*backlash .*force sensor .*torque limit .*all together .*root-sum-square of the groups .*errors do not add")

# contour-sim trace --param: a name that is not a tracker parameter is refused by name; a value
# the tracker refuses names the parameter; a slower set speed shows in the trace's own pace.
add_test(NAME ContourSim.TraceRefusesAnUnknownParameterByName
  COMMAND contour-sim trace ${PROJECT_SOURCE_DIR}/sim/parts/square-60.json --mode continuous
          --param tangential_speed=0.05)
set_tests_properties(ContourSim.TraceRefusesAnUnknownParameterByName PROPERTIES LABELS sim
  PASS_REGULAR_EXPRESSION "contour-sim trace: no tracker parameter is called tangential_speed")
add_test(NAME ContourSim.TraceRefusesABadParameterValueNamingIt
  COMMAND contour-sim trace ${PROJECT_SOURCE_DIR}/sim/parts/square-60.json --mode continuous
          --param tangential_speed_m_s=-0.05)
set_tests_properties(ContourSim.TraceRefusesABadParameterValueNamingIt PROPERTIES LABELS sim
  PASS_REGULAR_EXPRESSION "contour-sim trace: .*tangential_speed_m_s")
add_test(NAME ContourSim.TraceAtASetSpeedReportsItsPace
  COMMAND contour-sim trace ${PROJECT_SOURCE_DIR}/sim/parts/square-60.json --mode continuous
          --start -110,0 --heading 0 --param tangential_speed_m_s=0.02 --json)
set_tests_properties(ContourSim.TraceAtASetSpeedReportsItsPace PROPERTIES LABELS sim TIMEOUT 120
  PASS_REGULAR_EXPRESSION "\"closed\": true.*\"speed_mm_s\": 1[0-9]\\.[0-9]+, \"max_force_n\": [3-9]\\.[0-9]+, \"impacts\": 0")

# The cell's deviations against the nominal model: typical.json traces worse than nominal, the
# budget's root-sum-square against the total, nominal.json as the nominal cell.
contourd_add_test(test_cell_budget
  SOURCES test_cell_budget.cpp
  LIBS contourd::sim
  LABELS sim
  TIMEOUT 300)
target_compile_definitions(test_cell_budget PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts"
  CONTOURD_CELLS_DIR="${PROJECT_SOURCE_DIR}/sim/cells")

# Contact replay on a moved part (lock-step): time against the trace, force band, RMS.
contourd_add_test(test_sim_contact_replay
  SOURCES test_sim_contact_replay.cpp
  LIBS contourd::sim contourd::fit
  LABELS sim
  TIMEOUT 300)
target_compile_definitions(test_sim_contact_replay PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")

# Path replay of a continuous trace, on the nominal and the typical cell: time and force.
contourd_add_test(test_sim_replay
  SOURCES test_sim_replay.cpp
  LIBS contourd::sim
  LABELS sim
  TIMEOUT 600)
target_compile_definitions(test_sim_replay PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts"
  CONTOURD_CELLS_DIR="${PROJECT_SOURCE_DIR}/sim/cells")
# The planner's link modes (tracker/src internals) against the cell's ringing.
target_include_directories(test_sim_replay PRIVATE ${PROJECT_SOURCE_DIR}/tracker/src
  ${PROJECT_SOURCE_DIR}/tracker/src/arm_model/include)
