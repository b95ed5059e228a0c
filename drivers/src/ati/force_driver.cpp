#include "contourd/drivers/ati/force_driver.hpp"

#include <algorithm>
#include <array>
#include <functional>
#include <atomic>
#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <cmath>
#include <cstdio>
#include <future>
#include <mutex>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "contourd/drivers/ati/netft_can.hpp"
#include "contourd/drivers/can/can_channel.hpp"
#include "contourd/drivers/can/error_frame.hpp"
#include "contourd/drivers/canopen/master.hpp"  // percentile()
#include "contourd/rt/triple_buffer.hpp"

namespace contourd::drivers::ati {

namespace asio = boost::asio;
using Steady = std::chrono::steady_clock;

namespace {

Steady::duration seconds(double s) {
  return std::chrono::duration_cast<Steady::duration>(std::chrono::duration<double>(s));
}

std::string hex(std::uint32_t v, int digits) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "0x%0*X", digits, v);
  return buf;
}

constexpr std::array<const char*, 6> kChannel{"Fx", "Fy", "Fz", "Tx", "Ty", "Tz"};
constexpr std::size_t kRtWindow = 1000;
/// Replies after a (re)start that only set the sample-gap reference (about 50 ms at 2 ms polls).
constexpr int kReferenceReplies = 25;

}  // namespace

void validate(const AtiCanConfig& c) {
  auto positive = [](double v, const char* name) {
    if (!(v > 0.0) || !std::isfinite(v)) {
      throw std::invalid_argument(std::string("ati can: ") + name + " must be > 0 (is " +
                                  std::to_string(v) + ")");
    }
  };
  if (c.bus.empty()) throw std::invalid_argument("ati can: bus is empty (\"can0\" or \"unix:PATH\")");
  if (c.base_id > kMaxBaseId) {
    throw std::invalid_argument("ati can: base_id " + std::to_string(c.base_id) +
                                " leaves no room for the replies at base + 5, base + 6 (max 0x7F9)");
  }
  positive(c.counts_per_force, "counts_per_force");
  positive(c.counts_per_torque, "counts_per_torque");
  positive(c.poll_period_s, "poll_period_s");
  positive(c.stale_timeout_s, "stale_timeout_s");
  if (c.stale_timeout_s <= c.poll_period_s) {
    throw std::invalid_argument("ati can: stale_timeout_s must exceed poll_period_s");
  }
  positive(c.box_sample_rate_hz, "box_sample_rate_hz");
  for (double v : c.xy_matrix) {
    if (!std::isfinite(v)) throw std::invalid_argument("ati can: xy_matrix must be finite");
  }
  if (c.z_sign != 1.0 && c.z_sign != -1.0) throw std::invalid_argument("ati can: z_sign must be +1 or -1");
}

/// Names the set bits of an ATI status word ("bit 15 any error, bit 0").
std::string describe_status(std::uint16_t status) {
  std::string s;
  for (int b = 15; b >= 0; --b) {
    if (!(status & (1u << b))) continue;
    s += (s.empty() ? "" : ", ") + std::string("bit ") + std::to_string(b) + (b == 15 ? " any error" : "");
  }
  return s.empty() ? "none" : s;
}

struct AtiCanSensor::Impl {
  explicit Impl(AtiCanConfig c)
      : cfg(std::move(c)), clock(cfg.clock ? cfg.clock : &SteadyClock::instance()), assembler(cfg.base_id) {
    char buf[16];
    std::snprintf(buf, sizeof buf, "0x%03X", cfg.base_id);
    name = std::string("ATI ") + buf;
  }

  AtiCanConfig cfg;
  const Clock* clock;
  std::string name;
  asio::io_context io;
  std::unique_ptr<asio::executor_work_guard<asio::io_context::executor_type>> work;
  std::thread thread;
  std::unique_ptr<can::CanChannel> ch;
  std::unique_ptr<asio::steady_timer> timer;
  ShortReplyAssembler assembler;

  std::atomic<DeviceState> state{DeviceState::kUnconfigured};
  bool was_active = false;
  std::atomic<bool> running{false};
  std::atomic<bool> polling{false};
  std::atomic<bool> link_lost{false};
  mutable std::mutex error_mutex;
  std::string fault_text;      // latched
  std::string condition_text;  // current non-latched condition (status, saturation)

