#include "contourd/drivers/can/memory_bus.hpp"

#include <linux/can/error.h>

#include <boost/asio/io_context.hpp>
#include <boost/asio/post.hpp>
#include <chrono>
#include <deque>
#include <utility>

#include "contourd/drivers/can/error_frame.hpp"
#include "contourd/drivers/transport_error.hpp"

namespace contourd::drivers::can {

namespace {

struct Node {
  explicit Node(boost::asio::io_context& context) : io(context) {}
  boost::asio::io_context& io;  // where this node's handlers run
  std::deque<TimedFrame> queue;
  CanChannel::ReadHandler pending;
  bool open = true;
};

}  // namespace

struct MemoryCanBus::Shared {
  explicit Shared(boost::asio::io_context& context) : io(context) {}

  boost::asio::io_context& io;
  std::mutex mutex;
  std::vector<std::weak_ptr<Node>> nodes;
  std::size_t drop_next = 0;
  bool bus_off = false;
  bool link_lost = false;
  std::uint64_t delivered = 0;
  std::uint64_t dropped = 0;

  /// Completes `node`'s read if it can (on the I/O thread).
  void pump(const std::shared_ptr<Node>& node) {
    boost::asio::post(node->io, [this_keep = weak_self, node] {
      const auto self = this_keep.lock();
      CanChannel::ReadHandler handler;
      std::error_code ec;
      TimedFrame frame;
      {
        std::unique_lock lock(self ? self->mutex : node_mutex_fallback());
        if (!node->pending) return;
        if (!node->open) {
          ec = std::make_error_code(std::errc::operation_canceled);
        } else if (!self || self->link_lost) {
          ec = make_error_code(TransportErrc::kLinkLost);
        } else if (!node->queue.empty()) {
          frame = node->queue.front();
          node->queue.pop_front();
        } else {
          return;
        }
        handler = std::move(node->pending);
        node->pending = nullptr;
      }
      handler(ec, frame);
    });
  }
  /// Queues `frame` for every open node but `from` (lock held); returns who to pump.
  std::vector<std::shared_ptr<Node>> fan_out(const Frame& frame, const Node* from) {
    std::vector<std::shared_ptr<Node>> to;
    const auto now = std::chrono::steady_clock::now();
    for (const auto& w : nodes) {
      auto n = w.lock();
      if (!n || n.get() == from || !n->open) continue;
      TimedFrame tf;
      tf.frame = frame;
      tf.received = now;
      n->queue.push_back(tf);
      to.push_back(std::move(n));
    }
    return to;
  }
  std::error_code send(const Frame& frame, const Node* from) {
    std::vector<std::shared_ptr<Node>> to;
    {
      std::lock_guard lock(mutex);
      if (link_lost) return make_error_code(TransportErrc::kLinkLost);
      if (bus_off) return std::make_error_code(std::errc::network_down);
      if (drop_next > 0) {
        --drop_next;
        ++dropped;
        return {};
      }
      to = fan_out(frame, from);
      ++delivered;
    }
    for (const auto& n : to) pump(n);
    return {};
  }
  void to_all(const Frame& frame) {
    std::vector<std::shared_ptr<Node>> to;
    {
      std::lock_guard lock(mutex);
      to = fan_out(frame, nullptr);
    }
    for (const auto& n : to) pump(n);
  }
  void pump_all() {
    std::vector<std::shared_ptr<Node>> all;
    {
      std::lock_guard lock(mutex);
      for (const auto& w : nodes) {
        if (auto n = w.lock()) all.push_back(std::move(n));
      }
    }
    for (const auto& n : all) pump(n);
  }

  std::weak_ptr<Shared> weak_self;

 private:
  // A channel that outlived its bus still needs a lock for its own node (one I/O thread).
  static std::mutex& node_mutex_fallback() {
    static std::mutex m;
    return m;
  }
};

namespace {

class MemoryChannel final : public CanChannel {
 public:
  MemoryChannel(std::shared_ptr<MemoryCanBus::Shared> bus, std::shared_ptr<Node> node,
                boost::asio::io_context& io, std::string name)
      : bus_(std::move(bus)), node_(std::move(node)), io_(io), name_(std::move(name)) {}
  ~MemoryChannel() override { close(); }

