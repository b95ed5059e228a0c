# Tests of rt/: the real-time primitives, alone and across threads.
contourd_add_test(rt_primitives_test
  SOURCES test_spsc_ring.cpp test_latest_value.cpp test_cycle_histogram.cpp
  LIBS contourd::rt Threads::Threads
  LABELS rt)
