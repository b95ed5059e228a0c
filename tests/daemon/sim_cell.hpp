#pragma once
// The lock-step simulated cell as contourd --sim runs it, for the tests that drive the daemon's
// tracker thread in-process: the ODE backend with a sample part, its devices active, and the
// thread options of lock-step at full speed.

#include <gtest/gtest.h>

#include <memory>
#include <string>

#include "contourd/daemon/tracker_thread.hpp"
#include "contourd/sim/sim.hpp"
#include "contourd/tracker/kinematics.hpp"

namespace contourd::test {

/// The simulated cell with `part_file` (a name in sim/parts) on the table, arm and force table
/// configured and active (a failure to do either fails the test).
inline std::unique_ptr<sim::SimBackend> active_sim_cell(const std::string& part_file) {
  sim::SimOptions o;
  o.part = sim::load_part(std::string(CONTOURD_PARTS_DIR) + "/" + part_file);
  o.arm = tracker::default_arm();
  auto backend = sim::make_sim_backend(o);
  for (drivers::Device* d : {static_cast<drivers::Device*>(&backend->arm()),
                             static_cast<drivers::Device*>(&backend->force_sensor())}) {
    EXPECT_FALSE(d->configure());
    EXPECT_FALSE(d->activate());
  }
  return backend;
}

/// Tracker thread options of the lock-step cell as fast as possible, without real-time priority.
inline daemon::TrackerThread::Options lockstep_options() {
  daemon::TrackerThread::Options opt;
  opt.realtime = false;
  opt.sim_speed = 0.0;
  return opt;
}

}  // namespace contourd::test
