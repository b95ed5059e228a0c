#include "contourd/drivers/canopen/master.hpp"

#include <pthread.h>
#include <sched.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <boost/asio/io_context.hpp>
#include <boost/asio/post.hpp>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <future>
#include <limits>
#include <mutex>
#include <stdexcept>
#include <thread>

#include "contourd/drivers/bytes.hpp"
#include "contourd/drivers/canopen/sdo.hpp"
#include "contourd/drivers/io_executor.hpp"
#include "contourd/drivers/timer.hpp"
#include "contourd/drivers/transport_error.hpp"
#include "hex_text.hpp"

namespace contourd::drivers::canopen {

namespace asio = boost::asio;
using Duration = Clock::Duration;

namespace {

constexpr Duration::rep kNever = std::numeric_limits<Duration::rep>::min();

std::string object_name(std::uint16_t index, std::uint8_t sub) {
  char buf[24];
  std::snprintf(buf, sizeof buf, "0x%04X:%02X", index, sub);
  return buf;
}

constexpr std::size_t kStatsWindow = 2000;
constexpr std::size_t kUploadBuffer = 1024;

}  // namespace

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const double pos = std::clamp(p, 0.0, 1.0) * static_cast<double>(v.size() - 1);
  const auto i = static_cast<std::size_t>(pos);
  const double frac = pos - static_cast<double>(i);
  if (i + 1 >= v.size()) return v.back();
  return v[i] * (1.0 - frac) + v[i + 1] * frac;
}

std::uint32_t SdoResult::u32() const noexcept {
  std::uint32_t v = 0;
  for (std::size_t i = 0; i < std::min<std::size_t>(data.size(), 4); ++i) {
    v |= static_cast<std::uint32_t>(data[i]) << (8 * i);
  }
  // Sign-extend short values so that i32() of an I8/I16 is right.
  if (data.size() == 1 && (v & 0x80)) v |= 0xFFFFFF00U;
  if (data.size() == 2 && (v & 0x8000)) v |= 0xFFFF0000U;
  return v;
}

// ------------------------------------------------------------------------------------------

struct Master::Impl {
  Impl(MasterConfig c, ChannelFactory f)
      : cfg(std::move(c)),
        clock(cfg.clock ? cfg.clock : &SteadyClock::instance()),
        open(std::move(f)) {
    for (auto& t : last_heartbeat) t = kNever;
    for (auto& s : states) s = static_cast<std::uint8_t>(NmtState::kBootUp);
  }

  struct SdoSlot {
    SdoSlot(asio::io_context& io, const Clock& clock) : timer(io, clock) {}
    SdoClientTransfer transfer;
    std::array<std::uint8_t, kUploadBuffer> buffer{};
    std::vector<std::uint8_t> download;
    Timer timer;
    std::shared_ptr<std::promise<SdoResult>> done;
    bool active = false;
    bool upload = false;
  };

  MasterConfig cfg;
  const Clock* clock;
  ChannelFactory open;
  IoExecutor io;
  std::unique_ptr<can::CanChannel> ch;
  MasterListener* listener = nullptr;
  std::atomic<bool> running{false};
  std::string name;

  // Per node (index = node ID).
  std::array<std::atomic<std::uint32_t>, 128> boot_counts{};
  std::array<std::atomic<std::uint8_t>, 128> states{};
  std::array<std::atomic<Duration::rep>, 128> last_heartbeat{};  // clock time; kNever
  std::array<Duration, 128> watch_timeout{};                     // I/O thread
  std::array<bool, 128> lost{};                                  // I/O thread
  std::array<std::unique_ptr<SdoSlot>, 128> sdo{};               // I/O thread
  std::mutex sdo_mutex;   // one SDO transfer at a time (caller side)
  std::mutex boot_mutex;  // with boot_cv: wait_boot_up() wakes on a boot-up or its timer
  std::condition_variable boot_cv;

  // Timers (I/O thread).
  std::unique_ptr<Timer> sync_timer, hb_timer, check_timer;
  bool sync_on = false, hb_on = false;
  Duration sync_deadline{}, hb_deadline{}, last_sync_sent{};
  bool have_last_sync = false;
  std::uint64_t sync_generation = 0, hb_generation = 0;

