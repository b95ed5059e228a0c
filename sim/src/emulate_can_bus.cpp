// The emulated CAN bus (a hub over a Unix SOCK_SEQPACKET socket, the bus faults and the paced
// wire) and the ATI Net F/T box on it.
#include <linux/can/error.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <stdexcept>

#include "contourd/drivers/can/error_frame.hpp"
#include "emulate_can.hpp"

namespace contourd::sim::detail {

// ---- ATI Net F/T, short format
// -------------------------------------------------------------------

std::array<double, 6> AtiServer::raw() const noexcept {
  const auto& r = reading_;
  return {r.fx_n + offset_[0], r.fy_n + offset_[1], r.fz_n + offset_[2], r.tx_nm, r.ty_nm, r.tz_nm};
}

drivers::ati::ShortSample AtiServer::current() const noexcept {
  drivers::ati::ShortSample s;
  const auto v = raw();
  for (std::size_t i = 0; i < 6; ++i) {
    const double c = (v[i] - bias_[i]) * (i < 3 ? cpf_ : cpt_);
    s.counts[i] = static_cast<std::int16_t>(
        std::clamp<long>(std::lround(std::clamp(c, -1e6, 1e6)), -32767L, 32767L));
  }
  s.status = status_;
  s.sample_number = sample_;
  return s;
}

void AtiServer::receive(const Frame& f, std::vector<Frame>& out) {
  if (silent_ || f.is_error() || f.is_extended() || f.is_remote() || f.id != base_ || f.len != 1)
    return;
  if (f.data[0] == drivers::ati::kRequestShort) {
    ++requests;
    const auto s = current();
    out.push_back(drivers::ati::reply1_frame(base_, s));
    out.push_back(drivers::ati::reply2_frame(base_, s));
  } else if (f.data[0] == drivers::ati::kBias) {
    ++biases;
    bias_ = raw();
  }
}

// ---- the hub
// -------------------------------------------------------------------------------------

CanHub::CanHub(std::string path) : path_(std::move(path)) {
  ::sockaddr_un addr{};
  addr.sun_family = AF_UNIX;
  if (path_.empty() || path_.size() >= sizeof(addr.sun_path)) {
    throw std::runtime_error("CAN bus emulator: socket path '" + path_ +
                             "' is empty or longer than " +
                             std::to_string(sizeof(addr.sun_path) - 1) + " bytes");
  }
  std::memcpy(addr.sun_path, path_.c_str(), path_.size() + 1);
  struct stat st {};
  if (::lstat(path_.c_str(), &st) == 0 && S_ISSOCK(st.st_mode)) ::unlink(path_.c_str());  // stale
  listen_fd_ = ::socket(AF_UNIX, SOCK_SEQPACKET | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
  if (listen_fd_ < 0)
    throw std::runtime_error(std::string("CAN bus emulator: socket: ") + std::strerror(errno));
  if (::bind(listen_fd_, reinterpret_cast<const ::sockaddr*>(&addr), sizeof addr) != 0 ||
      ::listen(listen_fd_, 16) != 0) {
    const std::string err = std::strerror(errno);
    ::close(listen_fd_);
    listen_fd_ = -1;
    throw std::runtime_error("CAN bus emulator: cannot listen at " + path_ + ": " + err);
  }
}

CanHub::~CanHub() {
  for (auto& p : peers_) ::close(p.fd);
  if (listen_fd_ >= 0) {
    ::close(listen_fd_);
    ::unlink(path_.c_str());
  }
}

void CanHub::add_poll_fds(std::vector<pollfd>& fds) const {
  fds.push_back({listen_fd_, POLLIN, 0});
  for (const auto& p : peers_) {
    fds.push_back(
        {p.fd, static_cast<short>((p.paused ? 0 : POLLIN) | (p.queue.empty() ? 0 : POLLOUT)), 0});
  }
}

bool CanHub::write_one(Peer& p, const ::can_frame& cf) {
  const ssize_t w = ::send(p.fd, &cf, sizeof cf, MSG_DONTWAIT | MSG_NOSIGNAL);
  if (w == static_cast<ssize_t>(sizeof cf)) {
    ++deliveries;
    return true;
  }
  if (w < 0 && (errno == EAGAIN || errno == EWOULDBLOCK || errno == ENOBUFS)) return false;
  p.dead = true;  // EPIPE, ECONNRESET: the peer is gone
  return true;
}

void CanHub::set_paused(int key, bool paused) noexcept {
  for (auto& p : peers_) {
    if (p.key == key) p.paused = paused;
  }
}

void CanHub::send_all(const Frame& f, int except) {
  const ::can_frame cf = drivers::can::to_can_frame(f);
  for (auto& p : peers_) {
    if (p.key == except || p.dead) continue;
    if (p.queue.empty() && write_one(p, cf)) continue;
    if (p.queue.size() >= kMaxQueued) {
      p.queue.pop_front();
      ++overruns;
    }
    p.queue.push_back(cf);
  }
}

void CanHub::service(std::span<const pollfd> fds, std::vector<std::pair<Frame, int>>& in) {
  const std::size_t polled = fds.empty() ? 0 : std::min(fds.size() - 1, peers_.size());
  for (std::size_t j = 0; j < polled; ++j) {
    Peer& p = peers_[j];
    const short rev = fds[1 + j].revents;
    if (rev & POLLIN) {
      for (;;) {
        std::array<std::uint8_t, 128> buf{};
        const ssize_t n = ::recv(p.fd, buf.data(), buf.size(), MSG_DONTWAIT);
        if (n == 0) {
          p.dead = true;
          break;
        }
        if (n < 0) {
          if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR) p.dead = true;
          break;
        }
        if (n != static_cast<ssize_t>(sizeof(::can_frame))) {
          ++bad_records;
          continue;
        }
        ::can_frame cf{};
        std::memcpy(&cf, buf.data(), sizeof cf);
        ++frames_in;
        in.emplace_back(drivers::can::from_can_frame(cf), p.key);
      }
    } else if (rev & (POLLHUP | POLLERR | POLLNVAL)) {
      p.dead = true;
    }
    if ((rev & POLLOUT) && !p.dead) {
      while (!p.queue.empty() && write_one(p, p.queue.front())) p.queue.pop_front();
    }
  }
  if (!fds.empty() && (fds[0].revents & POLLIN)) {
    for (;;) {
      const int fd = ::accept4(listen_fd_, nullptr, nullptr, SOCK_NONBLOCK | SOCK_CLOEXEC);
      if (fd < 0) break;
      const int sndbuf = 1 << 20;
      ::setsockopt(fd, SOL_SOCKET, SO_SNDBUF, &sndbuf, sizeof sndbuf);
      Peer p;
      p.fd = fd;
      p.key = next_key_++;
      peers_.push_back(std::move(p));
      ++accepted;
    }
  }
  reap();
}

void CanHub::reap() {
  for (std::size_t i = peers_.size(); i-- > 0;) {
    if (!peers_[i].dead) continue;
    ::close(peers_[i].fd);
    peers_.erase(peers_.begin() + static_cast<std::ptrdiff_t>(i));
  }
}

// ---- the bus: faults and the paced wire ------------------------------------------------------

int frame_bits(const Frame& f) noexcept {
  const int n = f.is_remote() ? 0 : std::min<int>(f.len, 8);
  return f.is_extended() ? 67 + 8 * n + (54 + 8 * n - 1) / 4 : 47 + 8 * n + (34 + 8 * n - 1) / 4;
}

std::uint32_t arbitration_key(const Frame& f) noexcept {
  return f.is_extended() ? ((f.arbitration_id() >> 18) << 1) | 1U : f.arbitration_id() << 1;
}

CanBus::CanBus(std::string path, std::uint32_t bitrate, CanopenServer* canopen, AtiServer* ati,
               std::mt19937_64& rng, std::function<void(const std::string&)> log)
    : hub_(std::move(path)), canopen_(canopen), ati_(ati), rng_(rng), log_(std::move(log)) {
  if (bitrate > 0) bit_s_ = 1.0 / bitrate;
}

void CanBus::start_bus_off(double now_s, double s) {
  if (!bus_off_) hub_.send_all(drivers::can::make_error_frame(CAN_ERR_BUSOFF));
  bus_off_ = true;
  bus_off_until_s_ = now_s + s;
  if (log_) log_("CAN bus off for " + std::to_string(s) + " s");
}

void CanBus::end_bus_off() {
  bus_off_ = false;
  hub_.send_all(drivers::can::make_error_frame(CAN_ERR_RESTARTED));
  if (log_) log_("CAN bus restarted");
}

void CanBus::end_bus_off_if_due(double now_s) {
  if (bus_off_ && now_s >= bus_off_until_s_) end_bus_off();
}

bool CanBus::lost() noexcept {
  if (bus_off_) return true;
  if (drop_p_ <= 0.0) return false;
  std::uniform_real_distribution<double> u(0.0, 1.0);
  return u(rng_) < drop_p_;
}

void CanBus::deliver(const Frame& f, int from, double now_s) {
  if (lost()) {
    ++dropped;
    return;
  }
  if (from == 0) {
    hub_.send_all(f);
    return;
  }
  hub_.send_all(f, from);
  if (canopen_) canopen_->receive(f, now_s, node_out_);
  if (ati_) ati_->receive(f, node_out_);
}

void CanBus::emit(double t_s) {
  for (const auto& f : node_out_) {
    ++frames_out;
    if (paced())
      queue_.push_back({f, 0, t_s});
    else
      deliver(f, 0, t_s);
  }
  node_out_.clear();
}

void CanBus::from_peer(const Frame& f, int key, double now_s) {
  if (f.is_error()) return;  // a controller does not transmit error frames
  if (paced()) {
    queue_.push_back({f, key, now_s});
    pace_peer(key);
  } else {
    deliver(f, key, now_s);
  }
}

void CanBus::pace_peer(int key) {
  std::size_t waiting = 0;
  for (const auto& b : queue_) waiting += b.from == key;
  hub_.set_paused(key, waiting >= kTxQueueFrames);
}

double CanBus::pump(double now_s) {
  for (;;) {
    if (on_wire_) {
      if (wire_done_s_ > now_s) return wire_done_s_;
      on_wire_ = false;
      bus_free_s_ = wire_done_s_;
      deliver(wire_.f, wire_.from, now_s);
      emit(wire_done_s_);  // the nodes answer when the frame has arrived
    }
    if (queue_.empty()) return 1e300;
    double first_s = queue_.front().t_s;
    for (const auto& b : queue_) first_s = std::min(first_s, b.t_s);
    const double start_s = std::max(bus_free_s_, first_s);
    std::size_t pick = queue_.size();
    for (std::size_t i = 0; i < queue_.size(); ++i) {
      if (queue_[i].t_s > start_s) continue;
      if (pick == queue_.size() || arbitration_key(queue_[i].f) < arbitration_key(queue_[pick].f)) {
        pick = i;
      }
    }
    wire_ = queue_[pick];
    queue_.erase(queue_.begin() + static_cast<std::ptrdiff_t>(pick));
    if (wire_.from != 0) pace_peer(wire_.from);
    on_wire_ = true;
    const double d = frame_bits(wire_.f) * bit_s_;
    wire_done_s_ = start_s + d;
    busy_s += d;
  }
}

}  // namespace contourd::sim::detail
