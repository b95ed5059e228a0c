#pragma once
/// @file
/// A test hook: CONTOURD_DEBUG_SIM_FAULTS=FIFO (contourd --sim only). Each line written to the
/// FIFO switches one of the simulator's fault hooks (contourd/sim/sim.hpp), which take effect at
/// the tracker thread's next advance(), so a test can make the force sensor fall silent, a motor
/// stall or a force spike arrive in a running daemon at the moment it chooses. The daemon learns
/// nothing from the simulator here: it only hands it what the test wrote.
///
/// Lines: `force-dropout on|off`, `force-freeze on|off`, `force-link-lost on|off`,
/// `arm-link-lost on|off`, `joint-jam INDEX on|off`, `force-spike FX_N FY_N FZ_N DURATION_S`,
/// `clear` (every switch off). A bad line is logged with its reason and ignored.

#include <array>
#include <cstddef>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <string_view>

#include "contourd/drivers/device.hpp"

namespace boost::asio {
class io_context;
}

namespace contourd::daemon {

struct SimFault {
  enum class Kind {
    kForceDropout,
    kForceFreeze,
    kForceLinkLost,
    kArmLinkLost,
    kJointJam,
    kForceSpike,
    kClear
  };
  Kind kind = Kind::kClear;
  bool on = false;
  std::size_t joint = 0;        ///< kJointJam
  std::array<double, 3> f_n{};  ///< kForceSpike, table frame
  double duration_s = 0.0;      ///< kForceSpike
};

/// One line of the hook's language; nullopt with `why` set when it is not one.
std::optional<SimFault> parse_sim_fault(std::string_view line, std::string& why);

/// Reads the FIFO on `io` while it lives.
class SimFaultFifo {
 public:
  virtual ~SimFaultFifo() = default;
};

/// Opens the FIFO named by CONTOURD_DEBUG_SIM_FAULTS and applies its lines to `backend` (the
/// simulator as built, before any wrapper hides its type); nullptr when the variable is unset,
/// the backend is not the simulator or the path is not a FIFO (the last two logged). Each line
/// applied is logged with `tracker_time_s()` (the tracker's clock then: the fault takes effect
/// at its next cycle), so a test can time the daemon's answer on the tracker's clock.
std::unique_ptr<SimFaultFifo> start_debug_sim_faults(boost::asio::io_context& io,
                                                     drivers::Backend& backend,
                                                     std::function<double()> tracker_time_s);

}  // namespace contourd::daemon
