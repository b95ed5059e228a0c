# Tracker library tests, one binary per topic.
contourd_add_test(tracker_kinematics_test SOURCES test_kinematics.cpp
  LIBS contourd::tracker contourd_test_limit_malloc)
contourd_add_test(tracker_urdf_test SOURCES test_urdf.cpp LIBS contourd::arm_model contourd::tracker)
contourd_add_test(tracker_rigid_body_test SOURCES test_rigid_body.cpp LIBS contourd::rigid_body)
contourd_add_test(tracker_replay_test SOURCES test_replay.cpp LIBS contourd::tracker)
contourd_add_test(tracker_replay_timing_test SOURCES test_replay_timing.cpp LIBS contourd::tracker)
target_include_directories(tracker_replay_timing_test PRIVATE ${PROJECT_SOURCE_DIR}/tracker/src
  ${PROJECT_SOURCE_DIR}/tracker/src/arm_model/include)
# Tracker parameters, stepping geometry, state machine and closed-loop traces.
contourd_add_test(tracker_params_test SOURCES test_params.cpp LIBS contourd::tracker)
contourd_add_test(tracker_params_visit_test SOURCES test_params_visit.cpp LIBS contourd::tracker)
contourd_add_test(tracker_geometry_test SOURCES test_tracker_geometry.cpp LIBS contourd::tracker)
contourd_add_test(tracker_state_test SOURCES test_tracker.cpp
  LIBS contourd_test_analytic_cell contourd_test_limit_malloc)
contourd_add_test(tracker_cell_faults_test SOURCES test_cell_faults.cpp
  LIBS contourd_test_analytic_cell contourd_test_limit_malloc)
contourd_add_test(tracker_contact_replay_test SOURCES test_contact_replay.cpp
  LIBS contourd_test_analytic_cell contourd_test_limit_malloc)
contourd_add_test(tracker_closed_loop_test SOURCES test_tracker_closed_loop.cpp LIBS contourd_test_analytic_cell)
# The tracker's parts alone, on synthetic inputs (they are internal: tracker/src headers).
contourd_add_test(tracker_parts_test
  SOURCES test_motion.cpp test_force_monitor.cpp test_friction_estimator.cpp
          test_rate_estimator.cpp test_contour_recorder.cpp test_continuous_laws.cpp
          test_wording.cpp test_part_motion.cpp
  LIBS contourd::tracker contourd::tracker_wording)
target_include_directories(tracker_parts_test PRIVATE ${PROJECT_SOURCE_DIR}/tracker/src)
contourd_add_test(tracker_touch_test SOURCES test_touch.cpp test_touch_drift.cpp
  LIBS contourd_test_analytic_cell contourd_test_limit_malloc)
# The cell's safety envelope: the safety force in every phase and the command limiter.
contourd_add_test(tracker_late_tick_test SOURCES test_late_tick.cpp LIBS contourd_test_analytic_cell)
contourd_add_test(tracker_safety_test SOURCES test_safety.cpp test_workspace_box.cpp
  LIBS contourd_test_analytic_cell contourd_test_limit_malloc)
