# contourd::fit on synthetic outlines with known answers.
contourd_add_test(fit_test
  SOURCES
    test_outline.cpp
    test_register_compare.cpp
    test_rigid_fit.cpp
    test_locate_plan.cpp
  LIBS contourd::fit)
