#include "contourd/daemon/stall_backend.hpp"

#include <chrono>
#include <cstdio>
#include <thread>

namespace contourd::daemon {
namespace {

class StallingBackend final : public drivers::Backend {
 public:
  StallingBackend(std::unique_ptr<drivers::Backend> inner, StallPlan plan)
      : inner_(std::move(inner)), plan_(plan) {}

  drivers::Arm& arm() noexcept override { return inner_->arm(); }
  drivers::ForceSensor& force_sensor() noexcept override { return inner_->force_sensor(); }
  const drivers::Clock& clock() const noexcept override { return inner_->clock(); }
  std::string name() const override { return inner_->name(); }
  bool lockstep() const noexcept override { return inner_->lockstep(); }
  void prepare_thread() override { inner_->prepare_thread(); }

  void advance(double dt_s) noexcept override {
    const auto now = std::chrono::steady_clock::now();
    if (!started_) {
      started_ = true;
      first_ = now;
    }
    if (!stalled_ && now - first_ >= std::chrono::duration<double>(plan_.after_s)) {
      stalled_ = true;
      std::this_thread::sleep_for(std::chrono::duration<double>(plan_.for_s));  // the stall
    }
    inner_->advance(dt_s);
  }

 private:
  std::unique_ptr<drivers::Backend> inner_;
  StallPlan plan_;
  std::chrono::steady_clock::time_point first_;
  bool started_ = false;
  bool stalled_ = false;
};

}  // namespace

std::optional<StallPlan> parse_stall_plan(const std::string& text) {
  StallPlan p;
  char tail = 0;
  if (std::sscanf(text.c_str(), "%lf:%lf%c", &p.after_s, &p.for_s, &tail) != 2 || !(p.for_s > 0.0))
    return std::nullopt;
  return p;
}

std::unique_ptr<drivers::Backend> make_stalling_backend(std::unique_ptr<drivers::Backend> inner,
                                                        StallPlan plan) {
  return std::make_unique<StallingBackend>(std::move(inner), plan);
}

}  // namespace contourd::daemon
