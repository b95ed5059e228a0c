# contourd::fit on synthetic outlines with known answers.
contourd_add_test(fit_test
  SOURCES
    test_outline.cpp
    test_register_compare.cpp
  LIBS contourd::fit)
