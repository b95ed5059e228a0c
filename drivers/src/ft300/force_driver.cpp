#include "contourd/drivers/ft300/force_driver.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <mutex>
#include <stdexcept>

#include "../serial_device.hpp"
#include "contourd/drivers/ft300/modbus_rtu.hpp"
#include "contourd/rt/triple_buffer.hpp"

namespace contourd::drivers::ft300 {

namespace {

/// A clock time as the steady time point RateMeter counts in (the same rate, another epoch).
std::chrono::steady_clock::time_point meter_time(Clock::Duration t) {
  return std::chrono::steady_clock::time_point(t);
}

std::string fmt2(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.2f", v);
  return b;
}

}  // namespace

serial::SerialConfig default_serial_config() {
  serial::SerialConfig c;
  c.baud = kBaudRate;
  return c;
}

void validate(const ForceConfig& c) {
  serial::validate(c.serial);
  auto positive = [](double v, const char* name) {
    if (!(v > 0.0) || !std::isfinite(v)) {
      throw std::invalid_argument(std::string("ft300: ") + name + " must be > 0");
    }
  };
  positive(c.poll_period_s, "poll_period_s");
  positive(c.stream_rate_hz, "stream_rate_hz");
  positive(c.force_range_n, "force_range_n");
  positive(c.moment_range_nm, "moment_range_nm");
  positive(c.transaction_timeout_s, "transaction_timeout_s");
  positive(c.quiet_s, "quiet_s");
  positive(c.jam_timeout_s, "jam_timeout_s");
  positive(c.reconnect_initial_s, "reconnect_initial_s");
  if (c.stale_periods < 1) throw std::invalid_argument("ft300: stale_periods must be >= 1");
  if (c.retries < 0) throw std::invalid_argument("ft300: retries must be >= 0");
  if (!(c.settle_s >= 0.0)) throw std::invalid_argument("ft300: settle_s must be >= 0");
  if (c.reconnect_max_s < c.reconnect_initial_s) {
    throw std::invalid_argument("ft300: reconnect_max_s must be >= reconnect_initial_s");
  }
  if (c.z_sign != 1.0 && c.z_sign != -1.0)
    throw std::invalid_argument("ft300: z_sign must be +1 or -1");
  const double det = c.xy_matrix[0] * c.xy_matrix[3] - c.xy_matrix[1] * c.xy_matrix[2];
  if (!(std::abs(std::abs(det) - 1.0) < 1e-6)) {
    throw std::invalid_argument(
        "ft300: xy_matrix must be a rotation or reflection (|det| = 1), det = " +
        std::to_string(det));
  }
}

ForceReading to_table_frame(const ForceConfig& c,
                            const std::array<std::int16_t, 6>& counts) noexcept {
  const Wrench w = to_wrench(counts);
  const auto& m = c.xy_matrix;
  ForceReading r;
  r.fx_n = m[0] * w.fx_n + m[1] * w.fy_n;
  r.fy_n = m[2] * w.fx_n + m[3] * w.fy_n;
  r.fz_n = c.z_sign * w.fz_n;
  r.tx_nm = m[0] * w.mx_nm + m[1] * w.my_nm;
  r.ty_nm = m[2] * w.mx_nm + m[3] * w.my_nm;
  r.tz_nm = c.z_sign * w.mz_nm;
  return r;
}

// ------------------------------------------------------------------------------------------

struct Ft300Sensor::Impl : detail::SerialDevice {
  /// What a transaction cut short by stop_thread() returns (its I/O loop ends without a fault).
  static constexpr const char* kStopped = "stopped";

  explicit Impl(ForceConfig c)
      : SerialDevice("ft300", c.serial, c.clock, c.log), cfg(std::move(c)), clock(&link.clock()) {
    link.set_consumer([this](std::span<const std::uint8_t> in) { on_bytes(in); });
  }

  enum class RxMode { kModbus, kStream };

  ForceConfig cfg;
  const Clock* clock;
  // Lifecycle (state, error, link, I/O thread: SerialDevice).
  mutable std::mutex identity_mutex;
  std::string identity;

  rt::TripleBuffer<ForceReading> latest;
  ForceReading tracker_view;  // tracker thread only

