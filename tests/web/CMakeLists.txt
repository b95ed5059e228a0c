# The page of contour-web in a real browser (browser.test.mjs): Debian's chromium, headless,
# driven by puppeteer-core from tests/web/node_modules (scripts/test runs `npm ci` here first),
# against contour-web on contourd --sim. Registered only where node is installed and contour-web
# is built.
find_program(CONTOUR_WEB_NODE node)
if(NOT CONTOUR_WEB_NODE)
  message(STATUS "node not found: the browser tests (tests/web) are not registered")
  return()
endif()
if(NOT TARGET contour-web)
  message(STATUS "no contour-web target: the browser tests (tests/web) are not registered")
  return()
endif()
add_test(NAME web_browser
  COMMAND ${CONTOUR_WEB_NODE} --test --test-reporter=spec ${CMAKE_CURRENT_SOURCE_DIR}/browser.test.mjs)
# Label browser: the sanitizer suites leave it out (chromium's time is not the code under test's;
# contour-web runs under them in test_contour_web).
set_tests_properties(web_browser PROPERTIES
  TIMEOUT 120 LABELS "browser;integration"
  ENVIRONMENT "CONTOURD_BIN=$<TARGET_FILE:contourd>;CONTOURCTL_BIN=$<TARGET_FILE:contourctl>;CONTOUR_WEB_BIN=$<TARGET_FILE:contour-web>;CONTOURD_SOURCE_DIR=${PROJECT_SOURCE_DIR};CONTOUR_WEB_SCREENSHOT=${CMAKE_BINARY_DIR}/web-view.png")