  void async_read(ReadHandler handler) override {
    {
      auto bus = bus_.lock();
      std::unique_lock lock(bus ? bus->mutex : own_mutex_);
      node_->pending = std::move(handler);
    }
    repump();
  }
  void async_write(const Frame& frame, WriteHandler handler) override {
    const std::error_code ec = try_write(frame);
    boost::asio::post(io_, [handler = std::move(handler), ec] { handler(ec); });
  }
  std::error_code try_write(const Frame& frame) noexcept override {
    auto bus = bus_.lock();
    if (!bus || !is_open()) return make_error_code(TransportErrc::kLinkLost);
    try {
      return bus->send(frame, node_.get());
    } catch (...) {
      return std::make_error_code(std::errc::not_enough_memory);
    }
  }
  void close() noexcept override {
    {
      auto bus = bus_.lock();
      std::unique_lock lock(bus ? bus->mutex : own_mutex_);
      if (!node_->open) return;
      node_->open = false;
    }
    try {
      repump();
    } catch (...) {
    }
  }
  [[nodiscard]] bool is_open() const noexcept override {
    auto bus = bus_.lock();
    std::unique_lock lock(bus ? bus->mutex : own_mutex_);
    return node_->open;
  }
  [[nodiscard]] std::string name() const override { return name_; }
  [[nodiscard]] std::uint64_t malformed_records() const noexcept override { return 0; }

 private:
  void repump() {
    if (auto bus = bus_.lock()) {
      bus->pump(node_);
      return;
    }
    // The bus is gone: the read completes with link loss (or aborted after close()).
    boost::asio::post(io_, [node = node_] {
      if (!node->pending) return;
      auto handler = std::move(node->pending);
      node->pending = nullptr;
      handler(node->open ? make_error_code(TransportErrc::kLinkLost)
                         : std::make_error_code(std::errc::operation_canceled),
              TimedFrame{});
    });
  }

  std::weak_ptr<MemoryCanBus::Shared> bus_;
  std::shared_ptr<Node> node_;
  boost::asio::io_context& io_;
  std::string name_;
  mutable std::mutex own_mutex_;
};

}  // namespace

MemoryCanBus::MemoryCanBus(boost::asio::io_context& io) : shared_(std::make_shared<Shared>(io)) {
  shared_->weak_self = shared_;
}

MemoryCanBus::~MemoryCanBus() = default;

std::unique_ptr<CanChannel> MemoryCanBus::attach(const std::string& name) {
  return attach(shared_->io, name);
}

std::unique_ptr<CanChannel> MemoryCanBus::attach(boost::asio::io_context& io,
                                                 const std::string& name) {
  auto node = std::make_shared<Node>(io);
  {
    std::lock_guard lock(shared_->mutex);
    shared_->nodes.push_back(node);
  }
  return std::make_unique<MemoryChannel>(shared_, std::move(node), io, "memory:" + name);
}

void MemoryCanBus::drop_next(std::size_t n) {
  std::lock_guard lock(shared_->mutex);
  shared_->drop_next += n;
}

void MemoryCanBus::inject(const Frame& frame) { shared_->to_all(frame); }

void MemoryCanBus::bus_off() {
  {
    std::lock_guard lock(shared_->mutex);
    shared_->bus_off = true;
  }
  inject(make_error_frame(CAN_ERR_BUSOFF));
}

void MemoryCanBus::restart() {
  {
    std::lock_guard lock(shared_->mutex);
    shared_->bus_off = false;
  }
  inject(make_error_frame(CAN_ERR_RESTARTED));
}

void MemoryCanBus::lose_link() {
  {
    std::lock_guard lock(shared_->mutex);
    shared_->link_lost = true;
  }
  shared_->pump_all();
}

std::uint64_t MemoryCanBus::delivered() const {
  std::lock_guard lock(shared_->mutex);
  return shared_->delivered;
}

std::uint64_t MemoryCanBus::dropped() const {
  std::lock_guard lock(shared_->mutex);
  return shared_->dropped;
}

}  // namespace contourd::drivers::can
