# contourd::part: part outline files, polygon geometry and contour scoring (no ODE).
add_library(contourd_part
  src/part.cpp
  src/contour_csv.cpp
)
add_library(contourd::part ALIAS contourd_part)
# Headers: contourd/part/. The outline and contour types are the tracker's (tracker/types.hpp).
target_include_directories(contourd_part PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(contourd_part
  PUBLIC contourd::tracker contourd::rt
  PRIVATE nlohmann_json::nlohmann_json)
contourd_target_defaults(contourd_part)

# contourd::sim: the ODE cell and its lock-step backend. Headers: contourd/sim/.
add_library(contourd_sim
  src/sim.cpp
  src/mesh.cpp
  src/trace_run.cpp
  src/cell.cpp
  src/budget.cpp
)
add_library(contourd::sim ALIAS contourd_sim)
target_include_directories(contourd_sim PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(contourd_sim
  PUBLIC contourd::part contourd::tracker contourd::drivers
  PRIVATE contourd::tracker_wording PkgConfig::ODE contourd::rigid_body nlohmann_json::nlohmann_json)
contourd_target_defaults(contourd_sim)

# contourd::emulators: Dynamixel and FT 300 emulators on pseudo-terminals and the CAN bus
# emulator, backed by the cell. Headers: contourd/emulators/.
add_library(contourd_emulators
  src/emulate_cell.cpp
  src/pty_line.cpp
  src/fault_switches.cpp
  src/emulate_dynamixel.cpp
  src/emulate_ft300.cpp
  src/emulate_canopen.cpp
  src/emulate_cia402.cpp
  src/emulate_can_bus.cpp
  src/emulate_can_clocked.cpp
)
add_library(contourd::emulators ALIAS contourd_emulators)
target_link_libraries(contourd_emulators
  PUBLIC contourd::sim contourd::drivers
  PRIVATE contourd::textparse)
contourd_target_defaults(contourd_emulators)

# contour-sim: score a contour export against the true outline; bench the cell; emulate devices.
add_executable(contour-sim tools/contour_sim.cpp tools/emulate_main.cpp)
target_link_libraries(contour-sim PRIVATE contourd::sim contourd::emulators contourd::textparse)
target_compile_definitions(contour-sim PRIVATE CONTOURD_PARTS_DIR="${CMAKE_CURRENT_SOURCE_DIR}/parts")
contourd_target_defaults(contour-sim)
install(TARGETS contour-sim RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
# The sample parts: contourd --sim without --object loads <bindir>/../share/contourd/parts/
# square-60.json (default_part_path() in daemon/src/backend.cpp).
install(FILES parts/square-60.json parts/l-bracket.json parts/disc-40.json parts/README.md
        DESTINATION ${CMAKE_INSTALL_DATADIR}/contourd/parts)
# The shipped cell files (--cell; format and sources of the values: README.md "Cell files").
install(FILES cells/nominal.json cells/typical.json cells/worn.json
        DESTINATION ${CMAKE_INSTALL_DATADIR}/contourd/cells)
