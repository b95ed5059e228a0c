# contourd::rt: header-only real-time primitives (SPSC ring, seqlock mailbox, triple buffer,
# cycle-time histogram) and the joint vocabulary. Standard library only, so every other
# target can link it.
add_library(contourd_rt INTERFACE)
add_library(contourd::rt ALIAS contourd_rt)
target_include_directories(contourd_rt INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/include)
