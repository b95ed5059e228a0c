# Tests of clients/: exports (unit), contourctl and the Python client (against the real daemon).

find_package(EXPAT REQUIRED)   # libexpat1-dev: the SVG well-formedness checks

contourd_add_test(test_clients_export
  SOURCES test_export.cpp
  LIBS contourd::export nlohmann_json::nlohmann_json EXPAT::EXPAT
  LABELS clients)

# Against the real daemon.
contourd_add_test(test_contourctl
  SOURCES test_contourctl.cpp
  LIBS contourd::client contourd::daemon nlohmann_json::nlohmann_json EXPAT::EXPAT
  TIMEOUT 300
  LABELS clients integration)
target_compile_definitions(test_contourctl PRIVATE
  CONTOURD_BIN="$<TARGET_FILE:contourd>"
  CONTOURCTL_BIN="$<TARGET_FILE:contourctl>")
add_dependencies(test_contourctl contourd contourctl)

# The demo's steps (trace, export, score against the true outline, replay) for each sample part.
contourd_add_test(test_demo_steps
  SOURCES test_demo_steps.cpp
  LIBS contourd::client contourd::part nlohmann_json::nlohmann_json EXPAT::EXPAT fmt::fmt
  TIMEOUT 300
  LABELS clients integration)
target_compile_definitions(test_demo_steps PRIVATE
  CONTOURD_BIN="$<TARGET_FILE:contourd>"
  CONTOURCTL_BIN="$<TARGET_FILE:contourctl>"
  CONTOURD_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")
add_dependencies(test_demo_steps contourd contourctl)

# The Python client, with Debian's python3-protobuf (/usr/bin/python3).
add_test(NAME python_client
  COMMAND /usr/bin/python3 -m unittest -v test_python_client
  WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
set_tests_properties(python_client PROPERTIES
  ENVIRONMENT "PYTHONPATH=${CONTOURD_PROTO_PYTHON_DIR};CONTOURD_BIN=$<TARGET_FILE:contourd>;CONTOURD_EXAMPLE=${PROJECT_SOURCE_DIR}/clients/python/examples/trace_and_plot.py;PYTHONDONTWRITEBYTECODE=1"
  TIMEOUT 600
  LABELS "clients;integration;python")

# contour-web against the real daemon (HTTP, the page's WebSocket, roles, a daemon restart) and
# its Foxglove endpoint through the published client library (node, tests/web's node_modules).
find_program(CONTOUR_WEB_NODE node)
contourd_add_test(test_contour_web
  SOURCES test_contour_web.cpp
  LIBS contourd::client Boost::headers nlohmann_json::nlohmann_json OpenSSL::SSL
  TIMEOUT 120
  LABELS clients integration web)
target_compile_definitions(test_contour_web PRIVATE
  CONTOURD_BIN="$<TARGET_FILE:contourd>"
  CONTOUR_WEB_BIN="$<TARGET_FILE:contour-web>"
  CONTOURCTL_BIN="$<TARGET_FILE:contourctl>"
  CONTOUR_WEB_PAGE_DIR="${PROJECT_SOURCE_DIR}/clients/web/page"
  CONTOUR_WEB_TESTS_DIR="${PROJECT_SOURCE_DIR}/tests/web"
  CONTOUR_WEB_NODE="${CONTOUR_WEB_NODE}")
add_dependencies(test_contour_web contourd contourctl contour-web)

# contour-web's outgoing frame queue (unit).
contourd_add_test(test_web_send_queue
  SOURCES test_web_send_queue.cpp
  LABELS clients)
target_include_directories(test_web_send_queue PRIVATE ${PROJECT_SOURCE_DIR}/clients/web/src)