  // Stats.
  mutable std::mutex stats_mutex;
  std::vector<double> periods, lateness;  // ring buffers
  std::size_t ring_pos = 0;
  std::atomic<std::uint64_t> syncs{0}, overruns{0}, sync_refused{0}, refused{0}, error_frames{0};
  std::atomic<std::uint64_t> transfers{0}, retries{0};

  void log(int level, const std::string& line) const {
    if (cfg.log) cfg.log(level, "canopen " + name + ": " + line);
  }

  // ---- sending (I/O thread) ----
  void send(const can::Frame& f) {
    if (!ch || !ch->is_open()) return;
    const auto ec = ch->try_write(f);
    if (!ec) return;
    if (ec == std::errc::operation_would_block) {
      ch->async_write(f, [](std::error_code) {});
      return;
    }
    refused.fetch_add(1, std::memory_order_relaxed);
  }

  // ---- receiving (I/O thread) ----
  void read_next() {
    if (!ch) return;
    ch->async_read([this](std::error_code ec, const can::TimedFrame& tf) {
      if (ec) {
        if (ec == std::errc::operation_canceled || !running) return;
        log(kLogError, "link lost: " + ec.message());
        if (listener) listener->on_link_lost(ec);
        return;
      }
      on_frame(tf);
      read_next();
    });
  }

  void on_frame(const can::TimedFrame& tf) {
    const can::Frame& f = tf.frame;
    if (f.is_error()) {
      error_frames.fetch_add(1, std::memory_order_relaxed);
      if (auto e = can::decode_error_frame(f)) {
        if (listener) listener->on_error_frame(*e);
      }
      return;
    }
    if (f.is_extended() || f.is_remote()) {
      if (listener) listener->on_frame(tf);
      return;
    }
    const CobId c = decode_cob_id(f.id);
    switch (c.kind) {
      case CobId::Kind::kHeartbeat:
        if (auto hb = decode_heartbeat(f)) {
          states[hb->node] = static_cast<std::uint8_t>(hb->state);
          last_heartbeat[hb->node] = clock->now().count();
          if (hb->is_boot_up()) {
            {
              std::lock_guard lock(boot_mutex);
              boot_counts[hb->node].fetch_add(1);
            }
            boot_cv.notify_all();
            if (listener) listener->on_boot_up(hb->node);
          }
        }
        break;
      case CobId::Kind::kEmcy:
        if (auto e = decode_emcy(f)) {
          if (listener) listener->on_emcy(*e);
        }
        break;
      case CobId::Kind::kSdoTx:
        on_sdo_reply(c.node, f);
        break;
      default:
        break;
    }
    if (listener) listener->on_frame(tf);
  }

  // ---- SDO (I/O thread side) ----
  void on_sdo_reply(std::uint8_t node, const can::Frame& f) {
    auto& slot = sdo[node];
    if (!slot || !slot->active) return;
    const SdoStep step = slot->transfer.on_frame(f);
    using A = SdoStep::Action;
    switch (step.action) {
      case A::kIgnored:
        return;
      case A::kSend:
        send(step.frame);
        arm_sdo_timer(node);
        return;
      case A::kDone: {
        SdoResult r;
        r.ok = true;
        if (slot->upload)
          r.data.assign(slot->buffer.begin(),
                        slot->buffer.begin() + static_cast<std::ptrdiff_t>(slot->transfer.size()));
        finish_sdo(node, std::move(r));
        return;
      }
      case A::kAborted: {
        SdoResult r;
        r.abort_code = step.abort_code;
        finish_sdo(node, std::move(r));
        return;
      }
      case A::kFailed: {
        send(step.frame);
        SdoResult r;
        r.abort_code = step.abort_code;
        r.error = "we aborted";
        finish_sdo(node, std::move(r));
        return;
      }
    }
  }

  void arm_sdo_timer(std::uint8_t node) {
    auto& slot = *sdo[node];
    slot.timer.expires_after(cfg.sdo_timeout);
    slot.timer.async_wait([this, node](std::error_code ec) {
      if (ec) return;
      auto& s = sdo[node];
      if (!s || !s->active) return;
      send(s->transfer.abort());
      SdoResult r;
      r.timed_out = true;
      finish_sdo(node, std::move(r));
    });
  }

