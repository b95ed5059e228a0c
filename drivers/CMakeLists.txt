# contourd::drivers: device interfaces, transports, device protocols (codec + driver).
add_library(contourd_drivers
  src/device.cpp
  src/dynamixel/protocol.cpp
  src/ft300/modbus_rtu.cpp
  src/ft300/stream.cpp
  src/can/frame.cpp
  src/canopen/canopen.cpp
  src/canopen/sdo.cpp
  src/canopen/cia402.cpp
  src/can/error_frame.cpp
  src/ati/netft_can.cpp
  src/transport_error.cpp
  src/serial/serial_port.cpp
  src/can/can_channel.cpp
  src/dynamixel/arm_driver.cpp
  src/ft300/force_driver.cpp
  src/canopen/master.cpp
  src/canopen/arm_config.cpp
  src/canopen/arm_driver.cpp
  src/ati/force_driver.cpp
)
add_library(contourd::drivers ALIAS contourd_drivers)
target_include_directories(contourd_drivers PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(contourd_drivers PUBLIC contourd::rt Boost::headers Threads::Threads)
contourd_target_defaults(contourd_drivers)