  // Receive side (whichever thread does the I/O).
  RxMode rx_mode = RxMode::kModbus;
  std::array<std::uint8_t, 512> mb{};
  std::size_t mb_len = 0;
  std::uint64_t rx_bytes = 0;
  StreamParser stream;
  std::uint64_t seq = 0;
  Clock::Duration last_sample{};  // the last sample's stamp (or the stream start)
  std::string saturation;         // set by a sample beyond the range

  std::atomic<std::uint64_t> samples{0}, crc_errors{0}, dropped{0}, mb_retries{0};
  std::atomic<double> poll_round_trip_s{0.0};
  RateMeter rate;

  void fault(const std::string& e, ForceFault kind = ForceFault::kNone) {
    set_error(e, kind);
    state = DeviceState::kFault;
    publish_invalid();
    log(kLogError, "fault: " + e);
  }

  void publish_invalid() {
    ForceReading r;
    r.t_s = to_seconds(clock->now());
    r.seq = ++seq;
    r.ok = false;
    latest.publish(r);
  }

  /// One sample in counts: check the range, map, stamp, publish.
  void sample(const std::array<std::int16_t, 6>& counts) {
    ForceReading r = to_table_frame(cfg, counts);
    const Wrench w = to_wrench(counts);
    const double v[6] = {w.fx_n, w.fy_n, w.fz_n, w.mx_nm, w.my_nm, w.mz_nm};
    static constexpr const char* kNames[6] = {"fx", "fy", "fz", "mx", "my", "mz"};
    for (int i = 0; i < 6 && saturation.empty(); ++i) {
      const bool force = i < 3;
      const double range = force ? cfg.force_range_n : cfg.moment_range_nm;
      if (std::abs(v[i]) >= range || counts[i] == 32767 || counts[i] == -32768) {
        saturation = std::string("saturated: ") + kNames[i] + " = " + fmt2(v[i]) +
                     (force ? " N" : " N*m") + " (sensor frame), range +-" + fmt2(range) +
                     (force ? " N" : " N*m");
      }
    }
    last_sample = clock->now();
    r.t_s = to_seconds(last_sample);
    r.seq = ++seq;
    r.ok = saturation.empty();
    latest.publish(r);
    samples.fetch_add(1, std::memory_order_relaxed);
    rate.tick(meter_time(last_sample));
  }

  void on_bytes(std::span<const std::uint8_t> in) {
    rx_bytes += in.size();
    if (rx_mode == RxMode::kStream) {
      feed_stream(in);
      return;
    }
    const std::size_t take = std::min(in.size(), mb.size() - mb_len);
    std::copy_n(in.begin(), take, mb.begin() + static_cast<std::ptrdiff_t>(mb_len));
    mb_len += take;
  }

  void feed_stream(std::span<const std::uint8_t> in) {
    while (!in.empty()) {
      in = in.subspan(stream.feed(in));
      StreamFrame f;
      while (stream.next(f)) sample(f.counts);
    }
    crc_errors.store(stream.crc_errors(), std::memory_order_relaxed);
    dropped.store(stream.dropped_bytes(), std::memory_order_relaxed);
  }

  /// Drops bytes before a frame that could be the reply (slave, function or its exception).
  void align(std::uint8_t function) {
    std::size_t i = 0;
    while (i + 1 < mb_len && !(mb[i] == cfg.slave_id && (mb[i + 1] & 0x7F) == function)) ++i;
    if (i + 1 >= mb_len && mb_len > 0 && mb[mb_len - 1] != cfg.slave_id) i = mb_len;
    if (i > 0) {
      std::copy(mb.begin() + static_cast<std::ptrdiff_t>(i),
                mb.begin() + static_cast<std::ptrdiff_t>(mb_len), mb.begin());
      mb_len -= std::min(i, mb_len);
    }
  }

  void drop_front(std::size_t k) {
    k = std::min(k, mb_len);
    std::copy(mb.begin() + static_cast<std::ptrdiff_t>(k),
              mb.begin() + static_cast<std::ptrdiff_t>(mb_len), mb.begin());
    mb_len -= k;
  }

