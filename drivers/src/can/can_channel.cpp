#include "contourd/drivers/can/can_channel.hpp"

#include <fcntl.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <sys/un.h>
#include <unistd.h>

#include <boost/asio/io_context.hpp>
#include <boost/asio/posix/stream_descriptor.hpp>
#include <boost/asio/post.hpp>
#include <cerrno>
#include <cstring>
#include <deque>
#include <stdexcept>

#include "contourd/drivers/transport_error.hpp"

namespace contourd::drivers::can {

namespace asio = boost::asio;

namespace {

std::error_code errno_code(int err) { return {err, std::generic_category()}; }

// Peer gone (seqpacket) or interface down / unregistered (SocketCAN reports ENETDOWN and
// ENODEV through sk_err, net/can/raw.c raw_notify).
bool link_lost_errno(int err) {
  return err == EPIPE || err == ECONNRESET || err == ENOTCONN || err == ENETDOWN || err == ENODEV;
}

// Socket + Asio descriptor shared with the pending handlers, so that a handler that runs after
// the channel object is gone (with operation_aborted) touches nothing freed.
class Core : public std::enable_shared_from_this<Core> {
 public:
  Core(asio::io_context& io, int fd, std::string name, bool eof_is_link_loss)
      : sd_(io, fd), name_(std::move(name)), eof_is_link_loss_(eof_is_link_loss) {}

  void async_read(CanChannel::ReadHandler h) {
    if (!sd_.is_open()) {
      asio::post(sd_.get_executor(),
                 [h = std::move(h)] { h(make_error_code(TransportErrc::kNotOpen), TimedFrame{}); });
      return;
    }
    sd_.async_wait(
        asio::posix::stream_descriptor::wait_read,
        [self = shared_from_this(), h = std::move(h)](const boost::system::error_code& ec) mutable {
          self->on_readable(ec, std::move(h));
        });
  }

  void async_write(const Frame& f, CanChannel::WriteHandler h) {
    if (!sd_.is_open()) {
      asio::post(sd_.get_executor(),
                 [h = std::move(h)] { h(make_error_code(TransportErrc::kNotOpen)); });
      return;
    }
    queue_.push_back({to_can_frame(f), std::move(h)});
    if (!writing_) {
      writing_ = true;
      asio::post(sd_.get_executor(), [self = shared_from_this()] { self->drain(); });
    }
  }

  std::error_code try_write(const Frame& f) noexcept {
    if (!sd_.is_open()) return make_error_code(TransportErrc::kNotOpen);
    if (!queue_.empty()) return std::make_error_code(std::errc::operation_would_block);
    const ::can_frame cf = to_can_frame(f);
    const ssize_t n = ::send(sd_.native_handle(), &cf, sizeof cf, MSG_DONTWAIT | MSG_NOSIGNAL);
    if (n == static_cast<ssize_t>(sizeof cf)) return {};
    if (n >= 0) return std::make_error_code(std::errc::message_size);
    const int err = errno;
    if (err == EAGAIN || err == ENOBUFS)
      return std::make_error_code(std::errc::operation_would_block);
    if (link_lost_errno(err)) return make_error_code(TransportErrc::kLinkLost);
    return errno_code(err);
  }

  void close() noexcept {
    boost::system::error_code ignored;
    sd_.cancel(ignored);
    sd_.close(ignored);
  }

  bool is_open() const noexcept { return sd_.is_open(); }
  const std::string& name() const noexcept { return name_; }
  std::uint64_t malformed() const noexcept { return malformed_; }

 private:
  struct Pending {
    ::can_frame frame;
    CanChannel::WriteHandler handler;
  };

  void on_readable(const boost::system::error_code& ec, CanChannel::ReadHandler h) {
    TimedFrame tf;
    if (ec) {
      h(ec, tf);
      return;
    }
    // A canfd_frame-sized buffer: a larger record would otherwise be cut silently.
    alignas(::canfd_frame) unsigned char buf[sizeof(::canfd_frame)];
    alignas(::cmsghdr) unsigned char control[CMSG_SPACE(sizeof(::timeval)) + 64];
    while (true) {
      ::iovec iov{buf, sizeof buf};
      ::msghdr msg{};
      msg.msg_iov = &iov;
      msg.msg_iovlen = 1;
      msg.msg_control = control;
      msg.msg_controllen = sizeof control;
      const ssize_t n = ::recvmsg(sd_.native_handle(), &msg, MSG_DONTWAIT);
      if (n < 0) {
        const int err = errno;
        if (err == EINTR) continue;
        if (err == EAGAIN) {
          async_read(std::move(h));  // spurious wake-up: wait again
          return;
        }
        h(link_lost_errno(err) ? make_error_code(TransportErrc::kLinkLost) : errno_code(err), tf);
        return;
      }
      if (n == 0 && eof_is_link_loss_) {
        h(make_error_code(TransportErrc::kLinkLost), tf);
        return;
      }
      if (n != static_cast<ssize_t>(sizeof(::can_frame)) || (msg.msg_flags & MSG_TRUNC)) {
        ++malformed_;  // CAN FD or garbage record: skip it, keep reading
        continue;
      }
      ::can_frame cf;
      std::memcpy(&cf, buf, sizeof cf);
      tf.frame = from_can_frame(cf);
      tf.received = std::chrono::steady_clock::now();
      for (::cmsghdr* c = CMSG_FIRSTHDR(&msg); c != nullptr; c = CMSG_NXTHDR(&msg, c)) {
        if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SO_TIMESTAMP) {
          ::timeval tv;
          std::memcpy(&tv, CMSG_DATA(c), sizeof tv);
          tf.kernel_time = std::chrono::system_clock::time_point(
              std::chrono::duration_cast<std::chrono::system_clock::duration>(
                  std::chrono::seconds(tv.tv_sec) + std::chrono::microseconds(tv.tv_usec)));
          tf.has_kernel_time = true;
        }
      }
      h({}, tf);
      return;
    }
  }