  rt::TripleBuffer<ForceReading> measured;  // producer: the I/O thread only
  ForceReading tracker_view;
  ForceReading last_reading;           // I/O thread

  // I/O thread.
  Steady::time_point deadline{}, last_request{}, last_sample{}, last_gap_log{};
  bool have_sample = false;
  double sample_count = 0.0, ref_offset = 0.0, last_sample_s = 0.0;
  int reference_replies = 0;  ///< replies left that only set the gap reference (see below)
  std::uint16_t last_sample_number = 0;
  Steady::time_point last_sample_time{};
  std::uint64_t seq = 0;
  std::uint64_t window_samples = 0;
  Steady::time_point window_start{};
  std::atomic<std::uint64_t> samples_seen{0};

  std::atomic<std::uint64_t> requests{0}, samples{0}, gaps{0}, status_errors{0}, saturated{0},
      error_frames{0}, refused{0}, incomplete{0};
  std::atomic<double> rate_hz{0.0};
  std::atomic<std::uint16_t> last_status{0};
  mutable std::mutex rt_mutex;
  std::vector<double> rt;
  std::size_t rt_pos = 0;

  void log(int level, const std::string& line) const {
    if (cfg.log) cfg.log(level, name + " on " + cfg.bus + ": " + line);
  }
  void latch(const std::string& text) {
    {
      std::lock_guard lock(error_mutex);
      if (!fault_text.empty()) return;
      fault_text = text;
    }
    if (state == DeviceState::kActive || state == DeviceState::kInactive) state = DeviceState::kFault;
    log(kLogError, "fault: " + text);
  }
  void set_condition(const std::string& text) {
    std::lock_guard lock(error_mutex);
    condition_text = text;
  }
  std::string error() const {
    std::lock_guard lock(error_mutex);
    if (!fault_text.empty()) return fault_text;
    return condition_text;
  }

  void send(const can::Frame& f) {
    if (!ch || !ch->is_open()) return;
    const auto ec = ch->try_write(f);
    if (!ec) return;
    refused.fetch_add(1, std::memory_order_relaxed);
    if (ec == std::errc::operation_would_block) ch->async_write(f, [](std::error_code) {});
  }

  void read_next() {
    ch->async_read([this](std::error_code ec, const can::TimedFrame& tf) {
      if (ec) {
        if (ec == std::errc::operation_canceled || !running) return;
        link_lost = true;
        latch(name + " on " + cfg.bus + ": link lost (" + ec.message() + ")");
        return;
      }
      on_frame(tf);
      read_next();
    });
  }

  void on_frame(const can::TimedFrame& tf) {
    const auto& f = tf.frame;
    if (f.is_error()) {
      error_frames.fetch_add(1, std::memory_order_relaxed);
      if (auto e = can::decode_error_frame(f)) {
        const std::string text = can::describe(*e);
        if (e->bus_off) {
          latch("bus " + cfg.bus + ": bus-off (" + text + ")");
        } else {
          log(e->restarted ? kLogNotice : kLogWarning, "bus " + cfg.bus + ": " + text);
        }
      }
      return;
    }
    const auto s = assembler.on_frame(f);
    incomplete = assembler.incomplete();
    if (!s) return;
    on_sample(*s, tf.received);
  }

