# contourd::tracker: the algorithm. Pure library: no I/O, no threads, no clocks of its own.
# The default arm's URDF is compiled in, so the library reads no files.
file(READ ${CMAKE_CURRENT_SOURCE_DIR}/models/arm5.urdf CONTOURD_DEFAULT_URDF)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS models/arm5.urdf)
configure_file(src/default_arm_urdf.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/default_arm_urdf.cpp @ONLY)

add_library(contourd_tracker
  src/kinematics.cpp
  src/urdf.cpp
  src/params.cpp
  src/tracker.cpp
  src/replay.cpp
  ${CMAKE_CURRENT_BINARY_DIR}/default_arm_urdf.cpp
)
add_library(contourd::tracker ALIAS contourd_tracker)
target_include_directories(contourd_tracker PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(contourd_tracker PUBLIC contourd::rt)
target_link_libraries(contourd_tracker PRIVATE Eigen3::Eigen PkgConfig::URDFDOM PkgConfig::TINYXML)
contourd_target_defaults(contourd_tracker)
