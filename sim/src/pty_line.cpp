#include "pty_line.hpp"

#include <fcntl.h>
#include <pty.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <termios.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <stdexcept>
#include <string_view>

namespace contourd::sim::detail {

namespace {

constexpr std::string_view kUnixPrefix = "unix:";

}  // namespace

bool SerialLine::on_socket() const { return link_path.rfind(kUnixPrefix, 0) == 0; }

void SerialLine::create() {
  if (on_socket()) {
    const std::string path = link_path.substr(kUnixPrefix.size());
    ::sockaddr_un addr{};
    if (path.empty() || path.size() >= sizeof addr.sun_path) {
      throw std::runtime_error(what + ": socket path '" + path +
                               "' is empty or longer than 107 bytes");
    }
    addr.sun_family = AF_UNIX;
    std::memcpy(addr.sun_path, path.c_str(), path.size() + 1);
    listener = ::socket(AF_UNIX, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
    if (listener < 0) throw std::runtime_error(what + ": socket failed: " + std::strerror(errno));
    ::unlink(path.c_str());  // a socket left by an emulator that was killed
    if (::bind(listener, reinterpret_cast<const ::sockaddr*>(&addr), sizeof addr) != 0 ||
        ::listen(listener, 4) != 0) {
      const std::string err = std::strerror(errno);
      destroy();
      throw std::runtime_error(what + ": cannot listen on " + path + ": " + err);
    }
    slave_name = link_path;
    down = false;
    out.clear();
    return;
  }
  char name[256] = {};
  if (::openpty(&master, &slave, name, nullptr, nullptr) != 0) {
    throw std::runtime_error(what + ": openpty failed: " + std::strerror(errno));
  }
  slave_name = name;
  ::termios t{};
  ::tcgetattr(slave, &t);
  ::cfmakeraw(&t);
  ::tcsetattr(slave, TCSANOW, &t);
  ::fcntl(master, F_SETFL, ::fcntl(master, F_GETFL) | O_NONBLOCK);
  ::fcntl(master, F_SETFD, FD_CLOEXEC);
  ::fcntl(slave, F_SETFD, FD_CLOEXEC);
  // Point the link at the new slave atomically (a driver reconnecting never sees it missing
  // once it has come back).
  const std::string tmp = link_path + ".tmp" + std::to_string(::getpid());
  ::unlink(tmp.c_str());
  if (::symlink(slave_name.c_str(), tmp.c_str()) != 0 ||
      ::rename(tmp.c_str(), link_path.c_str()) != 0) {
    const std::string err = std::strerror(errno);
    destroy();
    throw std::runtime_error(what + ": cannot link " + link_path + " -> " + slave_name + ": " +
                             err);
  }
  down = false;
  out.clear();
}

void SerialLine::destroy() noexcept {
  if (master >= 0) ::close(master);
  if (slave >= 0) ::close(slave);
  if (listener >= 0) ::close(listener);
  master = slave = listener = -1;
  queued.clear();
  line_free_s = 0.0;
  if (on_socket()) {
    ::unlink(link_path.substr(kUnixPrefix.size()).c_str());
  } else if (!link_path.empty()) {
    namespace fs = std::filesystem;
    std::error_code ec;
    if (fs::is_symlink(fs::symlink_status(link_path, ec))) fs::remove(link_path, ec);
  }
}

void SerialLine::accept_peer() noexcept {
  if (listener < 0) return;
  for (;;) {
    const int fd = ::accept4(listener, nullptr, nullptr, SOCK_NONBLOCK | SOCK_CLOEXEC);
    if (fd < 0) return;  // EAGAIN: no more waiting
    drop_peer();
    master = fd;
  }
}

void SerialLine::drop_peer() noexcept {
  if (!on_socket()) return;
  if (master >= 0) ::close(master);
  master = -1;
  queued.clear();
  line_free_s = 0.0;
}

void SerialLine::transmit(std::vector<std::uint8_t>& bytes, std::mt19937_64& rng) {
  if (master < 0) {
    bytes.clear();
    return;
  }
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::size_t k = 0;
  for (const auto b : bytes) {
    if (drop_p > 0.0 && u(rng) < drop_p) continue;
    std::uint8_t v = b;
    if (corrupt_p > 0.0 && u(rng) < corrupt_p) v ^= static_cast<std::uint8_t>(1u << (rng() % 8));
    bytes[k++] = v;
  }
  bytes.resize(k);
  std::size_t off = 0;
  while (off < bytes.size()) {
    // MSG_NOSIGNAL: a driver that closed its end is a lost byte, not a SIGPIPE.
    const ssize_t w = listener >= 0
                          ? ::send(master, bytes.data() + off, bytes.size() - off, MSG_NOSIGNAL)
                          : ::write(master, bytes.data() + off, bytes.size() - off);
    if (w <= 0) break;  // EAGAIN: nobody drains the line, the rest is lost as on a wire
    off += static_cast<std::size_t>(w);
  }
  bytes.clear();
}

void SerialLine::send(double now_s, double delay_s, std::mt19937_64& rng) {
  if (out.empty()) return;
  if (byte_s <= 0.0) {
    transmit(out, rng);
    return;
  }
  const double done_s =
      std::max(now_s, line_free_s) + delay_s + static_cast<double>(out.size()) * byte_s;
  line_free_s = done_s;
  queued.emplace_back(done_s, std::move(out));
  out.clear();
}

void SerialLine::transmit_due(double now_s, std::mt19937_64& rng) {
  while (!queued.empty() && queued.front().first <= now_s) {
    transmit(queued.front().second, rng);
    queued.pop_front();
  }
}

void SerialLine::occupy(double now_s, std::size_t bytes) noexcept {
  if (byte_s > 0.0) {
    line_free_s = std::max(now_s, line_free_s) + static_cast<double>(bytes) * byte_s;
  }
}

}  // namespace contourd::sim::detail
