#pragma once
// Private to sim/: one emulated serial line, either a pseudo-terminal whose slave is linked at a
// path a driver opens as it would /dev/ttyUSB0, or (link path unix:PATH) a Unix stream socket
// listening at PATH that a driver connects with the same `unix:PATH`. A socket's bytes move in
// the writer's system call; a pty's wait for a kernel worker, which a loaded machine runs late
// (sim/README.md "Stalls"). The line carries the device's bytes through the drop and corruption
// switches and, when paced, as a half-duplex wire at a baud rate would.

#include <cstdint>
#include <deque>
#include <random>
#include <string>
#include <utility>
#include <vector>

namespace contourd::sim::detail {

struct SerialLine {
  std::string what;       ///< for messages: "arm emulator"
  std::string link_path;  ///< empty: no such line; unix:PATH: a socket at PATH
  /// The device's end: the pty master, or the socket connection (-1 while no driver is connected).
  int master = -1;
  int slave = -1;     ///< pty: the slave, held open so the line stays up between opens
  int listener = -1;  ///< socket: listening for the driver
  /// What a driver opens: the pty slave's name, or unix:PATH.
  std::string slave_name;
  bool down = false;  ///< hung up, waiting to come back
  double back_at_s = 0.0;
  double drop_p = 0.0;     ///< each byte sent is lost with this probability
  double corrupt_p = 0.0;  ///< each byte sent has one bit flipped with this probability
  /// Pacing: seconds per byte on the wire (10 bits / baud; 0 = the pty's memory speed), when the
  /// half-duplex line is free again, and replies waiting for their time.
  double byte_s = 0.0;
  double line_free_s = 0.0;
  std::deque<std::pair<double, std::vector<std::uint8_t>>> queued;
  /// What the device has to say, sent by send().
  std::vector<std::uint8_t> out;

  [[nodiscard]] bool enabled() const { return !link_path.empty(); }
  [[nodiscard]] bool on_socket() const;

  /// Opens a raw pty and points the link at its slave, or listens on the socket.
  /// @throws std::runtime_error naming the line and the path.
  void create();
  /// Closes the pty (the driver's reads fail with EIO) and removes the link, or closes the
  /// connection and the listener (the driver reads EOF) and removes the socket.
  void destroy() noexcept;
  /// Socket: takes the driver's connection; a newer one replaces the one before (the driver
  /// reconnected before this side saw the old one close).
  void accept_peer() noexcept;
  /// Socket: the driver closed its end (a read gave 0); waits for the next connection.
  void drop_peer() noexcept;

  /// Writes `bytes` to the master now, through the drop/corrupt switches; empties `bytes`.
  void transmit(std::vector<std::uint8_t>& bytes, std::mt19937_64& rng);
  /// Sends `out`: now, or (paced) when the line would have carried it, after `delay_s` (the
  /// servos' return delay).
  void send(double now_s, double delay_s, std::mt19937_64& rng);
  /// Paced: writes the replies whose time has come.
  void transmit_due(double now_s, std::mt19937_64& rng);
  /// Paced: a request of `bytes` bytes received at `now_s` occupied the line.
  void occupy(double now_s, std::size_t bytes) noexcept;
};

}  // namespace contourd::sim::detail
