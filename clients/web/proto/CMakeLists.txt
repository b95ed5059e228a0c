# The foxglove.* schemas contour-web's Foxglove channels use, as C++ (include
# "foxglove/schemas.pb.h"). protoc runs with -I here, so the file is foxglove/schemas.proto in
# the descriptors Foxglove receives.
add_library(contour_web_foxglove_proto STATIC ${CMAKE_CURRENT_SOURCE_DIR}/foxglove/schemas.proto)
protobuf_generate(TARGET contour_web_foxglove_proto LANGUAGE cpp
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
  PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR}/gen)
target_include_directories(contour_web_foxglove_proto PUBLIC ${CMAKE_CURRENT_BINARY_DIR}/gen)
target_link_libraries(contour_web_foxglove_proto PUBLIC protobuf::libprotobuf)
# Generated code: no -Werror here (protoc's output is not ours to fix).
