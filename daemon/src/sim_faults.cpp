#include "contourd/daemon/sim_faults.hpp"

#include <fcntl.h>
#include <spdlog/spdlog.h>
#include <sys/stat.h>
#include <unistd.h>

#include <boost/asio/io_context.hpp>
#include <boost/asio/posix/stream_descriptor.hpp>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <sstream>
#include <vector>

#ifdef CONTOURD_HAVE_SIM
#include "contourd/sim/sim.hpp"
#endif

namespace contourd::daemon {

namespace {

std::optional<double> number(const std::string& s) {
  char* end = nullptr;
  const double v = std::strtod(s.c_str(), &end);
  if (s.empty() || end != s.c_str() + s.size() || !std::isfinite(v)) return std::nullopt;
  return v;
}

std::optional<bool> on_off(const std::string& s) {
  if (s == "on" || s == "1") return true;
  if (s == "off" || s == "0") return false;
  return std::nullopt;
}

}  // namespace

std::optional<SimFault> parse_sim_fault(std::string_view line, std::string& why) {
  std::istringstream in{std::string(line)};
  std::vector<std::string> w;
  for (std::string t; in >> t;) w.push_back(t);
  SimFault f;
  if (w.empty()) {
    why = "empty line";
    return std::nullopt;
  }
  using K = SimFault::Kind;
  const std::string& name = w[0];
  if (name == "clear" && w.size() == 1) {
    f.kind = K::kClear;
    return f;
  }
  const std::pair<const char*, K> switches[] = {{"force-dropout", K::kForceDropout},
                                                {"force-freeze", K::kForceFreeze},
                                                {"force-link-lost", K::kForceLinkLost},
                                                {"arm-link-lost", K::kArmLinkLost}};
  for (const auto& [n, k] : switches) {
    if (name != n) continue;
    const auto v = w.size() == 2 ? on_off(w[1]) : std::nullopt;
    if (!v) {
      why = name + ": give on or off (e.g. '" + name + " on')";
      return std::nullopt;
    }
    f.kind = k;
    f.on = *v;
    return f;
  }
  if (name == "joint-jam") {
    // A plain double: GCC 12 at -O1 (the tsan preset) warns that an optional's value here may
    // be used uninitialised, a false positive that -Werror makes fatal.
    const double j = w.size() == 3 ? number(w[1]).value_or(-1.0) : -1.0;
    const auto v = w.size() == 3 ? on_off(w[2]) : std::nullopt;
    if (j < 0.0 || std::floor(j) != j || !v) {
      why = "joint-jam: give a joint index (0 = base) and on or off (e.g. 'joint-jam 0 on')";
      return std::nullopt;
    }
    f.kind = K::kJointJam;
    f.joint = static_cast<std::size_t>(j);
    f.on = *v;
    return f;
  }
  if (name == "force-spike") {
    std::optional<double> v[4];
    bool ok = w.size() == 5;
    for (std::size_t i = 0; ok && i < 4; ++i) ok = (v[i] = number(w[i + 1])).has_value();
    if (!ok || *v[3] <= 0.0) {
      why =
          "force-spike: give FX_N FY_N FZ_N DURATION_S with DURATION_S > 0 (e.g. 'force-spike "
          "40 0 0 0.5')";
      return std::nullopt;
    }
    f.kind = K::kForceSpike;
    f.f_n = {*v[0], *v[1], *v[2]};
    f.duration_s = *v[3];
    return f;
  }
  why = "unknown sim fault '" + name +
        "' (known: force-dropout, force-freeze, force-link-lost, arm-link-lost, joint-jam, "
        "force-spike, clear)";
  return std::nullopt;
}

#ifdef CONTOURD_HAVE_SIM
namespace {

class Fifo final : public SimFaultFifo {
 public:
  Fifo(boost::asio::io_context& io, sim::SimBackend& sim, int fd, std::string path,
       std::function<double()> tracker_time_s)
      : sim_(sim), fd_(io, fd), path_(std::move(path)), tracker_time_s_(std::move(tracker_time_s)) {
    read();
  }
  ~Fifo() override {
    boost::system::error_code ec;
    fd_.close(ec);
  }

