// The CAN side of the emulated cell on a handed-in clock and an in-memory bus (ClockedCanCell):
// the drives and the ATI box of emulate_canopen.cpp / emulate_can_bus.cpp, the ODE world they
// move, and the lock-step of a test's ManualClock (step, then settle the bus).
#include <linux/can/error.h>

#include <algorithm>
#include <atomic>
#include <boost/asio/post.hpp>
#include <future>
#include <map>
#include <mutex>
#include <random>
#include <stdexcept>
#include <thread>

#include "contourd/drivers/can/memory_bus.hpp"
#include "contourd/drivers/io_executor.hpp"
#include "contourd/drivers/mailbox.hpp"
#include "contourd/drivers/manual_clock.hpp"
#include "contourd/drivers/timer.hpp"
#include "contourd/sim/sim.hpp"
#include "emulate_can.hpp"

namespace contourd::sim::detail {

namespace {

/// A driver's channel on the in-memory bus that counts the frames it took in, so that settle()
/// can tell a bus at rest from one whose frames wait in a node's queue.
class CountedChannel final : public drivers::can::CanChannel {
 public:
  using Waiting = std::shared_ptr<std::atomic<std::size_t>>;
  /// `wrote` hears of every frame written with the count of this node's frames waiting for the
  /// paced wire; with `tx_queue` > 0 a try_write() is refused while that many wait (a full TX
  /// queue).
  CountedChannel(std::unique_ptr<CanChannel> inner, std::atomic<std::uint64_t>& reads,
                 std::size_t tx_queue, std::function<void(const Frame&, const Waiting&)> wrote,
                 std::function<void()> gone)
      : inner_(std::move(inner)),
        reads_(reads),
        tx_queue_(tx_queue),
        wrote_(std::move(wrote)),
        gone_(std::move(gone)) {}
  ~CountedChannel() override {
    inner_.reset();
    gone_();
  }
  void async_read(ReadHandler handler) override {
    // The bus may complete a read it had queued after this channel is gone: the handler holds
    // the cell's counter, which outlives every channel, not `this`.
    inner_->async_read([reads = &reads_, h = std::move(handler)](
                           std::error_code ec, const drivers::can::TimedFrame& f) {
      reads->fetch_add(1);
      h(ec, f);
    });
  }
  void async_write(const Frame& frame, WriteHandler handler) override {
    wrote_(frame, waiting_);
    inner_->async_write(frame, std::move(handler));
  }
  std::error_code try_write(const Frame& frame) noexcept override {
    if (tx_queue_ > 0 && waiting_->load() >= tx_queue_)
      return std::make_error_code(std::errc::operation_would_block);
    const auto ec = inner_->try_write(frame);
    if (!ec) wrote_(frame, waiting_);
    return ec;
  }
  void close() noexcept override { inner_->close(); }
  [[nodiscard]] bool is_open() const noexcept override { return inner_->is_open(); }
  [[nodiscard]] std::string name() const override { return inner_->name(); }
  [[nodiscard]] std::uint64_t malformed_records() const noexcept override {
    return inner_->malformed_records();
  }

