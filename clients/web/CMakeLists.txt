# contour-web: the web view of contourd (build/bin/contour-web), a client of the daemon's API
# serving a page, its WebSocket and the Foxglove WebSocket protocol with Boost.Beast.

# The page's files, compiled in: a byte array per file of page/, made again when one changes
# (CONFIGURE_DEPENDS: an added or removed file re-runs the glob).
file(GLOB CONTOUR_WEB_PAGE_FILES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/page/*)
list(SORT CONTOUR_WEB_PAGE_FILES)
set(CONTOUR_WEB_ASSETS_CPP ${CMAKE_CURRENT_BINARY_DIR}/gen/assets.cpp)
add_custom_command(OUTPUT ${CONTOUR_WEB_ASSETS_CPP}
  COMMAND ${CMAKE_COMMAND} "-DOUTPUT=${CONTOUR_WEB_ASSETS_CPP}"
          "-DFILES=${CONTOUR_WEB_PAGE_FILES}" -P ${CMAKE_CURRENT_SOURCE_DIR}/embed.cmake
  DEPENDS ${CONTOUR_WEB_PAGE_FILES} ${CMAKE_CURRENT_SOURCE_DIR}/embed.cmake
  COMMENT "contour-web: compiling in the page's files"
  VERBATIM)

# The foxglove.* schemas of the Foxglove channels (contour_web_foxglove_proto).
add_subdirectory(proto)

add_executable(contour-web
  src/main.cpp
  src/daemon_link.cpp
  src/server.cpp
  ${CONTOUR_WEB_ASSETS_CPP}
)
target_include_directories(contour-web PRIVATE src)
target_link_libraries(contour-web PRIVATE
  contourd::client contourd::export contourd::version contour_web_foxglove_proto
  Boost::headers nlohmann_json::nlohmann_json OpenSSL::SSL OpenSSL::Crypto Threads::Threads)
set_target_properties(contour-web PROPERTIES UNITY_BUILD OFF)
contourd_target_defaults(contour-web)
install(TARGETS contour-web RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