  void finish_sdo(std::uint8_t node, SdoResult r) {
    auto& slot = *sdo[node];
    slot.active = false;
    slot.timer.cancel();
    if (slot.done) slot.done->set_value(std::move(r));
    slot.done.reset();
  }

  SdoResult transfer_once(std::uint8_t node, std::uint16_t index, std::uint8_t sub, bool upload,
                          const std::vector<std::uint8_t>& data) {
    auto done = std::make_shared<std::promise<SdoResult>>();
    auto fut = done->get_future();
    asio::post(io.context(), [this, node, index, sub, upload, data, done] {
      auto& slot = sdo[node];
      if (!slot) slot = std::make_unique<SdoSlot>(io.context(), *clock);
      if (!running || !ch) {
        SdoResult r;
        r.error = "master stopped";
        done->set_value(std::move(r));
        return;
      }
      slot->done = done;
      slot->upload = upload;
      slot->active = true;
      can::Frame first;
      if (upload) {
        first = slot->transfer.start_upload(node, index, sub, slot->buffer);
      } else {
        slot->download = data;
        first = slot->transfer.start_download(node, index, sub, slot->download);
      }
      send(first);
      arm_sdo_timer(node);
    });
    return fut.get();
  }

  SdoResult transfer(std::uint8_t node, std::uint16_t index, std::uint8_t sub, bool upload,
                     const std::vector<std::uint8_t>& data) {
    const std::string what = "node " + std::to_string(node) + ": SDO " +
                             (upload ? "upload " : "download ") + object_name(index, sub);
    if (!running) {
      SdoResult r;
      r.error = what + ": master not running";
      return r;
    }
    std::lock_guard lock(sdo_mutex);
    SdoResult r;
    for (int attempt = 0; attempt <= cfg.sdo_retries; ++attempt) {
      if (attempt > 0) retries.fetch_add(1, std::memory_order_relaxed);
      r = transfer_once(node, index, sub, upload, data);
      r.attempts = attempt + 1;
      transfers.fetch_add(1, std::memory_order_relaxed);
      if (!r.timed_out) break;
    }
    if (r.ok) return r;
    if (r.timed_out) {
      char buf[64];
      std::snprintf(buf, sizeof buf, ": no reply within %.3f s (%d attempt%s)",
                    to_seconds(cfg.sdo_timeout), r.attempts, r.attempts == 1 ? "" : "s");
      r.error = what + buf;
    } else if (r.abort_code == 0) {
      r.error = what + ": " + (r.error.empty() ? std::string("failed") : r.error);
    } else {
      const bool ours = r.error == "we aborted";
      r.error = what + ": " + (ours ? "aborted by the master: " : "abort ") + hex(r.abort_code, 8) +
                " " + sdo_abort_meaning(r.abort_code);
    }
    return r;
  }

  // ---- SYNC (I/O thread) ----
  void start_sync() {
    sync_on = true;
    ++sync_generation;
    sync_deadline = clock->now() + cfg.sync_period;
    have_last_sync = false;
    wait_sync(sync_generation);
  }
  void wait_sync(std::uint64_t gen) {
    sync_timer->expires_at(sync_deadline);
    sync_timer->async_wait([this, gen](std::error_code ec) {
      if (ec || !sync_on || gen != sync_generation) return;
      on_sync_timer(gen);
    });
  }
  void on_sync_timer(std::uint64_t gen) {
    if (listener) listener->on_sync(clock->now());
    const auto ec = ch ? ch->try_write(sync_frame()) : make_error_code(TransportErrc::kNotOpen);
    const auto sent = clock->now();
    if (ec) {
      sync_refused.fetch_add(1, std::memory_order_relaxed);
      if (ec == std::errc::operation_would_block && ch)
        ch->async_write(sync_frame(), [](std::error_code) {});
    }
    syncs.fetch_add(1, std::memory_order_relaxed);
    {
      std::lock_guard lock(stats_mutex);
      const double late = to_seconds(sent - sync_deadline);
      const double period = have_last_sync ? to_seconds(sent - last_sync_sent) : -1.0;
      if (period >= 0.0) {
        if (periods.size() < kStatsWindow) {
          periods.push_back(period);
          lateness.push_back(late);
        } else {
          periods[ring_pos] = period;
          lateness[ring_pos] = late;
          ring_pos = (ring_pos + 1) % kStatsWindow;
        }
      }
    }
    last_sync_sent = sent;
    have_last_sync = true;
    sync_deadline += cfg.sync_period;
    const auto after = clock->now();
    if (sync_deadline < after) {
      // Missed whole periods: skip them (keep the grid, do not burst to catch up).
      const auto behind = after - sync_deadline;
      const auto period = cfg.sync_period;
      const auto skip = behind / period + 1;
      overruns.fetch_add(static_cast<std::uint64_t>(skip), std::memory_order_relaxed);
      sync_deadline += period * skip;
    }
    wait_sync(gen);
  }

