# cmake --install into <build>/install-stage and the installed programs run from there.
add_test(NAME install_staging_prefix
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_install.py)
set_tests_properties(install_staging_prefix PROPERTIES
  TIMEOUT 180 LABELS install
  ENVIRONMENT "CONTOURD_BUILD_DIR=${CMAKE_BINARY_DIR};CMAKE_COMMAND=${CMAKE_COMMAND};PYTHONDONTWRITEBYTECODE=1")
