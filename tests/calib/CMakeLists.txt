# contourd::calib on synthetic readings from a perturbed "true" arm with known answers.
contourd_add_test(calib_test
  SOURCES
    test_parameters.cpp
    test_zero_offset.cpp
    test_fits.cpp
    test_plan.cpp
  LIBS contourd::calib contourd::tracker contourd::fit)
