# contourd::textparse: header-only parsing of numbers given as text (command-line values, fault
# switches). Standard library only, so every folder may use it: it sits below all of DESIGN.md's
# table (clients, which may depend on proto only, and sim alike).
add_library(contourd_textparse INTERFACE)
add_library(contourd::textparse ALIAS contourd_textparse)
target_include_directories(contourd_textparse INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/include)
