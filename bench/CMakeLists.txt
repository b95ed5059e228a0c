# bench/: programs scripts/bench runs. Each one also runs for a tiny duration as a
# ctest smoke test (label "bench") so they cannot rot.

# Google Benchmark: Tracker::step alone, fed a recorded lock-step trace.
add_executable(contourd-bench-tracker tracker_step_bench.cpp)
target_link_libraries(contourd-bench-tracker PRIVATE contourd::sim contourd::tracker benchmark::benchmark)
target_compile_definitions(contourd-bench-tracker PRIVATE CONTOURD_BENCH_PARTS_DIR="${PROJECT_SOURCE_DIR}/sim/parts")
contourd_target_defaults(contourd-bench-tracker)

# The simulated cell: cost of one simulated ms against part vertex count.
add_executable(contourd-simbench simbench.cpp)
target_link_libraries(contourd-simbench PRIVATE contourd::sim)
contourd_target_defaults(contourd-simbench)

# The API under load (GetStatus round trips, status stream) and the echo floor.
add_executable(contourd-apibench apibench.cpp)
target_link_libraries(contourd-apibench PRIVATE contourd::client contourd::wire Boost::headers Threads::Threads)
contourd_target_defaults(contourd-apibench)

# Fills a store with synthetic contours through the daemon's Store class.
add_executable(contourd-store-fill store_fill.cpp)
target_link_libraries(contourd-store-fill PRIVATE contourd::daemon)
contourd_target_defaults(contourd-store-fill)

# What synchronous=FULL costs a point batch (NORMAL vs FULL commit medians) and a contour's end.
add_executable(contourd-store-sync-bench store_sync_bench.cpp)
target_link_libraries(contourd-store-sync-bench PRIVATE contourd::daemon SQLite::SQLite3)
contourd_target_defaults(contourd-store-sync-bench)

if(CONTOURD_BUILD_TESTS)
  set(_bench_tmp ${CMAKE_CURRENT_BINARY_DIR}/smoke)
  file(MAKE_DIRECTORY ${_bench_tmp})
  add_test(NAME bench.tracker_step
    COMMAND contourd-bench-tracker --record-s=1.5 --benchmark_min_time=0.01
            --benchmark_filter=square-60)
  add_test(NAME bench.simbench COMMAND contourd-simbench --vertices 24,400 --seconds 0.2 --json)
  add_test(NAME bench.api_echo_unix
    COMMAND contourd-apibench echo --listen unix:${_bench_tmp}/echo.sock --clients 2 --seconds 0.3 --json)
  add_test(NAME bench.api_echo_tcp
    COMMAND contourd-apibench echo --listen tcp:127.0.0.1:0 --clients 2 --seconds 0.3 --json)
  add_test(NAME bench.store_fill
    COMMAND ${CMAKE_COMMAND} -E rm -f ${_bench_tmp}/fill.db ${_bench_tmp}/fill.db-wal ${_bench_tmp}/fill.db-shm)
  add_test(NAME bench.store_fill_run
    COMMAND contourd-store-fill ${_bench_tmp}/fill.db --contours 5 --points 50 --json)
  set_tests_properties(bench.store_fill_run PROPERTIES DEPENDS bench.store_fill)
  add_test(NAME bench.store_sync
    COMMAND contourd-store-sync-bench ${_bench_tmp}/sync --batches 4 --points 16 --json)
  # The report driver in its smoke variant: one trace through the real daemon, each section's
  # programs for a fraction of a second (apibench status/echo, simbench, store-fill, gbench).
  add_test(NAME bench.report_smoke
    COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/run_bench.py --smoke
            --build ${CMAKE_BINARY_DIR} --out ${_bench_tmp}/out)
  set_tests_properties(bench.report_smoke PROPERTIES LABELS bench TIMEOUT 120)
  set_tests_properties(bench.tracker_step bench.simbench bench.api_echo_unix bench.api_echo_tcp
                       bench.store_fill bench.store_fill_run bench.store_sync
                       PROPERTIES LABELS bench TIMEOUT 60)
endif()