  void on_sample(const ShortSample& s, Steady::time_point t) {
    samples.fetch_add(1, std::memory_order_relaxed);
    samples_seen.fetch_add(1);
    {
      const double r = std::chrono::duration<double>(t - last_request).count();
      std::lock_guard lock(rt_mutex);
      if (rt.size() < kRtWindow) {
        rt.push_back(r);
      } else {
        rt[rt_pos] = r;
        rt_pos = (rt_pos + 1) % kRtWindow;
      }
    }
    // Sample-number gaps beyond what the elapsed time explains. offset = samples counted -
    // seconds * rate: a reply delayed on its way lowers it for a moment, a real jump (samples
    // the box made that we never saw beyond the poll period) raises it for good. The reference
    // is the highest offset seen, decaying slowly (clock drift); a rise of more than 2.5
    // samples above it counts as a gap. The first replies after a (re)start only raise the
    // reference: one of them delayed on its way would otherwise set it low and the next prompt
    // one would count as a gap.
    const double t_s = std::chrono::duration<double>(t.time_since_epoch()).count();
    if (have_sample) {
      const std::uint16_t skipped = samples_skipped(last_sample_number, s.sample_number);
      const double dt = t_s - last_sample_s;
      if (skipped >= 30000) {
        sample_count = 0.0;  // went backwards (box restarted): start again
        ref_offset = -t_s * cfg.box_sample_rate_hz;
        reference_replies = kReferenceReplies;
      } else {
        sample_count += skipped + 1.0;
        const double offset = sample_count - t_s * cfg.box_sample_rate_hz;
        if (reference_replies > 0) {
          --reference_replies;
          ref_offset = std::max(offset, ref_offset);
        } else if (offset > ref_offset + 2.5) {
          const auto n = static_cast<std::uint64_t>(std::lround(offset - ref_offset));
          gaps.fetch_add(n, std::memory_order_relaxed);
          ref_offset = offset;
          if (t - last_gap_log > std::chrono::seconds(1)) {
            last_gap_log = t;
            log(kLogInfo, "sample number jumped " + std::to_string(last_sample_number) + " -> " +
                              std::to_string(s.sample_number) + " in " + std::to_string(dt * 1e3) +
                              " ms (" + std::to_string(n) + " samples more than the time explains; " +
                              std::to_string(gaps.load()) + " so far)");
          }
        } else {
          ref_offset = std::max(offset, ref_offset - 2.0 * dt);
        }
      }
    } else {
      sample_count = 0.0;
      ref_offset = -t_s * cfg.box_sample_rate_hz;
      reference_replies = kReferenceReplies;
    }
    last_sample_s = t_s;
    have_sample = true;
    last_sample_number = s.sample_number;
    last_sample_time = t;
    last_sample = t;

    const ForceTorque ft = to_force_torque(s, cfg.counts_per_force, cfg.counts_per_torque);
    const auto& m = cfg.xy_matrix;
    ForceReading r;
    r.fx_n = m[0] * ft.fx_n + m[1] * ft.fy_n;
    r.fy_n = m[2] * ft.fx_n + m[3] * ft.fy_n;
    r.fz_n = cfg.z_sign * ft.fz_n;
    r.tx_nm = m[0] * ft.tx_nm + m[1] * ft.ty_nm;
    r.ty_nm = m[2] * ft.tx_nm + m[3] * ft.ty_nm;
    r.tz_nm = cfg.z_sign * ft.tz_nm;
    r.t_s = clock->now_s();
    r.seq = ++seq;
    std::string cond;
    for (std::size_t i = 0; i < 6; ++i) {
      if (s.counts[i] >= 32767 || s.counts[i] <= -32767) {
        cond += (cond.empty() ? "saturated " : ", ") + std::string(kChannel[i]);
      }
    }
    if (!cond.empty()) saturated.fetch_add(1, std::memory_order_relaxed);
    last_status = s.status;
    if (s.status != 0) {
      status_errors.fetch_add(1, std::memory_order_relaxed);
      cond += (cond.empty() ? "" : "; ") + std::string("status ") + hex(s.status, 4) + ": " + describe_status(s.status);
    }
    r.ok = cond.empty();
    if (!cond.empty()) cond = name + ": " + cond;
    {
      std::lock_guard lock(error_mutex);
      if (condition_text != cond) {
        if (!cond.empty()) log(kLogWarning, cond);
        condition_text = cond;
      }
    }
    measured.publish(r);
    last_reading = r;
    ++window_samples;
    const double w = std::chrono::duration<double>(t - window_start).count();
    if (w >= 1.0) {
      rate_hz = window_samples / w;
      window_samples = 0;
      window_start = t;
    }
  }

  /// I/O thread only (the mailbox has one producer): the last values, marked not ok.
  void publish_invalid() {
    ForceReading r = last_reading;
    r.t_s = clock->now_s();
    r.ok = false;
    r.seq = ++seq;
    measured.publish(r);
  }