 private:
  void read() {
    fd_.async_read_some(
        boost::asio::buffer(chunk_), [this](boost::system::error_code ec, std::size_t n) {
          if (ec) {
            if (ec != boost::asio::error::operation_aborted)
              spdlog::warn("debug: sim faults {}: {}", path_, ec.message());
            return;
          }
          pending_.append(chunk_.data(), n);
          for (auto nl = pending_.find('\n'); nl != std::string::npos; nl = pending_.find('\n')) {
            apply(pending_.substr(0, nl));
            pending_.erase(0, nl + 1);
          }
          read();
        });
  }

  void apply(const std::string& line) {
    std::string why;
    const auto f = parse_sim_fault(line, why);
    if (!f) {
      spdlog::warn("debug: sim fault '{}' ignored: {}", line, why);
      return;
    }
    using K = SimFault::Kind;
    switch (f->kind) {
      case K::kForceDropout:
        sim_.set_force_dropout(f->on);
        break;
      case K::kForceFreeze:
        sim_.set_force_freeze(f->on);
        break;
      case K::kForceLinkLost:
        sim_.set_force_link_lost(f->on);
        break;
      case K::kArmLinkLost:
        sim_.set_arm_link_lost(f->on);
        break;
      case K::kJointJam:
        if (f->joint >= sim_.arm().joint_count()) {
          spdlog::warn("debug: sim fault '{}' ignored: the arm has {} joints", line,
                       sim_.arm().joint_count());
          return;
        }
        sim_.set_joint_jam(f->joint, f->on);
        break;
      case K::kForceSpike:
        sim_.inject_force_spike({f->f_n[0], f->f_n[1], f->f_n[2]}, f->duration_s);
        break;
      case K::kClear:
        sim_.set_force_dropout(false);
        sim_.set_force_freeze(false);
        sim_.set_force_link_lost(false);
        sim_.set_arm_link_lost(false);
        for (std::size_t j = 0; j < sim_.arm().joint_count(); ++j) sim_.set_joint_jam(j, false);
        break;
    }
    spdlog::warn("debug: sim fault '{}' applied at tracker time {:.4f} s", line, tracker_time_s_());
  }

  sim::SimBackend& sim_;
  boost::asio::posix::stream_descriptor fd_;
  std::string path_;
  std::function<double()> tracker_time_s_;
  std::array<char, 512> chunk_{};
  std::string pending_;
};

}  // namespace

std::unique_ptr<SimFaultFifo> start_debug_sim_faults(boost::asio::io_context& io,
                                                     drivers::Backend& backend,
                                                     std::function<double()> tracker_time_s) {
  const char* path = std::getenv("CONTOURD_DEBUG_SIM_FAULTS");
  if (path == nullptr || *path == '\0') return nullptr;
  auto* sim = dynamic_cast<sim::SimBackend*>(&backend);
  if (sim == nullptr) {
    spdlog::warn("debug: CONTOURD_DEBUG_SIM_FAULTS needs the simulated cell (--sim); ignored");
    return nullptr;
  }
  struct stat st {};
  if (::stat(path, &st) != 0 || !S_ISFIFO(st.st_mode)) {
    spdlog::warn("debug: CONTOURD_DEBUG_SIM_FAULTS={} is not a FIFO (make it with mkfifo); ignored",
                 path);
    return nullptr;
  }
  // Read and write: the FIFO never reads end-of-file when a writer closes it.
  const int fd = ::open(path, O_RDWR | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) {
    spdlog::warn("debug: cannot open CONTOURD_DEBUG_SIM_FAULTS={}: {}; ignored", path,
                 std::strerror(errno));
    return nullptr;
  }
  spdlog::warn("debug: simulator faults are read from {}", path);
  return std::make_unique<Fifo>(io, *sim, fd, path, std::move(tracker_time_s));
}
#else
std::unique_ptr<SimFaultFifo> start_debug_sim_faults(boost::asio::io_context&, drivers::Backend&,
                                                     std::function<double()>) {
  return nullptr;
}
#endif

}  // namespace contourd::daemon
