#include "contourd/daemon/notify.hpp"

#include <spdlog/spdlog.h>
#include <systemd/sd-daemon.h>

#include <cstdint>
#include <cstdlib>

namespace contourd::daemon {

Notifier::Notifier() {
  const char* s = std::getenv("NOTIFY_SOCKET");
  enabled_ = s != nullptr && *s != '\0';
  std::uint64_t usec = 0;
  if (sd_watchdog_enabled(0, &usec) > 0) watchdog_ = std::chrono::microseconds(usec);
}

void Notifier::send(const std::string& text) {
  if (!enabled_) return;
  const int r = sd_notify(0, text.c_str());
  if (r < 0) spdlog::warn("sd_notify failed: {}", r);
}

void Notifier::ready(const std::string& status) { send("READY=1\nSTATUS=" + status); }
void Notifier::status(const std::string& status) { send("STATUS=" + status); }
void Notifier::watchdog() { send("WATCHDOG=1"); }
void Notifier::stopping(const std::string& status) { send("STOPPING=1\nSTATUS=" + status); }

}  // namespace contourd::daemon