  void poll_tick() {
    const auto now = Steady::now();
    if (polling) {
      send(request_short_frame(cfg.base_id));
      requests.fetch_add(1, std::memory_order_relaxed);
      last_request = now;
      if (state == DeviceState::kActive &&
          std::chrono::duration<double>(now - last_sample).count() > cfg.stale_timeout_s) {
        char buf[48];
        std::snprintf(buf, sizeof buf, ": no reply for %.3f s", cfg.stale_timeout_s);
        latch(name + " on " + cfg.bus + buf);
        publish_invalid();
      }
    }
    deadline += seconds(cfg.poll_period_s);
    if (deadline < now) deadline = now + seconds(cfg.poll_period_s);
    timer->expires_at(deadline);
    timer->async_wait([this](const boost::system::error_code& ec) {
      if (ec || !running) return;
      poll_tick();
    });
  }

  void run_on_io(const std::function<void()>& fn) {
    if (!running) {
      fn();
      return;
    }
    std::promise<void> done;
    auto f = done.get_future();
    asio::post(io, [&] {
      fn();
      done.set_value();
    });
    f.wait();
  }

  std::string start() {
    try {
      io.restart();
      can::SocketCanConfig sc;
      sc.filters = {{cfg.base_id + kReply1Offset, can::kSffMask | can::kEffFlag | can::kRtrFlag},
                    {cfg.base_id + kReply2Offset, can::kSffMask | can::kEffFlag | can::kRtrFlag}};
      ch = can::open_can_channel(io, cfg.bus, sc);
    } catch (const std::exception& e) {
      return name + " on " + cfg.bus + ": " + e.what();
    }
    timer = std::make_unique<asio::steady_timer>(io);
    have_sample = false;  // the I/O thread is not running yet
    assembler.reset();
    work = std::make_unique<asio::executor_work_guard<asio::io_context::executor_type>>(io.get_executor());
    running = true;
    link_lost = false;
    thread = std::thread([this] { io.run(); });
    asio::post(io, [this] {
      window_start = Steady::now();
      last_sample = Steady::now();
      deadline = Steady::now();
      read_next();
      poll_tick();
    });
    return {};
  }

  void stop() {
    if (!running) return;
    asio::post(io, [this] {
      running = false;
      polling = false;
      if (timer) timer->cancel();
      if (ch) ch->close();
      work.reset();
    });
    if (thread.joinable()) thread.join();
    running = false;
    timer.reset();
    ch.reset();
  }

  /// Polls until a sample arrives or `timeout_s` passes.
  bool wait_sample(double timeout_s) {
    const auto since = samples_seen.load();
    const auto until = Steady::now() + seconds(timeout_s);
    polling = true;
    while (Steady::now() < until) {
      if (samples_seen.load() != since) return true;
      std::this_thread::sleep_for(std::chrono::microseconds(500));
    }
    return samples_seen.load() != since;
  }
};

AtiCanSensor::AtiCanSensor(AtiCanConfig config) {
  validate(config);
  impl_ = std::make_unique<Impl>(std::move(config));
}

AtiCanSensor::~AtiCanSensor() { impl_->stop(); }

std::error_code AtiCanSensor::configure() {
  auto& d = *impl_;
  if (d.state != DeviceState::kUnconfigured) return std::make_error_code(std::errc::operation_not_permitted);
  {
    std::lock_guard lock(d.error_mutex);
    d.fault_text.clear();
    d.condition_text.clear();
  }
  if (auto s = d.start(); !s.empty()) {
    std::lock_guard lock(d.error_mutex);
    d.fault_text = s;
    d.log(kLogError, s);
    return std::make_error_code(std::errc::no_such_device);
  }
  const double wait_s = std::max(0.5, 10 * d.cfg.stale_timeout_s);
  const bool answered = d.wait_sample(wait_s);
  d.polling = false;
  if (!answered) {
    char buf[64];
    std::snprintf(buf, sizeof buf, ": no reply to short requests within %.3f s", wait_s);
    const std::string s = d.name + " on " + d.cfg.bus + buf;
    d.stop();
    std::lock_guard lock(d.error_mutex);
    d.fault_text = s;
    d.log(kLogError, s);
    return std::make_error_code(std::errc::no_such_device);
  }
  d.log(kLogInfo, "answers; status " + hex(d.last_status.load(), 4));
  d.state = DeviceState::kInactive;
  return {};
}