 private:
  std::unique_ptr<CanChannel> inner_;
  std::atomic<std::uint64_t>& reads_;
  std::size_t tx_queue_;
  Waiting waiting_ = std::make_shared<std::atomic<std::size_t>>(0);
  std::function<void(const Frame&, const Waiting&)> wrote_;
  std::function<void()> gone_;
};

/// Runs everything posted to `io` before this call; false when `io` did not get to it within
/// a second (a driver whose I/O thread has stopped: nothing more comes from it).
bool barrier(boost::asio::io_context& io) {
  if (io.stopped()) return false;
  auto done = std::make_shared<std::promise<void>>();
  auto f = done->get_future();
  boost::asio::post(io, [done] { done->set_value(); });
  return f.wait_for(std::chrono::seconds(1)) == std::future_status::ready;
}

}  // namespace

struct ClockedCanCell::Impl {
  Impl(EmulatorOptions o, drivers::Clock* c)
      : opt(std::move(o)),
        clock(c ? *c : static_cast<const drivers::Clock&>(drivers::SteadyClock::instance())),
        manual(dynamic_cast<drivers::ManualClock*>(c)),
        io(),
        bus(io.context()) {
    rng.seed(opt.fault_seed);
    if (opt.can_bitrate > 0) {
      if (1'000'000'000ULL % opt.can_bitrate != 0)
        throw std::invalid_argument("CAN emulator: can_bitrate " + std::to_string(opt.can_bitrate) +
                                    " does not give a whole number of ns per bit (1 Mbit/s, "
                                    "500 kbit/s, 250 kbit/s ... do)");
      bit = std::chrono::nanoseconds(1'000'000'000ULL / opt.can_bitrate);
    }
    world = make_sim_backend(opt.sim);
    const auto& joints = opt.sim.arm.joints;
    if (opt.canopen_arm) {
      if (opt.can_drives.empty()) {
        for (std::size_t i = 0; i < joints.size(); ++i) {
          EmulatedDrive d;
          d.node_id = static_cast<std::uint8_t>(i + 1);
          opt.can_drives.push_back(d);
        }
      }
      if (opt.can_drives.size() != joints.size()) {
        throw std::invalid_argument("CAN emulator: " + std::to_string(opt.can_drives.size()) +
                                    " CAN drives for " + std::to_string(joints.size()) + " joints");
      }
      canopen = std::make_unique<CanopenServer>(opt.can_drives, joints);
    }
    if (opt.ati_can) {
      if (opt.ati_base_id > drivers::ati::kMaxBaseId ||
          !(opt.ati_counts_per_force > 0.0 && opt.ati_counts_per_torque > 0.0)) {
        throw std::invalid_argument(
            "CAN emulator: ati_base_id must be <= 0x7F8 and the ATI counts per unit > 0");
      }
      ati = std::make_unique<AtiServer>(opt.ati_base_id, opt.ati_counts_per_force,
                                        opt.ati_counts_per_torque);
    }
    for (auto* d : {static_cast<drivers::Device*>(&world->arm()),
                    static_cast<drivers::Device*>(&world->force_sensor())}) {
      if (auto ec = d->configure(); ec)
        throw std::runtime_error("CAN emulator: sim device: " + ec.message());
      if (auto ec = d->activate(); ec)
        throw std::runtime_error("CAN emulator: sim device: " + ec.message());
    }
    io.start();
    io.run([this] {
      channel = bus.attach(io.context(), "emulator");
      timer = std::make_unique<drivers::Timer>(io.context(), clock);
      wire_timer = std::make_unique<drivers::Timer>(io.context(), clock);
    });
    step_world();
  }

  ~Impl() {
    io.run([this] {
      timer.reset();
      wire_timer.reset();
      channel.reset();
    });
    io.stop();
  }

  [[nodiscard]] double now_s() const { return drivers::to_seconds(clock.now()); }

  // ---- on the I/O thread ----
  void read() {
    channel->async_read([this](std::error_code ec, const drivers::can::TimedFrame& tf) {
      if (ec) return;
      if (!paced()) {
        note(tf.frame, clock.now(), false);
        const double t = now_s();
        if (canopen) canopen->receive(tf.frame, t, out);
        if (ati) ati->receive(tf.frame, out);
        send();
      }
      read();
    });
  }

  [[nodiscard]] bool paced() const noexcept { return bit > Duration::zero(); }

  /// What the nodes said goes on the bus: at once, or paced, into the wire's queue.
  void send() {
    const Duration now = clock.now();
    for (const auto& f : out) {
      ++frames_out;
      if (drop_p > 0.0 && std::uniform_real_distribution<double>(0.0, 1.0)(rng) < drop_p) {
        ++dropped;
        continue;
      }
      if (paced()) {
        enqueue_node(f, now);
      } else if (!channel->try_write(f)) {  // refused only in bus-off: the frame is lost
        note(f, now, true);
      }
    }
    out.clear();
    if (paced()) pump();
  }

  // ---- the paced wire (on the I/O thread) ----
  struct Pending {
    Frame f;
    bool from_node = false;
    Duration ready{};
    std::shared_ptr<std::atomic<std::size_t>> waiting;  // the writer's count, for a driver's
  };

  void note(const Frame& f, Duration t, bool from_node) {
    std::lock_guard lock(inbox_mutex);
    record.push_back({f, t, from_node});
  }

  /// A driver wrote `f` (its thread, the clock standing where it wrote).
  void driver_wrote(const Frame& f, const std::shared_ptr<std::atomic<std::size_t>>& waiting) {
    if (!paced() || f.is_error() || bus_is_off.load()) return;
    const Duration t = clock.now();
    waiting->fetch_add(1);
    {
      std::lock_guard lock(inbox_mutex);
      record.push_back({f, t, false});
      inbox.push_back({f, false, t, waiting});
      auto& w = writes[f.id & 0x7FF];
      if (w.last > Duration::zero() && t > w.last) w.interval = t - w.last;
      w.last = t;
    }
    boost::asio::post(io.context(), [this] {
      {
        std::lock_guard lock(inbox_mutex);
        for (auto& p : inbox) queue.push_back(p);
        inbox.clear();
      }
      pump();
    });
  }

  /// A node's frame into the wire's queue. One waiting frame per identifier and node, as a
  /// drive's transmit buffer per PDO: a newer one overwrites it (an overloaded wire loses the old
  /// values instead of falling ever further behind).
  void enqueue_node(const Frame& f, Duration t) {
    for (auto& p : queue) {
      if (p.from_node && p.f.id == f.id) {
        p.f = f;
        ++overwritten;
        return;
      }
    }
    queue.push_back({f, true, t, nullptr});
  }

  /// Moves the wire on to now: the frame on it leaves when its bits are sent (to the drivers
  /// from a node, to the nodes from a driver, whose answers queue at that instant), then the
  /// lowest identifier among the frames ready when the wire is free goes on. Arms the wire's
  /// timer for the next frame's end.
  void pump() {
    const Duration now = clock.now();
    for (;;) {
      if (on_wire) {
        if (wire_done > now) break;
        on_wire = false;
        bus_free = wire_done;
        busy += wire_done - wire_start;
        if (wire.from_node) {
          if (!channel->try_write(wire.f)) note(wire.f, wire_done, true);
        } else {
          const double t = drivers::to_seconds(wire_done);
          if (canopen) canopen->receive(wire.f, t, out);
          if (ati) ati->receive(wire.f, out);
          for (const auto& f : out) enqueue_node(f, wire_done);
          out.clear();
        }
      }
      if (queue.empty()) break;
      Duration first = queue.front().ready;
      for (const auto& p : queue) first = std::min(first, p.ready);
      const Duration start = std::max(bus_free, first);
      std::size_t pick = queue.size();
      for (std::size_t i = 0; i < queue.size(); ++i) {
        if (queue[i].ready > start) continue;
        if (pick == queue.size() || arbitration_key(queue[i].f) < arbitration_key(queue[pick].f))
          pick = i;
      }
      wire = queue[pick];
      queue.erase(queue.begin() + static_cast<std::ptrdiff_t>(pick));
      if (wire.waiting) wire.waiting->fetch_sub(1);
      on_wire = true;
      wire_start = start;
      wire_done = start + frame_bits(wire.f) * bit;
    }
    next_wire.store(on_wire ? wire_done.count() : Duration::max().count());
    if (on_wire) {
      wire_timer->expires_at(wire_done);
      wire_timer->async_wait([this](std::error_code ec) {
        if (!ec) pump();
      });
    }
  }

  /// The next instant the lock-step should stop at: the wire's next frame end, or the next
  /// write a periodic writer (SYNC, poll, heartbeat) makes, learnt from its last two writes.
  [[nodiscard]] Duration next_event(Duration after) {
    Duration next{next_wire.load()};
    std::lock_guard lock(inbox_mutex);
    for (const auto& [id, w] : writes) {
      if (w.interval <= Duration::zero()) continue;
      Duration t = w.last + w.interval;
      while (t <= after) t += w.interval;
      next = std::min(next, t);
    }
    return next;
  }

  void arm_world() {
    next_world += kWorldStep;
    timer->expires_at(next_world);
    timer->async_wait([this](std::error_code ec) {
      if (ec) return;
      const double t = now_s();
      if (bus_off_until_s >= 0.0 && t >= bus_off_until_s) {
        bus_off_until_s = -1.0;
        bus_is_off = false;
        bus.restart();
      }
      step_world();
      if (canopen) canopen->tick(t, out);
      send();
      arm_world();
    });
  }

  void step_world() {
    drivers::JointState js;
    (void)world->arm().read(js);
    drivers::JointCommand cmd;
    if (canopen) {
      canopen->update_present(js);
      canopen->goals(cmd);
      (void)world->arm().write(cmd);
    }
    world->advance(drivers::to_seconds(kWorldStep));
    (void)world->arm().read(js);
    if (canopen) {
      canopen->update_present(js);
      canopen->step(drivers::to_seconds(kWorldStep), out);
    }
    drivers::ForceReading f;
    const bool have_force = world->force_sensor().read(f);
    if (ati) {
      if (have_force) ati->set_reading(f);
      ati->sample();
    }
    std::lock_guard lock(mutex);
    q_rad.assign(js.position_rad.begin(),
                 js.position_rad.begin() + static_cast<std::ptrdiff_t>(js.count));
    if (have_force) force_n = Vec3{f.fx_n, f.fy_n, f.fz_n};
    ++steps;
  }

  drivers::ManualClock& manual_clock() const {
    if (!manual) throw std::logic_error("ClockedCanCell: step() needs a ManualClock");
    return *manual;
  }

  EmulatorOptions opt;
  const drivers::Clock& clock;
  drivers::ManualClock* manual;
  drivers::IoExecutor io;
  drivers::can::MemoryCanBus bus;
  std::unique_ptr<drivers::can::CanChannel> channel;
  std::unique_ptr<drivers::Timer> timer;
  std::unique_ptr<drivers::Timer> wire_timer;
  std::unique_ptr<SimBackend> world;
  std::unique_ptr<CanopenServer> canopen;
  std::unique_ptr<AtiServer> ati;
  std::vector<Frame> out;
  Duration next_world{};
  double bus_off_until_s = -1.0;
  std::atomic<bool> bus_is_off{false};
  std::uint64_t frames_out = 0;
  std::uint64_t dropped = 0;
  std::uint64_t overwritten = 0;
  double drop_p = 0.0;
  std::mt19937_64 rng;

  // The paced wire.
  Duration bit{};  // zero: unpaced
  std::vector<Pending> queue;
  Pending wire;
  bool on_wire = false;
  Duration wire_start{}, wire_done{}, bus_free{}, busy{};
  std::atomic<Duration::rep> next_wire{Duration::max().count()};
  struct Writer {
    Duration last{};
    Duration interval{};
  };
  std::mutex inbox_mutex;  // guards inbox, writes, record
  std::vector<BusRecord> record;
  std::vector<Pending> inbox;
  std::map<std::uint32_t, Writer> writes;
  bool started = false;

  std::atomic<std::uint64_t> reads{0};
  std::mutex drivers_mutex;  // guards driver_ios
  std::vector<std::pair<int, boost::asio::io_context*>> driver_ios;
  int next_key = 1;

  mutable std::mutex mutex;  // guards q_rad, force_n, steps
  std::vector<double> q_rad;
  Vec3 force_n;
  std::uint64_t steps = 0;
};

ClockedCanCell::ClockedCanCell(EmulatorOptions o, drivers::Clock* clock)
    : impl_(std::make_unique<Impl>(std::move(o), clock)) {}

ClockedCanCell::~ClockedCanCell() = default;

drivers::can::ChannelFactory ClockedCanCell::channel_factory() {
  return [this](boost::asio::io_context& io) -> std::unique_ptr<drivers::can::CanChannel> {
    Impl& d = *impl_;
    int key = 0;
    {
      std::lock_guard lock(d.drivers_mutex);
      key = d.next_key++;
      d.driver_ios.emplace_back(key, &io);
    }
    return std::make_unique<CountedChannel>(
        d.bus.attach(io, "emulated-cell"), d.reads, d.paced() ? CanBus::kTxQueueFrames : 0,
        [&d](const Frame& f, const CountedChannel::Waiting& w) { d.driver_wrote(f, w); },
        [&d, key] {
          std::lock_guard lock(d.drivers_mutex);
          std::erase_if(d.driver_ios, [key](const auto& p) { return p.first == key; });
        });
  };
}

void ClockedCanCell::start() {
  Impl& d = *impl_;
  d.io.run([&d] {
    if (d.started) return;
    d.started = true;
    d.read();
    if (d.canopen) d.canopen->power_up(d.now_s(), d.out);
    d.send();
    d.next_world = d.clock.now();
    d.arm_world();
  });
}

bool ClockedCanCell::settle() {
  Impl& d = *impl_;
  bool moved_any = false;
  for (int quiet = 0; quiet < 2;) {
    const auto moved = [&d] { return d.bus.delivered() + d.reads.load(); };
    const std::uint64_t before = moved();
    (void)barrier(d.io.context());
    std::vector<boost::asio::io_context*> ios;
    {
      std::lock_guard lock(d.drivers_mutex);
      for (const auto& [key, io] : d.driver_ios) ios.push_back(io);
    }
    for (auto* io : ios) (void)barrier(*io);
    const bool still = moved() == before;
    moved_any = moved_any || !still;
    quiet = still ? quiet + 1 : 0;
  }
  return moved_any;
}

void ClockedCanCell::step() {
  auto& clock = impl_->manual_clock();
  settle();
  // To the next whole step, so that the test's writes between steps keep one phase.
  const Duration end = (clock.now() / kWorldStep + 1) * kWorldStep;
  while (clock.now() < end) {
    clock.set(std::min(end, impl_->next_event(clock.now())));
    settle();
  }
}

void ClockedCanCell::run_for(Duration d) {
  const Duration end = impl_->clock.now() + d;
  while (impl_->clock.now() < end) step();
}

bool ClockedCanCell::run_until(const std::function<bool()>& done, Duration limit) {
  const Duration end = impl_->clock.now() + limit;
  while (!done()) {
    if (impl_->clock.now() >= end) return done();
    step();
  }
  return true;
}

void ClockedCanCell::run_on_io(
    const std::function<void(CanopenServer*, AtiServer*, std::vector<Frame>&)>& f) {
  Impl& d = *impl_;
  d.io.run([&d, &f] {
    f(d.canopen.get(), d.ati.get(), d.out);
    d.send();
  });
}

void ClockedCanCell::bus_off(double s) {
  Impl& d = *impl_;
  d.io.run([&d, s] {
    d.bus.bus_off();
    d.bus_is_off = true;
    d.bus_off_until_s = d.now_s() + s;
  });
}

void ClockedCanCell::drop_next(std::size_t n) { impl_->bus.drop_next(n); }

void ClockedCanCell::set_node_drop(double p) {
  Impl& d = *impl_;
  d.io.run([&d, p] { d.drop_p = p; });
}

std::vector<double> ClockedCanCell::joint_positions_rad() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->q_rad;
}

Vec3 ClockedCanCell::table_force_n() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->force_n;
}

std::uint64_t ClockedCanCell::world_steps() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->steps;
}

double ClockedCanCell::now_s() const { return impl_->now_s(); }

std::vector<ClockedCanCell::BusRecord> ClockedCanCell::bus_record() const {
  std::lock_guard lock(impl_->inbox_mutex);
  return impl_->record;
}

double ClockedCanCell::wire_busy_s() {
  Impl& d = *impl_;
  double s = 0.0;
  d.io.run([&d, &s] { s = drivers::to_seconds(d.busy); });
  return s;
}

}  // namespace contourd::sim::detail