  // ---- heartbeat producer and consumer (I/O thread) ----
  void start_heartbeat() {
    hb_on = true;
    ++hb_generation;
    hb_deadline = clock->now();
    wait_heartbeat(hb_generation);
  }
  void wait_heartbeat(std::uint64_t gen) {
    hb_timer->expires_at(hb_deadline);
    hb_timer->async_wait([this, gen](std::error_code ec) {
      if (ec || !hb_on || gen != hb_generation) return;
      send(heartbeat_frame(cfg.node_id, NmtState::kOperational));
      hb_deadline += cfg.heartbeat_period;
      if (hb_deadline < clock->now()) hb_deadline = clock->now() + cfg.heartbeat_period;
      wait_heartbeat(gen);
    });
  }
  void wait_check() {
    check_timer->expires_after(cfg.heartbeat_check_period);
    check_timer->async_wait([this](std::error_code ec) {
      if (ec || !running) return;
      const Duration now = clock->now();
      for (std::size_t n = 1; n < 128; ++n) {
        if (watch_timeout[n] <= Duration::zero() || lost[n]) continue;
        const Duration age = now - Duration(last_heartbeat[n].load());
        if (age > watch_timeout[n]) {
          lost[n] = true;
          log(kLogError, "node " + std::to_string(n) + ": heartbeat lost");
          if (listener) listener->on_heartbeat_lost(static_cast<std::uint8_t>(n), age);
        }
      }
      wait_check();
    });
  }

  void run_on_io(const std::function<void()>& fn) { io.run(fn); }
};

// ------------------------------------------------------------------------------------------

Master::Master(MasterConfig config, ChannelFactory open)
    : impl_(std::make_unique<Impl>(std::move(config), std::move(open))) {
  if (!valid_node_id(impl_->cfg.node_id))
    throw std::invalid_argument("canopen master: node_id must be 1..127");
  const auto& c = impl_->cfg;
  const auto zero = Clock::Duration::zero();
  if (!(c.sync_period > zero) || !(c.heartbeat_period > zero) || !(c.sdo_timeout > zero) ||
      !(c.heartbeat_check_period > zero)) {
    throw std::invalid_argument("canopen master: periods and timeouts must be > 0");
  }
}

Master::~Master() { stop(); }

void Master::start(MasterListener* listener) {
  auto& d = *impl_;
  if (d.running) return;
  d.ch = d.open(d.io.context());  // may throw
  d.name = d.ch->name();
  d.listener = listener;
  d.sync_timer = std::make_unique<Timer>(d.io.context(), *d.clock);
  d.hb_timer = std::make_unique<Timer>(d.io.context(), *d.clock);
  d.check_timer = std::make_unique<Timer>(d.io.context(), *d.clock);
  for (std::size_t n = 0; n < 128; ++n) {
    d.watch_timeout[n] = Duration::zero();
    d.lost[n] = false;
  }
  d.running = true;
  d.io.start([&d] {
    if (d.cfg.io_thread_rt_priority > 0) {
      ::sched_param sp{};
      sp.sched_priority = std::min(d.cfg.io_thread_rt_priority, 99);
      if (const int err = ::pthread_setschedparam(::pthread_self(), SCHED_FIFO, &sp)) {
        d.log(kLogWarning, std::string("I/O thread: SCHED_FIFO ") +
                               std::to_string(sp.sched_priority) + " refused (" +
                               std::strerror(err) + "); normal scheduling");
      }
    }
  });
  d.io.post([&d] {
    d.read_next();
    d.wait_check();
  });
}

