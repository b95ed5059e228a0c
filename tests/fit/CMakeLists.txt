# contourd::fit on synthetic outlines with known answers.
contourd_add_test(fit_test SOURCES test_outline.cpp LIBS contourd::fit)