  /// One Modbus transaction with retries. For FC03, `values` receives `count` registers.
  /// Returns an empty string on success, else the failure in words.
  std::string modbus(std::span<const std::uint8_t> request, std::uint8_t function,
                     std::uint16_t address, std::uint16_t count, std::span<std::uint16_t> values,
                     const std::string& what) {
    std::string last = "no reply";
    for (int attempt = 0; attempt <= cfg.retries; ++attempt) {
      if (link.aborted()) return kStopped;
      if (attempt > 0) mb_retries.fetch_add(1, std::memory_order_relaxed);
      link.poll();
      rx_mode = RxMode::kModbus;
      mb_len = 0;
      const auto deadline = link.after_s(cfg.transaction_timeout_s);
      if (link.write(request, deadline)) return link_message();
      modbus::ReadReply rep;
      auto complete = [&] {
        align(function);
        while (mb_len >= 3) {
          rep = function == modbus::kReadHoldingRegisters
                    ? modbus::decode_read_reply(std::span(mb.data(), mb_len), cfg.slave_id, count,
                                                values)
                    : modbus::decode_write_echo(std::span(mb.data(), mb_len), cfg.slave_id, address,
                                                count);
          if (rep.status == modbus::ReplyStatus::kIncomplete) return false;
          if (rep.status == modbus::ReplyStatus::kOk ||
              rep.status == modbus::ReplyStatus::kException)
            return true;
          drop_front(1);  // bad CRC or a stray frame: resynchronise
          align(function);
        }
        return false;
      };
      link.run_until(deadline, complete);
      if (link.link_down()) return link_message();
      if (link.aborted()) return kStopped;
      if (rep.status == modbus::ReplyStatus::kOk) {
        // Whatever followed the reply (stream frames after the start echo) is the stream's.
        const std::span<const std::uint8_t> rest(mb.data() + rep.frame_bytes,
                                                 mb_len - rep.frame_bytes);
        mb_len = 0;
        if (function == modbus::kWriteMultipleRegisters && address == kRegStreamControl) {
          rx_mode = RxMode::kStream;
          feed_stream(rest);
        }
        return {};
      }
      if (rep.status == modbus::ReplyStatus::kException) {
        return "modbus exception " + std::to_string(rep.exception_code) + " (" +
               modbus::exception_meaning(rep.exception_code) + ") to " + what;
      }
      last = mb_len ? std::string("no valid reply (") + modbus::to_string(rep.status) + ")"
                    : "no reply";
    }
    return "timeout: " + last + " to " + what + " after " + std::to_string(cfg.retries + 1) +
           " tries";
  }

  std::string read_registers(std::uint16_t address, std::uint16_t count,
                             std::span<std::uint16_t> out) {
    std::array<std::uint8_t, 8> req{};
    const auto len = modbus::build_read_request(cfg.slave_id, address, count, req);
    return modbus(std::span(req.data(), len), modbus::kReadHoldingRegisters, address, count, out,
                  "read of registers " + std::to_string(address) + ".." +
                      std::to_string(address + count - 1));
  }

  /// Waits for `quiet_s` without a byte. Returns true if the line was quiet.
  bool quiet() {
    const std::uint64_t before = rx_bytes;
    link.run_until(link.after_s(cfg.quiet_s), [&] { return rx_bytes != before; });
    return rx_bytes == before && !link.link_down();
  }

  /// Stops a stream (power-up or ours): 0xFF bursts until the line is quiet.
  std::string jam() {
    rx_mode = RxMode::kModbus;
    const auto give_up = link.after_s(cfg.jam_timeout_s);
    std::array<std::uint8_t, kStopBurstBytes> burst{};
    const auto len = build_stream_stop(burst);
    bool jammed = false;
    while (!quiet()) {
      if (link.link_down()) return link_message();
      if (link.aborted()) return kStopped;
      if (link.now() > give_up) {
        return "the sensor keeps sending after " + fmt2(cfg.jam_timeout_s) + " s of stop bursts";
      }
      if (link.write(std::span(burst.data(), len), link.after_s(cfg.transaction_timeout_s)))
        return link_message();
      jammed = true;
      mb_len = 0;
    }
    if (link.link_down()) return link_message();
    if (jammed) log(kLogInfo, "stream stopped (0xFF bursts)");
    if (!sleep_s(cfg.settle_s)) return kStopped;
    link.poll();
    mb_len = 0;
    return {};
  }

