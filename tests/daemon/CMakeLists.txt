# Tests of daemon/: unit tests of the library, and integration tests that start the built
# contourd (--sim --sim-speed max on a temporary socket and database) and drive it through
# its API, in C++ and in Python.
contourd_add_test(test_daemon_units
  SOURCES test_daemon_units.cpp test_hardware_can_config.cpp test_daemon_auth.cpp
    test_store_locations.cpp test_store_calibrations.cpp
  LIBS contourd::daemon
  LABELS daemon)
target_compile_definitions(test_daemon_units PRIVATE CONTOURD_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

# Durability: synchronous=FULL where it matters, a full disk, damaged files, retention, names.
contourd_add_test(test_store_durability
  SOURCES test_store_durability.cpp
  LIBS contourd::daemon SQLite::SQLite3
  LABELS daemon)
target_compile_definitions(test_store_durability PRIVATE CONTOURD_BIN="$<TARGET_FILE:contourd>")
add_dependencies(test_store_durability contourd)
# The [safety] envelope: configuration, GetConfig's map, requests beyond it refused.
contourd_add_test(test_daemon_safety
  SOURCES test_daemon_safety.cpp
  LIBS contourd::daemon
  LABELS daemon)
target_compile_definitions(test_daemon_safety PRIVATE CONTOURD_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

contourd_add_test(test_daemon_rooms
  SOURCES test_daemon_rooms.cpp
  LIBS contourd::daemon
  LABELS daemon)
# GCC 12 warns falsely about Boost 1.74's coroutine frame allocator (see daemon/CMakeLists.txt).
set_source_files_properties(test_daemon_rooms.cpp PROPERTIES COMPILE_OPTIONS -Wno-mismatched-new-delete)

contourd_add_test(test_wire_framing
  SOURCES test_wire_framing.cpp
  LIBS contourd::wire contourd::proto
  LABELS daemon)

contourd_add_test(test_tracker_loop_alloc
  SOURCES test_tracker_loop_alloc.cpp
  LIBS contourd::daemon contourd::sim contourd::part contourd_test_limit_malloc
  TIMEOUT 120
  LABELS daemon)
target_compile_definitions(test_tracker_loop_alloc PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")

contourd_add_test(test_daemon_api
  SOURCES test_daemon_api.cpp
  LIBS contourd::proto contourd::wire
  TIMEOUT 120
  LABELS daemon)
target_compile_definitions(test_daemon_api PRIVATE CONTOURD_BIN="$<TARGET_FILE:contourd>")
add_dependencies(test_daemon_api contourd)

contourd_add_test(test_daemon_lifecycle
  SOURCES test_daemon_lifecycle.cpp
  LIBS contourd::proto contourd::wire contourd::part
  TIMEOUT 180
  LABELS daemon)
target_compile_definitions(test_daemon_lifecycle PRIVATE
  CONTOURD_BIN="$<TARGET_FILE:contourd>"
  CONTOURD_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")
add_dependencies(test_daemon_lifecycle contourd)

# The I/O path under abuse: floods, idle crowds, the watchdog, the order of pushes.
contourd_add_test(test_daemon_io
  SOURCES test_daemon_io.cpp
  LIBS contourd::proto contourd::wire
  TIMEOUT 300
  LABELS daemon)
target_compile_definitions(test_daemon_io PRIVATE CONTOURD_BIN="$<TARGET_FILE:contourd>")
add_dependencies(test_daemon_io contourd)

# TLS on the TCP listeners ([tls]): contourctl and the client over it, plain and silent clients
# on the TLS port, client certificates, non-loopback addresses, configuration errors. The
# certificates are made per run with the openssl command.
contourd_add_test(test_daemon_tls
  SOURCES test_daemon_tls.cpp
  LIBS contourd::daemon contourd::client Boost::headers OpenSSL::SSL
  TIMEOUT 180
  LABELS daemon)
target_compile_definitions(test_daemon_tls PRIVATE
  CONTOURD_BIN="$<TARGET_FILE:contourd>"
  CONTOURCTL_BIN="$<TARGET_FILE:contourctl>")
add_dependencies(test_daemon_tls contourd contourctl)

contourd_add_test(test_daemon_sim_part
  SOURCES test_daemon_sim_part.cpp
  LIBS contourd::proto contourd::wire contourd::part
  TIMEOUT 180
  LABELS daemon)
target_compile_definitions(test_daemon_sim_part PRIVATE
  CONTOURD_BIN="$<TARGET_FILE:contourd>"
  CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")
add_dependencies(test_daemon_sim_part contourd)

add_test(NAME daemon_python_api
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_api.py)
set_tests_properties(daemon_python_api PROPERTIES
  TIMEOUT 120 LABELS "daemon;integration"
  ENVIRONMENT "CONTOURD_BIN=$<TARGET_FILE:contourd>;CONTOURD_PYTHON_DIR=${CMAKE_BINARY_DIR}/python")

# Roles and tokens against the daemon (Unix socket and loopback TCP), with the Python client.
add_test(NAME daemon_python_auth
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_auth.py)
set_tests_properties(daemon_python_auth PROPERTIES
  TIMEOUT 120 LABELS "daemon;integration"
  ENVIRONMENT "CONTOURD_BIN=$<TARGET_FILE:contourd>;CONTOURD_PYTHON_DIR=${CMAKE_BINARY_DIR}/python;PYTHONDONTWRITEBYTECODE=1")

# The Python client over TLS with client certificates, and its lease helpers (take_control, the
# session token).
add_test(NAME daemon_python_tls
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_tls.py)
set_tests_properties(daemon_python_tls PROPERTIES
  TIMEOUT 120 LABELS "daemon;integration"
  ENVIRONMENT "CONTOURD_BIN=$<TARGET_FILE:contourd>;CONTOURD_PYTHON_DIR=${CMAKE_BINARY_DIR}/python;PYTHONDONTWRITEBYTECODE=1")

# The daemon-wide budget of token guesses: many connections guessing at once share it.
add_test(NAME daemon_python_auth_budget
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_auth_budget.py)
set_tests_properties(daemon_python_auth_budget PROPERTIES
  TIMEOUT 120 LABELS "daemon;integration"
  ENVIRONMENT "CONTOURD_BIN=$<TARGET_FILE:contourd>;CONTOURD_PYTHON_DIR=${CMAKE_BINARY_DIR}/python;PYTHONDONTWRITEBYTECODE=1")

# CompareContours on contours stored straight into the database, with contourctl and Python.
contourd_add_test(test_daemon_compare
  SOURCES test_daemon_compare.cpp
  LIBS contourd::daemon nlohmann_json::nlohmann_json
  TIMEOUT 120
  LABELS daemon)
target_compile_definitions(test_daemon_compare PRIVATE
  CONTOURD_BIN="$<TARGET_FILE:contourd>"
  CONTOURCTL_BIN="$<TARGET_FILE:contourctl>"
  CONTOURD_PYTHON_DIR="${CMAKE_BINARY_DIR}/python")
add_dependencies(test_daemon_compare contourd contourctl contourd_client_python)
contourd_add_test(test_daemon_locate
  SOURCES test_daemon_locate.cpp
  LIBS contourd::proto contourd::wire contourd::part
  TIMEOUT 600
  LABELS daemon)
target_compile_definitions(test_daemon_locate PRIVATE
  CONTOURD_BIN="$<TARGET_FILE:contourd>"
  CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")
add_dependencies(test_daemon_locate contourd)

# The force drift taken out of a trace's points: Store::correct_drift, and a trace on a drifting
# simulated cell through the tracker and store threads.
contourd_add_test(test_store_drift
  SOURCES test_store_drift.cpp
  LIBS contourd::daemon contourd::sim contourd::part
  TIMEOUT 300
  LABELS daemon)
target_compile_definitions(test_store_drift PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")
set_source_files_properties(test_store_drift.cpp PROPERTIES COMPILE_OPTIONS -Wno-mismatched-new-delete)

contourd_add_test(test_tracker_touch
  SOURCES test_tracker_touch.cpp
  LIBS contourd::daemon contourd::sim contourd::part contourd_test_limit_malloc
  TIMEOUT 120
  LABELS daemon)
target_compile_definitions(test_tracker_touch PRIVATE CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")
set_source_files_properties(test_tracker_touch.cpp PROPERTIES COMPILE_OPTIONS -Wno-mismatched-new-delete)

# A similar part end to end (Python client): trace, bumped copy moved, locate, contact replay,
# compare by the location; a different part refused and nothing replayed on it.
add_test(NAME daemon_similar_part
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_similar_part.py)
set_tests_properties(daemon_similar_part PROPERTIES
  TIMEOUT 180 LABELS "daemon;integration"
  ENVIRONMENT "CONTOURD_BIN=$<TARGET_FILE:contourd>;CONTOURD_PYTHON_DIR=${CMAKE_BINARY_DIR}/python;CONTOURD_PARTS_DIR=${PROJECT_SOURCE_DIR}/sim/parts")

# Calibrate on the simulated typical cell with the calibration plate: identified against the
# cell file's truth, a wrong artefact refused, the previous calibration kept.
contourd_add_test(test_daemon_calibrate
  SOURCES test_daemon_calibrate.cpp
  LIBS contourd::proto contourd::wire contourd::tracker nlohmann_json::nlohmann_json
  TIMEOUT 600
  LABELS daemon)
target_compile_definitions(test_daemon_calibrate PRIVATE
  CONTOURD_BIN="$<TARGET_FILE:contourd>"
  CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts"
  CONTOURD_CELLS_DIR="${PROJECT_SOURCE_DIR}/sim/cells")
add_dependencies(test_daemon_calibrate contourd)
# The stored calibrations through the API: list, show, use, clear, and the model at start.
contourd_add_test(test_daemon_calibration
  SOURCES test_daemon_calibration.cpp
  LIBS contourd::daemon contourd::proto contourd::wire SQLite::SQLite3
  TIMEOUT 300
  LABELS daemon)
target_compile_definitions(test_daemon_calibration PRIVATE CONTOURD_BIN="$<TARGET_FILE:contourd>")
add_dependencies(test_daemon_calibration contourd)

# After an unclean stop and the control lease of a client that starts motion and waits.
contourd_add_test(test_daemon_restart
  SOURCES test_daemon_restart.cpp
  LIBS contourd::proto contourd::wire SQLite::SQLite3
  TIMEOUT 300
  LABELS daemon)
target_compile_definitions(test_daemon_restart PRIVATE CONTOURD_BIN="$<TARGET_FILE:contourd>")
add_dependencies(test_daemon_restart contourd)

# The fault table (docs/FAULTS.md): every fault brought on while the arm works, through the
# simulator's fault hooks (CONTOURD_DEBUG_SIM_FAULTS), the API's sim requests and a full disk.
contourd_add_test(test_fault_table
  SOURCES test_fault_table.cpp
  LIBS contourd::daemon contourd::proto contourd::wire
  TIMEOUT 300
  LABELS daemon)
target_compile_definitions(test_fault_table PRIVATE
  CONTOURD_BIN="$<TARGET_FILE:contourd>"
  CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")
add_dependencies(test_fault_table contourd)

# The [safety] workspace box on the tracker thread: a trace that would cross it is held inside,
# faults WORKSPACE and recovers once the part fits.
contourd_add_test(test_workspace_box
  SOURCES test_workspace_box.cpp
  LIBS contourd::proto contourd::wire contourd::tracker contourd::arm_model
  TIMEOUT 180
  LABELS daemon)
target_compile_definitions(test_workspace_box PRIVATE CONTOURD_BIN="$<TARGET_FILE:contourd>")
add_dependencies(test_workspace_box contourd)

# Pushes and status fields for a live view: Subscribe.points, the lease holder, the search raster.
contourd_add_test(test_daemon_push
  SOURCES test_daemon_push.cpp
  LIBS contourd::proto contourd::wire
  TIMEOUT 120
  LABELS daemon)
target_compile_definitions(test_daemon_push PRIVATE
  CONTOURD_BIN="$<TARGET_FILE:contourd>"
  CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")
add_dependencies(test_daemon_push contourd)
