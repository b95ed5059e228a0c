# contourd::proto: the client API schema (contour/v1/*.proto), generated C++ and Python.
# No APPEND_PATH: protoc runs with -I proto/, so outputs keep the contour/v1/ path.
# C++: headers land in ${CMAKE_CURRENT_BINARY_DIR}/gen (include "contour/v1/api.pb.h").
# Python: modules land in ${CMAKE_BINARY_DIR}/python (import contour.v1.api_pb2); the target
# contourd_proto_python builds them (it is part of ALL).
set(CONTOURD_PROTO_FILES ${CMAKE_CURRENT_SOURCE_DIR}/contour/v1/api.proto)
set(CONTOURD_PROTO_CPP_DIR ${CMAKE_CURRENT_BINARY_DIR}/gen)
set(CONTOURD_PROTO_PYTHON_DIR ${CMAKE_BINARY_DIR}/python CACHE INTERNAL "generated Python modules")
file(MAKE_DIRECTORY ${CONTOURD_PROTO_CPP_DIR} ${CONTOURD_PROTO_PYTHON_DIR})

add_library(contourd_proto ${CONTOURD_PROTO_FILES})
add_library(contourd::proto ALIAS contourd_proto)
protobuf_generate(TARGET contourd_proto LANGUAGE cpp
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
  PROTOC_OUT_DIR ${CONTOURD_PROTO_CPP_DIR})
target_include_directories(contourd_proto PUBLIC ${CONTOURD_PROTO_CPP_DIR})
target_link_libraries(contourd_proto PUBLIC protobuf::libprotobuf)
set_target_properties(contourd_proto PROPERTIES POSITION_INDEPENDENT_CODE ON)
# Generated code: no -Werror here (protoc's output is not ours to fix).

protobuf_generate(LANGUAGE python OUT_VAR CONTOURD_PROTO_PY
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
  PROTOC_OUT_DIR ${CONTOURD_PROTO_PYTHON_DIR}
  PROTOS ${CONTOURD_PROTO_FILES})
# Regular packages (not namespace packages) so `import contour.v1.api_pb2` is unambiguous.
set(CONTOURD_PROTO_PY_INIT ${CONTOURD_PROTO_PYTHON_DIR}/contour/__init__.py
                           ${CONTOURD_PROTO_PYTHON_DIR}/contour/v1/__init__.py)
add_custom_command(OUTPUT ${CONTOURD_PROTO_PY_INIT}
  COMMAND ${CMAKE_COMMAND} -E make_directory ${CONTOURD_PROTO_PYTHON_DIR}/contour/v1
  COMMAND ${CMAKE_COMMAND} -E touch ${CONTOURD_PROTO_PY_INIT}
  COMMENT "Python package files for contour.v1")
add_custom_target(contourd_proto_python ALL DEPENDS ${CONTOURD_PROTO_PY} ${CONTOURD_PROTO_PY_INIT})

# contourd::wire: the varint32 length-delimited framing every C++ peer of the API uses.
add_library(contourd_wire STATIC contour/v1/framing.cpp)
add_library(contourd::wire ALIAS contourd_wire)
target_include_directories(contourd_wire PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(contourd_wire PUBLIC protobuf::libprotobuf)
contourd_target_defaults(contourd_wire)