  std::string identify() {
    std::array<std::uint16_t, 3> fw{};
    if (auto s = read_registers(kRegFirmware, 3, fw); !s.empty()) return s;
    if (cfg.check_identity && (fw[0] >> 8) != 'F') {
      char b[96];
      std::snprintf(b, sizeof b,
                    "register 500 reads 0x%04X: not an FT sensor ('F' expected in the high byte)",
                    fw[0]);
      return b;
    }
    std::array<std::uint16_t, 4> sn{};
    if (auto s = read_registers(kRegSerialNumber, 4, sn); !s.empty()) return s;
    std::array<std::uint16_t, 1> year{};
    if (auto s = read_registers(kRegProductionYear, 1, year); !s.empty()) return s;
    std::string id;
    for (int i = 0; i < 3; ++i) {
      for (const unsigned char c :
           {static_cast<unsigned char>(fw[i] >> 8), static_cast<unsigned char>(fw[i] & 0xFF)}) {
        if (id.size() < 3)
          id += (c >= 0x20 && c < 0x7F) ? static_cast<char>(c) : '?';
        else
          id += (id.size() > 3 ? "." : " ") + std::to_string(c);
      }
    }
    char b[64];
    std::snprintf(b, sizeof b, ", serial %04X%04X%04X%04X, year %u", sn[0], sn[1], sn[2], sn[3],
                  year[0]);
    std::lock_guard lock(identity_mutex);
    identity = id + b;
    return {};
  }

  std::string start_stream() {
    std::array<std::uint8_t, 16> req{};
    const auto len = build_stream_start(req);
    stream.clear();
    saturation.clear();
    last_sample = clock->now();
    return modbus(std::span(req.data(), len), modbus::kWriteMultipleRegisters, kRegStreamControl, 1,
                  {}, "stream start (register 410)");
  }

  std::string poll_once() {
    std::array<std::uint16_t, 6> regs{};
    const auto t0 = link.now();
    if (auto s = read_registers(kRegForceX, 6, regs); !s.empty()) return s;
    poll_round_trip_s.store(to_seconds(link.now() - t0), std::memory_order_relaxed);
    std::array<std::int16_t, 6> counts{};
    for (int i = 0; i < 6; ++i) counts[i] = static_cast<std::int16_t>(regs[i]);
    sample(counts);
    return {};
  }

  bool reconnect() {
    publish_invalid();
    return SerialDevice::reconnect(
        cfg.reconnect_initial_s, cfg.reconnect_max_s,
        [this] {
          std::string err = jam();
          if (err.empty()) err = identify();
          if (err.empty() && cfg.mode == AcquisitionMode::kStream) err = start_stream();
          if (err.empty()) last_sample = clock->now();
          return err;
        },
        "reconnected");
  }

  void run() {
    const double period_s =
        cfg.mode == AcquisitionMode::kStream ? 1.0 / cfg.stream_rate_hz : cfg.poll_period_s;
    const auto stale = from_seconds(cfg.stale_periods * period_s);
    const auto period = from_seconds(period_s);
    auto next = link.now();
    while (!stop) {
      if (link.link_down()) {
        if (!reconnect()) return;
        next = link.now();
        continue;
      }
      if (cfg.mode == AcquisitionMode::kStream) {
        // The stream is checked every half period; bytes are taken in while waiting.
        link.run_until(link.after_s(period_s / 2),
                       [&] { return stop.load() || !saturation.empty(); });
        if (stop) return;
        if (link.link_down()) continue;
        const auto age = clock->now() - last_sample;
        if (age > stale) {
          const auto age_ms = std::chrono::duration_cast<std::chrono::milliseconds>(age).count();
          fault("stale: no stream frame for " + std::to_string(age_ms) + " ms (" +
                std::to_string(cfg.stale_periods) + " periods at " + fmt2(cfg.stream_rate_hz) +
                " Hz; " + std::to_string(stream.crc_errors()) + " CRC errors, " +
                std::to_string(stream.dropped_bytes()) + " bytes dropped)");
          return;
        }
      } else {
        if (auto s = poll_once(); !s.empty()) {
          if (stop) return;
          if (link.link_down()) continue;
          fault(s);
          return;
        }
        // One poll per period on absolute times; after an overrun, start again from now.
        next += period;
        if (next < link.now()) next = link.now();
        if (!link.sleep_until(next)) return;
      }
      if (!saturation.empty()) {
        fault(saturation, ForceFault::kSaturated);
        return;
      }
    }
  }

