#pragma once
/// @file
/// A blocking client of contourd's API (proto/contour/v1/api.proto): connects over a Unix
/// socket, TCP or TLS over TCP, sends Request frames and reads ServerMessage frames, each prefixed
/// by its varint32 length. Used by contourctl and the integration tests.

#include <chrono>
#include <cstdint>
#include <deque>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>

#include "contour/v1/api.pb.h"
#include "contourd/clients/export.hpp"

namespace contourd::clients {

/// Where the daemon listens: "unix:PATH" or "tcp:HOST:PORT" (IPv6 hosts in brackets).
struct Address {
  enum class Kind { kUnix, kTcp };
  Kind kind = Kind::kUnix;
  std::string path;        ///< kUnix
  std::string host;        ///< kTcp
  std::uint16_t port = 0;  ///< kTcp
  [[nodiscard]] std::string to_string() const;
};

/// Parses "unix:PATH" or "tcp:HOST:PORT". @throws std::invalid_argument naming the text.
Address parse_address(std::string_view text);

/// The address contourctl uses without --connect: $CONTOURD_ADDR if set, else the first of the
/// daemon's default socket paths that exists ($RUNTIME_DIRECTORY/api.sock,
/// /run/contourd/api.sock, $XDG_RUNTIME_DIR/contourd/api.sock, /tmp/contourd-UID/api.sock),
/// else /run/contourd/api.sock.
std::string default_address();

/// The token in a token file: its first line without surrounding whitespace.
/// @throws std::runtime_error naming the file when it cannot be read or holds no token.
std::string read_token_file(const std::string& path);

/// TLS on a TCP connection (the daemon's [tls]). Unix sockets never use it.
struct TlsOptions {
  bool enabled = false;
  /// PEM CA certificates the daemon's certificate must chain to; empty: the system's CAs.
  std::string ca_file;
  /// A client certificate and its key (PEM), for a daemon with tls.client_ca_file; both or none.
  std::string cert_file;
  std::string key_file;
};

/// The daemon could not be reached. what(): "cannot connect to ADDR: reason".
class ConnectError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// The connection broke, timed out or carried something that is not our protocol.
class ProtocolError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// The daemon answered with an Error. what(): "CODE: message (field F)".
class ApiError : public std::runtime_error {
 public:
  explicit ApiError(contour::v1::Error error);
  [[nodiscard]] const contour::v1::Error& error() const noexcept { return error_; }
  /// The symbolic code, e.g. "NOT_FOUND".
  [[nodiscard]] std::string code_name() const;

 private:
  contour::v1::Error error_;
};

/// One connection to the daemon. Not thread-safe: one thread uses it.
class Client {
 public:
  /// Connects; over TLS when `tls.enabled` and the address is TCP (the daemon's certificate is
  /// checked against tls.ca_file and the address's host). @throws ConnectError ("cannot
  /// connect to ADDR: reason", a TLS failure or an unreadable file named); std::invalid_argument
  /// for TLS asked on a Unix socket.
  explicit Client(const Address& address, const TlsOptions& tls = {});
  ~Client();
  Client(const Client&) = delete;
  Client& operator=(const Client&) = delete;

  /// Sends `request` (its request_id is set to the next id) and returns the matching Response.
  /// Pushed status updates and events that arrive meanwhile are queued for next_push().
  /// @throws ApiError if the response carries an Error; ProtocolError if the connection
  /// breaks or no response arrives within `timeout`.
  contour::v1::Response call(contour::v1::Request request,
                             std::chrono::milliseconds timeout = std::chrono::seconds(10));

  /// As call(), but returns an Error response instead of throwing ApiError.
  contour::v1::Response call_raw(contour::v1::Request request,
                                 std::chrono::milliseconds timeout = std::chrono::seconds(10));

  /// The next pushed message (status update or event), waiting up to `timeout`; nullopt on
  /// timeout. @throws ProtocolError if the connection breaks.
  std::optional<contour::v1::ServerMessage> next_push(std::chrono::milliseconds timeout);

  /// Sends Authenticate with `token` and returns the role granted ("operator", "viewer").
  /// @throws ApiError (UNAUTHENTICATED) for a wrong token.
  std::string authenticate(std::string_view token);

  /// Sends raw bytes as they are (tests of the daemon's frame handling).
  void send_bytes(std::string_view bytes);

  /// The address connected to, as text.
  [[nodiscard]] const std::string& address() const noexcept { return address_text_; }

 private:
  struct Impl;
  // Reads one ServerMessage; nullopt on timeout.
  std::optional<contour::v1::ServerMessage> read_message(
      std::chrono::steady_clock::time_point deadline);

  std::unique_ptr<Impl> impl_;
  std::string address_text_;
  std::uint64_t next_request_id_ = 1;
  std::deque<contour::v1::ServerMessage> pushed_;
};

// ---------------------------------------------------------------------------------------------
// Conversions between the API's messages and the exports' neutral types.

/// "stepwise", "continuous" or "default".
std::string mode_name(contour::v1::TraceMode mode);
/// "cw", "ccw" or "default".
std::string direction_name(contour::v1::Direction direction);
/// "JAM", "LOST_CONTACT", ... ("NONE" for FAULT_NONE).
std::string fault_name(contour::v1::Fault fault);
/// "trace", "replay", ... (lower case, without the PHASE_ prefix).
std::string phase_name(contour::v1::Phase phase);
/// "idle", "tracing", ...
std::string activity_name(contour::v1::Activity activity);

/// Metadata of a stored contour for the exports.
ExportMeta to_export_meta(const contour::v1::ContourInfo& info);
/// One stored point for the exports.
ExportPoint to_export_point(const contour::v1::ContourPoint& point);

/// Reads a whole contour (metadata and every page of points).
/// @throws ApiError (e.g. NOT_FOUND), ProtocolError.
ExportContour fetch_contour(Client& client, std::uint64_t id);

}  // namespace contourd::clients
