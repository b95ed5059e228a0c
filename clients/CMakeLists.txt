# clients/: exports (contourd::export), contourctl and the Python client package.

# contourd::export: CSV, JSON, SVG and DXF writers and a DXF outline reader, on a neutral
# contour struct (no protobuf, no sockets).
add_library(contourd_export
  src/export_text.cpp
  src/export_dxf.cpp
)
add_library(contourd::export ALIAS contourd_export)
target_include_directories(contourd_export PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(contourd_export PRIVATE nlohmann_json::nlohmann_json PkgConfig::DXFLIB)
contourd_target_defaults(contourd_export)

# contourd::client: a blocking C++ client of the API (Asio in client.cpp only) and the
# conversions from API messages to the exports' types.
add_library(contourd_client
  src/client.cpp
  src/convert.cpp
)
add_library(contourd::client ALIAS contourd_client)
target_include_directories(contourd_client PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(contourd_client
  PUBLIC contourd::proto contourd::export
  PRIVATE contourd::wire Boost::headers Threads::Threads OpenSSL::SSL)
contourd_target_defaults(contourd_client)

# contourctl: the command-line client (build/bin/contourctl).
add_executable(contourctl src/contourctl.cpp
  src/compare_report.cpp
)
target_link_libraries(contourctl
  PRIVATE contourd::client contourd::textparse nlohmann_json::nlohmann_json fmt::fmt)
contourd_target_defaults(contourctl)
install(TARGETS contourctl RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})

# The Python client package, copied next to the generated contour/v1/api_pb2.py so that
# PYTHONPATH=<build>/python is all a script needs (run with /usr/bin/python3).
set(CONTOURD_CLIENT_PY_FILES __init__.py _proto.py client.py errors.py export.py)
set(CONTOURD_CLIENT_PY_OUT)
foreach(f ${CONTOURD_CLIENT_PY_FILES})
  set(src ${CMAKE_CURRENT_SOURCE_DIR}/python/contourd_client/${f})
  set(dst ${CONTOURD_PROTO_PYTHON_DIR}/contourd_client/${f})
  add_custom_command(OUTPUT ${dst}
    COMMAND ${CMAKE_COMMAND} -E copy_if_different ${src} ${dst}
    DEPENDS ${src}
    COMMENT "Python client: ${f}")
  list(APPEND CONTOURD_CLIENT_PY_OUT ${dst})
endforeach()
add_custom_target(contourd_client_python ALL DEPENDS ${CONTOURD_CLIENT_PY_OUT})
add_dependencies(contourd_client_python contourd_proto_python)

# Installed beside the generated contour/ package, into Debian's path for python3 modules
# (relative to the prefix: /usr/lib/python3/dist-packages for --prefix /usr).
set(CONTOURD_INSTALL_PYTHONDIR lib/python3/dist-packages CACHE STRING
    "Where the Python client and contour.v1 modules are installed, relative to the prefix")
install(DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}/python/contourd_client
        DESTINATION ${CONTOURD_INSTALL_PYTHONDIR} FILES_MATCHING PATTERN "*.py")
install(DIRECTORY ${CONTOURD_PROTO_PYTHON_DIR}/contour
        DESTINATION ${CONTOURD_INSTALL_PYTHONDIR} FILES_MATCHING PATTERN "*.py")
install(FILES ${CMAKE_CURRENT_SOURCE_DIR}/python/examples/trace_and_plot.py
        DESTINATION ${CMAKE_INSTALL_DOCDIR}/examples)

# contour-web: the web view (clients/web/).
add_subdirectory(web)