  void start_thread() {
    SerialDevice::start_thread([this] { run(); });
  }

  std::error_code on_configure() override {
    if (auto ec = open_link()) return ec;
    std::string s = jam();
    if (s.empty()) s = identify();
    if (!s.empty()) {
      set_error(s);
      log(kLogError, "configure: " + s);
      return link.link_down() ? link.link_error() : std::make_error_code(std::errc::no_such_device);
    }
    log(kLogInfo, "identified: " + identity);
    set_error({});
    return {};
  }

  std::error_code on_activate() override {
    if (cfg.mode == AcquisitionMode::kStream) {
      if (auto s = start_stream(); !s.empty()) {
        fault(s);
        return std::make_error_code(std::errc::io_error);
      }
    }
    last_sample = clock->now();
    saturation.clear();
    rate.restart(meter_time(clock->now()));
    set_error({});
    return {};
  }
  void on_active() override {
    log(kLogInfo,
        cfg.mode == AcquisitionMode::kStream ? "streaming" : "polling registers 180..185");
    start_thread();
  }

  std::error_code on_deactivate() override {
    stop_thread();
    stop_stream();
    publish_invalid();
    return {};
  }
  void on_inactive() override { log(kLogInfo, "inactive: stream stopped"); }

  void on_cleanup() override {
    stop_thread();
    if (state == DeviceState::kActive) stop_stream();
    publish_invalid();
    link.close();
  }

  std::error_code on_reset(bool reactivate) override {
    stop_thread();
    if (auto ec = reopen_if_down()) return ec;
    std::string s = jam();
    if (s.empty()) s = identify();
    if (!s.empty()) {
      set_error(s);
      return std::make_error_code(std::errc::no_such_device);
    }
    state = DeviceState::kInactive;
    if (reactivate) return enter_active();
    set_error({});
    return {};
  }

  void stop_stream() {
    if (cfg.mode != AcquisitionMode::kStream || !link.is_open() || link.link_down()) return;
    if (auto s = jam(); !s.empty()) log(kLogWarning, "stopping the stream: " + s);
  }
};

// ------------------------------------------------------------------------------------------

Ft300Sensor::Ft300Sensor(ForceConfig config) {
  validate(config);
  impl_ = std::make_unique<Impl>(std::move(config));
}

Ft300Sensor::~Ft300Sensor() {
  impl_->stop_thread();
  impl_->link.close();
}

std::error_code Ft300Sensor::configure() { return impl_->configure(); }
std::error_code Ft300Sensor::activate() { return impl_->activate(); }
std::error_code Ft300Sensor::deactivate() { return impl_->deactivate(); }
std::error_code Ft300Sensor::cleanup() { return impl_->cleanup(); }
std::error_code Ft300Sensor::reset() { return impl_->reset(); }

DeviceState Ft300Sensor::state() const noexcept { return impl_->state; }
std::string Ft300Sensor::last_error() const { return impl_->last_error(); }
ForceFault Ft300Sensor::force_fault() const { return impl_->force_fault(); }

bool Ft300Sensor::read(ForceReading& out) noexcept {
  auto& d = *impl_;
  (void)d.latest.take(d.tracker_view);
  out = d.tracker_view;
  if (d.state != DeviceState::kActive) out.ok = false;
  return out.ok;
}

ForceStats Ft300Sensor::stats() const noexcept {
  const auto& d = *impl_;
  ForceStats s;
  s.samples = d.samples.load();
  s.crc_errors = d.crc_errors.load();
  s.dropped_bytes = d.dropped.load();
  s.modbus_retries = d.mb_retries.load();
  s.reconnects = d.reconnects.load();
  s.rate_hz = d.rate.rate_hz();
  s.poll_round_trip_s = d.poll_round_trip_s.load();
  return s;
}

std::string Ft300Sensor::identity() const {
  std::lock_guard lock(impl_->identity_mutex);
  return impl_->identity;
}

std::unique_ptr<ForceSensor> make_ft300_sensor(ForceConfig config) {
  return std::make_unique<Ft300Sensor>(std::move(config));
}

}  // namespace contourd::drivers::ft300