  void drain() {
    while (!queue_.empty()) {
      if (!sd_.is_open()) {
        fail_all(make_error_code(TransportErrc::kNotOpen));
        return;
      }
      Pending& p = queue_.front();
      const ssize_t n =
          ::send(sd_.native_handle(), &p.frame, sizeof p.frame, MSG_DONTWAIT | MSG_NOSIGNAL);
      if (n < 0 && errno == EINTR) continue;
      if (n < 0 && errno == EAGAIN) {
        sd_.async_wait(asio::posix::stream_descriptor::wait_write,
                       [self = shared_from_this()](const boost::system::error_code& ec) {
                         if (ec) {
                           self->fail_all(ec);
                           return;
                         }
                         self->drain();
                       });
        return;
      }
      std::error_code result;
      if (n < 0) {
        const int err = errno;
        result = link_lost_errno(err) ? make_error_code(TransportErrc::kLinkLost) : errno_code(err);
      } else if (n != static_cast<ssize_t>(sizeof p.frame)) {
        result = std::make_error_code(std::errc::message_size);
      }
      auto handler = std::move(p.handler);
      queue_.pop_front();
      if (handler) handler(result);
    }
    writing_ = false;
  }

  void fail_all(std::error_code ec) {
    while (!queue_.empty()) {
      auto handler = std::move(queue_.front().handler);
      queue_.pop_front();
      if (handler) handler(ec);
    }
    writing_ = false;
  }

  asio::posix::stream_descriptor sd_;
  std::string name_;
  bool eof_is_link_loss_;
  std::deque<Pending> queue_;
  bool writing_ = false;
  std::uint64_t malformed_ = 0;
};

class FdCanChannel final : public CanChannel {
 public:
  FdCanChannel(asio::io_context& io, int fd, std::string name, bool eof_is_link_loss)
      : core_(std::make_shared<Core>(io, fd, std::move(name), eof_is_link_loss)) {}
  ~FdCanChannel() override { core_->close(); }

  void async_read(ReadHandler handler) override { core_->async_read(std::move(handler)); }
  void async_write(const Frame& frame, WriteHandler handler) override {
    core_->async_write(frame, std::move(handler));
  }
  std::error_code try_write(const Frame& frame) noexcept override {
    return core_->try_write(frame);
  }
  void close() noexcept override { core_->close(); }
  bool is_open() const noexcept override { return core_->is_open(); }
  std::string name() const override { return core_->name(); }
  std::uint64_t malformed_records() const noexcept override { return core_->malformed(); }

 private:
  std::shared_ptr<Core> core_;
};

[[noreturn]] void throw_errno(int err, const std::string& what) {
  throw std::system_error(err, std::generic_category(), what);
}

void enable_timestamps(int fd) {
  const int on = 1;
  (void)::setsockopt(fd, SOL_SOCKET, SO_TIMESTAMP, &on, sizeof on);  // best effort
}

}  // namespace

std::vector<CanFilter> canopen_master_filters(const std::vector<std::uint8_t>& nodes,
                                              const std::vector<std::uint32_t>& extra_ids) {
  constexpr std::uint32_t kMask = kSffMask | kEffFlag | kRtrFlag;  // standard data frames only
  std::vector<CanFilter> f;
  for (std::uint8_t n : nodes) {
    if (n < 1 || n > 127) {
      throw std::invalid_argument("CAN filters: node ID " + std::to_string(n) + " is not 1..127");
    }
    for (std::uint32_t base : {0x080u, 0x180u, 0x280u, 0x380u, 0x480u, 0x580u, 0x700u}) {
      f.push_back({base + n, kMask});
    }
  }
  for (std::uint32_t id : extra_ids) {
    if (id > kSffMask) {
      throw std::invalid_argument("CAN filters: ID " + std::to_string(id) + " is not 11-bit");
    }
    f.push_back({id, kMask});
  }
  if (f.size() > CAN_RAW_FILTER_MAX) {
    throw std::invalid_argument("CAN filters: " + std::to_string(f.size()) +
                                " filters exceed the kernel's limit of 512");
  }
  return f;
}