std::error_code AtiCanSensor::activate() {
  auto& d = *impl_;
  if (d.state == DeviceState::kActive) return {};
  if (d.state != DeviceState::kInactive) return std::make_error_code(std::errc::operation_not_permitted);
  if (d.cfg.bias_on_activate) {
    if (auto ec = bias()) return ec;
  }
  d.run_on_io([&] { d.last_sample = Steady::now(); });
  d.polling = true;
  d.state = DeviceState::kActive;
  d.was_active = true;
  d.log(kLogInfo, "active: polling every " + std::to_string(d.cfg.poll_period_s * 1e3) + " ms");
  return {};
}

std::error_code AtiCanSensor::deactivate() {
  auto& d = *impl_;
  d.polling = false;
  d.was_active = false;
  if (d.state == DeviceState::kActive) d.state = DeviceState::kInactive;
  return {};
}

std::error_code AtiCanSensor::cleanup() {
  auto& d = *impl_;
  d.polling = false;
  d.was_active = false;
  d.stop();
  d.state = DeviceState::kUnconfigured;
  return {};
}

std::error_code AtiCanSensor::reset() {
  auto& d = *impl_;
  if (d.state != DeviceState::kFault) return {};
  d.log(kLogNotice, "reset: " + d.error());
  if (d.link_lost || !d.running) {
    d.stop();
    if (auto s = d.start(); !s.empty()) {
      std::lock_guard lock(d.error_mutex);
      d.fault_text = s;
      return std::make_error_code(std::errc::no_such_device);
    }
  }
  const bool answered = d.wait_sample(std::max(0.5, 10 * d.cfg.stale_timeout_s));
  d.polling = d.was_active;
  if (!answered) return std::make_error_code(std::errc::timed_out);
  {
    std::lock_guard lock(d.error_mutex);
    d.fault_text.clear();
  }
  d.run_on_io([&] { d.last_sample = Steady::now(); });
  d.state = d.was_active ? DeviceState::kActive : DeviceState::kInactive;
  return {};
}

DeviceState AtiCanSensor::state() const noexcept { return impl_->state; }
std::string AtiCanSensor::last_error() const { return impl_->error(); }

bool AtiCanSensor::read(ForceReading& out) noexcept {
  auto& d = *impl_;
  (void)d.measured.take(d.tracker_view);
  out = d.tracker_view;
  if (d.state != DeviceState::kActive) out.ok = false;
  if (d.clock->now_s() - out.t_s > d.cfg.stale_timeout_s) out.ok = false;
  return out.ok;
}

std::error_code AtiCanSensor::bias() {
  auto& d = *impl_;
  if (!d.running) return std::make_error_code(std::errc::not_connected);
  d.run_on_io([&] { d.send(bias_frame(d.cfg.base_id)); });
  d.log(kLogInfo, "bias sent");
  return {};
}

AtiCanStats AtiCanSensor::stats() const {
  const auto& d = *impl_;
  AtiCanStats s;
  s.requests = d.requests.load();
  s.samples = d.samples.load();
  s.incomplete = d.incomplete.load();
  s.sample_gaps = d.gaps.load();
  s.status_errors = d.status_errors.load();
  s.saturated = d.saturated.load();
  s.error_frames = d.error_frames.load();
  s.write_refused = d.refused.load();
  s.rate_hz = d.rate_hz.load();
  s.last_status = d.last_status.load();
  std::vector<double> rt;
  {
    std::lock_guard lock(d.rt_mutex);
    rt = d.rt;
  }
  if (!rt.empty()) {
    s.round_trip_p50_s = canopen::percentile(rt, 0.5);
    s.round_trip_max_s = *std::max_element(rt.begin(), rt.end());
  }
  return s;
}

std::unique_ptr<ForceSensor> make_ati_can_sensor(AtiCanConfig config) {
  return std::make_unique<AtiCanSensor>(std::move(config));
}

}  // namespace contourd::drivers::ati