void Master::stop() {
  auto& d = *impl_;
  if (!d.running) return;
  d.io.stop([&d] {
    d.sync_on = false;
    d.hb_on = false;
    if (d.sync_timer) d.sync_timer->cancel();
    if (d.hb_timer) d.hb_timer->cancel();
    if (d.check_timer) d.check_timer->cancel();
    for (auto& s : d.sdo) {
      if (s && s->active) {
        SdoResult r;
        r.error = "master stopped";
        d.finish_sdo(s->transfer.node(), std::move(r));
      }
    }
    d.running = false;
    if (d.ch) d.ch->close();
  });
  d.running = false;
  d.sdo = {};
  d.sync_timer.reset();
  d.hb_timer.reset();
  d.check_timer.reset();
  d.ch.reset();
  d.listener = nullptr;
}

bool Master::running() const noexcept { return impl_->running; }
std::string Master::channel_name() const { return impl_->name; }

std::error_code Master::nmt(NmtCommand cmd, std::uint8_t node) {
  std::error_code ec;
  run_on_io([&] {
    if (!impl_->ch) {
      ec = make_error_code(TransportErrc::kNotOpen);
      return;
    }
    ec = impl_->ch->try_write(nmt_frame(cmd, node));
    if (ec == std::errc::operation_would_block) {
      impl_->ch->async_write(nmt_frame(cmd, node), [](std::error_code) {});
      ec = {};
    }
  });
  return ec;
}

std::uint32_t Master::boot_count(std::uint8_t node) const noexcept {
  return node < 128 ? impl_->boot_counts[node].load() : 0;
}

bool Master::wait_boot_up(std::uint8_t node, std::uint32_t since, Clock::Duration timeout) {
  auto& d = *impl_;
  if (boot_count(node) != since) return true;
  if (!d.running) return false;
  // The timeout is a timer on the I/O thread, so that it keeps the master's clock.
  auto timed_out = std::make_shared<bool>(false);
  std::unique_ptr<Timer> timer;
  d.io.run([&] {
    timer = std::make_unique<Timer>(d.io.context(), *d.clock);
    timer->expires_after(timeout);
    timer->async_wait([&d, timed_out](std::error_code ec) {
      {
        std::lock_guard lock(d.boot_mutex);
        *timed_out = true;
      }
      (void)ec;  // cancelled (stop) ends the wait as well
      d.boot_cv.notify_all();
    });
  });
  {
    std::unique_lock lock(d.boot_mutex);
    d.boot_cv.wait(lock, [&] { return boot_count(node) != since || *timed_out; });
  }
  d.io.run([&] { timer.reset(); });
  return boot_count(node) != since;
}

NmtState Master::node_state(std::uint8_t node) const noexcept {
  return node < 128 ? static_cast<NmtState>(impl_->states[node].load()) : NmtState::kBootUp;
}

Clock::Duration Master::heartbeat_age(std::uint8_t node) const noexcept {
  if (node >= 128) return Duration::max();
  const auto t = impl_->last_heartbeat[node].load();
  if (t == kNever) return Duration::max();
  return impl_->clock->now() - Duration(t);
}

void Master::set_heartbeat_producer(bool on) {
  run_on_io([&] {
    if (!impl_->hb_timer) return;
    if (on && !impl_->hb_on) impl_->start_heartbeat();
    if (!on) {
      impl_->hb_on = false;
      impl_->hb_timer->cancel();
    }
  });
}

void Master::watch_heartbeat(std::uint8_t node, Clock::Duration timeout) {
  if (node >= 128) return;
  run_on_io([&] {
    impl_->watch_timeout[node] = timeout;
    impl_->lost[node] = false;
    // The timeout runs from now at the earliest.
    const auto now = impl_->clock->now().count();
    auto& t = impl_->last_heartbeat[node];
    if (t.load() < now) t = now;
  });
}

