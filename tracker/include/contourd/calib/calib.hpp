#pragma once
/// @file
/// The calibration fits in one include: readings, compliance and kinematic identification.

#include "contourd/calib/compliance_fit.hpp"
#include "contourd/calib/kinematic_fit.hpp"
#include "contourd/calib/readings.hpp"