std::unique_ptr<CanChannel> open_socketcan(asio::io_context& io, const SocketCanConfig& config) {
  const std::string& ifname = config.interface;
  if (ifname.empty() || ifname.size() >= IFNAMSIZ) {
    throw std::invalid_argument("SocketCAN: interface name '" + ifname + "' must be 1.." +
                                std::to_string(IFNAMSIZ - 1) + " characters");
  }
  const int fd = ::socket(PF_CAN, SOCK_RAW | SOCK_NONBLOCK | SOCK_CLOEXEC, CAN_RAW);
  if (fd < 0) {
    const int err = errno;
    throw_errno(err, "SocketCAN " + ifname + ": socket(PF_CAN, SOCK_RAW, CAN_RAW) failed" +
                         (err == EAFNOSUPPORT ? " (this kernel has no CAN support)" : ""));
  }
  auto fail = [&](const std::string& what) {
    const int err = errno;
    ::close(fd);
    throw_errno(err, "SocketCAN " + ifname + ": " + what);
  };
  ::ifreq ifr{};
  std::memcpy(ifr.ifr_name, ifname.c_str(), ifname.size());
  if (::ioctl(fd, SIOCGIFINDEX, &ifr) != 0) fail("no such interface");
  if (!config.filters.empty()) {
    if (config.filters.size() > CAN_RAW_FILTER_MAX) {
      ::close(fd);
      throw std::invalid_argument("SocketCAN " + ifname + ": more than 512 filters");
    }
    std::vector<::can_filter> kf;
    kf.reserve(config.filters.size());
    for (const auto& cf : config.filters) kf.push_back({cf.id, cf.mask});
    if (::setsockopt(fd, SOL_CAN_RAW, CAN_RAW_FILTER, kf.data(),
                     static_cast<socklen_t>(kf.size() * sizeof(::can_filter))) != 0) {
      fail("setting CAN_RAW_FILTER");
    }
  }
  const ::can_err_mask_t err_mask = config.error_mask & CAN_ERR_MASK;
  if (::setsockopt(fd, SOL_CAN_RAW, CAN_RAW_ERR_FILTER, &err_mask, sizeof err_mask) != 0) {
    fail("setting CAN_RAW_ERR_FILTER");
  }
  const int own = config.receive_own_messages ? 1 : 0;
  if (::setsockopt(fd, SOL_CAN_RAW, CAN_RAW_RECV_OWN_MSGS, &own, sizeof own) != 0) {
    fail("setting CAN_RAW_RECV_OWN_MSGS");
  }
  enable_timestamps(fd);
  ::sockaddr_can addr{};
  addr.can_family = AF_CAN;
  addr.can_ifindex = ifr.ifr_ifindex;
  if (::bind(fd, reinterpret_cast<::sockaddr*>(&addr), sizeof addr) != 0) fail("bind failed");
  return std::make_unique<FdCanChannel>(io, fd, ifname, /*eof_is_link_loss=*/false);
}

std::unique_ptr<CanChannel> connect_seqpacket(asio::io_context& io, const std::string& path) {
  ::sockaddr_un addr{};
  if (path.empty() || path.size() >= sizeof addr.sun_path) {
    throw std::invalid_argument("CAN bus socket: path '" + path + "' is empty or too long");
  }
  const int fd = ::socket(AF_UNIX, SOCK_SEQPACKET | SOCK_CLOEXEC, 0);
  if (fd < 0) throw_errno(errno, "CAN bus socket " + path + ": socket failed");
  addr.sun_family = AF_UNIX;
  std::memcpy(addr.sun_path, path.c_str(), path.size());
  if (::connect(fd, reinterpret_cast<::sockaddr*>(&addr), sizeof addr) != 0) {
    const int err = errno;
    ::close(fd);
    throw_errno(err, "CAN bus socket " + path + ": connect failed (is the bus hub running?)");
  }
  return adopt_seqpacket(io, fd, "unix:" + path);
}

std::unique_ptr<CanChannel> adopt_seqpacket(asio::io_context& io, int fd, const std::string& name) {
  const int flags = ::fcntl(fd, F_GETFL);
  if (flags < 0 || ::fcntl(fd, F_SETFL, flags | O_NONBLOCK) != 0) {
    const int err = errno;
    ::close(fd);
    throw_errno(err, "CAN bus socket " + name + ": cannot make it non-blocking");
  }
  enable_timestamps(fd);
  return std::make_unique<FdCanChannel>(io, fd, name, /*eof_is_link_loss=*/true);
}

std::unique_ptr<CanChannel> open_can_channel(asio::io_context& io, const std::string& spec,
                                             const SocketCanConfig& socketcan) {
  constexpr std::string_view kUnix = "unix:";
  if (spec.rfind(kUnix, 0) == 0) return connect_seqpacket(io, spec.substr(kUnix.size()));
  SocketCanConfig c = socketcan;
  c.interface = spec;
  return open_socketcan(io, c);
}

}  // namespace contourd::drivers::can
