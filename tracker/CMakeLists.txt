# contourd::arm_model: an ArmSpec from URDF (urdfdom, TinyXML, console_bridge), below the
# tracker. The default arm's URDF is compiled in, so the library reads no files.
file(READ ${CMAKE_CURRENT_SOURCE_DIR}/models/arm5.urdf CONTOURD_DEFAULT_URDF)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS models/arm5.urdf)
configure_file(src/arm_model/default_arm_urdf.cpp.in
  ${CMAKE_CURRENT_BINARY_DIR}/default_arm_urdf.cpp @ONLY)

# contourd::rigid_body: the rigid-body maths (rpy, axis rotations, chain frames) the kinematics,
# the URDF reader and the simulator share. Header-only and Eigen-typed, hence not a public
# tracker header.
add_library(contourd_rigid_body INTERFACE)
add_library(contourd::rigid_body ALIAS contourd_rigid_body)
target_include_directories(contourd_rigid_body INTERFACE
  ${CMAKE_CURRENT_SOURCE_DIR}/src/arm_model/include ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(contourd_rigid_body INTERFACE contourd::rt Eigen3::Eigen)

add_library(contourd_arm_model
  src/arm_model/urdf.cpp
  ${CMAKE_CURRENT_BINARY_DIR}/default_arm_urdf.cpp
)
add_library(contourd::arm_model ALIAS contourd_arm_model)
target_include_directories(contourd_arm_model PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(contourd_arm_model PUBLIC contourd::rt
  PRIVATE contourd::rigid_body PkgConfig::URDFDOM PkgConfig::TINYXML)
contourd_target_defaults(contourd_arm_model)

# contourd::tracker: the algorithm. Pure library: no I/O, no threads, no clocks of its own.
add_library(contourd_tracker
  src/kinematics.cpp
  src/params.cpp
  src/tracker.cpp
  src/core.cpp
  src/motion.cpp
  src/force_monitor.cpp
  src/friction_estimator.cpp
  src/contour_recorder.cpp
  src/part_motion.cpp
  src/rate_estimator.cpp
  src/approach.cpp
  src/stepwise_trace.cpp
  src/continuous_trace.cpp
  src/replay_procedure.cpp
  src/touch_procedure.cpp
  src/contact_replay.cpp
  src/replay.cpp
  src/replay_path.cpp
  src/replay_dynamics.cpp
  src/speed_plan.cpp
  src/safety.cpp
)
add_library(contourd::tracker ALIAS contourd_tracker)
target_include_directories(contourd_tracker PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
# PUBLIC: kinematics.hpp declares the default arm, which every user of the tracker takes.
target_link_libraries(contourd_tracker PUBLIC contourd::arm_model contourd::rt PRIVATE contourd::rigid_body)
contourd_target_defaults(contourd_tracker)

# contourd::tracker_wording: words a tracker Transition as the sentence logs and clients show.
# Apart from the tracker, which only emits the value; the daemon, the simulator and the tests
# word it where the text is needed, off the real-time thread.
add_library(contourd_tracker_wording src/wording.cpp)
add_library(contourd::tracker_wording ALIAS contourd_tracker_wording)
target_link_libraries(contourd_tracker_wording PUBLIC contourd::tracker)
contourd_target_defaults(contourd_tracker_wording)

# contourd::fit: the outline geometry, touch fitting, locate planning, registration and
# comparison of outlines. Pure, off the real-time thread (it allocates); the daemon's locate and
# compare and the calibration build on it. Shares only the plane vocabulary with the tracker.
add_library(contourd_fit
  src/fit/outline.cpp
  src/fit/rigid_fit.cpp
  src/fit/locate_plan.cpp
  src/fit/register.cpp
  src/fit/compare.cpp
  src/fit/segment_grid.cpp
)
add_library(contourd::fit ALIAS contourd_fit)
target_include_directories(contourd_fit PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(contourd_fit PUBLIC contourd::rt PRIVATE Eigen3::Eigen)
contourd_target_defaults(contourd_fit)

# contourd::calib: identification of the cell's compliance and kinematic errors from loaded
# touches of a known artefact. Pure, off the real-time thread (it allocates); builds the arm
# models the daemon makes active.
add_library(contourd_calib
  src/calib/parameters.cpp
  src/calib/compliance_fit.cpp
  src/calib/kinematic_fit.cpp
  src/calib/plan.cpp
)
add_library(contourd::calib ALIAS contourd_calib)
target_include_directories(contourd_calib PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(contourd_calib PUBLIC contourd::tracker PRIVATE contourd::fit Eigen3::Eigen)
# The touch plan words what it leaves out.
target_link_libraries(contourd_calib PRIVATE fmt::fmt)
contourd_target_defaults(contourd_calib)