SdoResult Master::sdo_upload(std::uint8_t node, std::uint16_t index, std::uint8_t sub) {
  return impl_->transfer(node, index, sub, true, {});
}
SdoResult Master::sdo_download(std::uint8_t node, std::uint16_t index, std::uint8_t sub,
                               std::vector<std::uint8_t> data) {
  return impl_->transfer(node, index, sub, false, data);
}
SdoResult Master::sdo_download_u8(std::uint8_t node, std::uint16_t index, std::uint8_t sub,
                                  std::uint8_t v) {
  return sdo_download(node, index, sub, {v});
}
SdoResult Master::sdo_download_u16(std::uint8_t node, std::uint16_t index, std::uint8_t sub,
                                   std::uint16_t v) {
  return sdo_download(node, index, sub,
                      {static_cast<std::uint8_t>(v & 0xFF), static_cast<std::uint8_t>(v >> 8)});
}
SdoResult Master::sdo_download_u32(std::uint8_t node, std::uint16_t index, std::uint8_t sub,
                                   std::uint32_t v) {
  return sdo_download(
      node, index, sub,
      {static_cast<std::uint8_t>(v & 0xFF), static_cast<std::uint8_t>((v >> 8) & 0xFF),
       static_cast<std::uint8_t>((v >> 16) & 0xFF), static_cast<std::uint8_t>(v >> 24)});
}
std::uint64_t Master::sdo_transfers() const noexcept { return impl_->transfers.load(); }
std::uint64_t Master::sdo_retries() const noexcept { return impl_->retries.load(); }

void Master::set_sync(bool on) {
  run_on_io([&] {
    if (!impl_->sync_timer) return;
    if (on && !impl_->sync_on) impl_->start_sync();
    if (!on) {
      impl_->sync_on = false;
      impl_->sync_timer->cancel();
    }
  });
}

SyncStats Master::sync_stats() const {
  const auto& d = *impl_;
  SyncStats s;
  s.syncs = d.syncs.load();
  s.overruns = d.overruns.load();
  s.refused = d.sync_refused.load();
  std::vector<double> p, l;
  {
    std::lock_guard lock(d.stats_mutex);
    p = d.periods;
    l = d.lateness;
  }
  s.window = p.size();
  if (p.empty()) return s;
  double sum = 0;
  std::vector<double> jitter;
  jitter.reserve(p.size());
  for (double x : p) {
    sum += x;
    jitter.push_back(std::abs(x - to_seconds(d.cfg.sync_period)));
  }
  s.mean_s = sum / static_cast<double>(p.size());
  s.min_s = *std::min_element(p.begin(), p.end());
  s.max_s = *std::max_element(p.begin(), p.end());
  s.p01_s = percentile(p, 0.01);
  s.p50_s = percentile(p, 0.5);
  s.p99_s = percentile(p, 0.99);
  s.jitter_p99_s = percentile(jitter, 0.99);
  s.late_p50_s = percentile(l, 0.5);
  s.late_p99_s = percentile(l, 0.99);
  s.late_max_s = *std::max_element(l.begin(), l.end());
  return s;
}

void Master::reset_sync_stats() {
  std::lock_guard lock(impl_->stats_mutex);
  impl_->periods.clear();
  impl_->lateness.clear();
  impl_->ring_pos = 0;
}

std::error_code Master::try_send(const can::Frame& f) noexcept {
  if (!impl_->ch) return make_error_code(TransportErrc::kNotOpen);
  const auto ec = impl_->ch->try_write(f);
  if (ec) impl_->refused.fetch_add(1, std::memory_order_relaxed);
  return ec;
}

void Master::post_send(const can::Frame& f) {
  if (!impl_->running) return;
  impl_->io.post([this, f] { impl_->send(f); });
}

void Master::run_on_io(std::function<void()> fn) { impl_->run_on_io(std::move(fn)); }

std::uint64_t Master::error_frames() const noexcept { return impl_->error_frames.load(); }
std::uint64_t Master::write_refused() const noexcept { return impl_->refused.load(); }

}  // namespace contourd::drivers::canopen
