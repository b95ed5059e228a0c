#include "contourd/daemon/sim_part.hpp"

#ifdef CONTOURD_HAVE_SIM
#include <fmt/format.h>

#include <stdexcept>

#include "contourd/daemon/api_convert.hpp"
#include "contourd/part/part.hpp"
#include "contourd/sim/sim.hpp"
#endif

namespace contourd::daemon {

#ifdef CONTOURD_HAVE_SIM
namespace {

class SimulatedPart final : public SimPart {
 public:
  explicit SimulatedPart(sim::SimBackend& sim) : sim_(sim) {}

  Placed place(std::string_view part_json, std::string_view source) override {
    const sim::Part part = sim::parse_part(part_json, source);
    // The part's name is stored with every contour traced on it.
    if (auto bad = check_name(part.name, "the part file's \"name\""))
      throw std::invalid_argument(fmt::format("{}: {}", source, bad->message));
    sim_.place_part(part);
    return {part.name, part.local_outline_m.size(), part.height_m, part.warnings};
  }
  void move(double dx_m, double dy_m, double dtheta_rad) noexcept override {
    sim_.move_part_about_origin(dx_m, dy_m, dtheta_rad);
  }
  void remove() noexcept override { sim_.set_part_present(false); }

 private:
  sim::SimBackend& sim_;
};

}  // namespace

std::unique_ptr<SimPart> make_sim_part(drivers::Backend& backend) {
  auto* sim = dynamic_cast<sim::SimBackend*>(&backend);
  if (sim == nullptr) return nullptr;
  return std::make_unique<SimulatedPart>(*sim);
}
#else
std::unique_ptr<SimPart> make_sim_part(drivers::Backend&) { return nullptr; }
#endif

}  // namespace contourd::daemon
