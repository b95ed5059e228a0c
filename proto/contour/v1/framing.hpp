#pragma once
/// @file
/// The API's wire framing: each message is preceded by its size as a varint32 (protobuf's
/// "delimited" format). One implementation for the daemon, the C++ client, the bench and the
/// tests.

#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

namespace google::protobuf {
class MessageLite;
}

namespace contourd::wire {

/// A varint32 is at most this long.
inline constexpr std::size_t kMaxVarint32Bytes = 5;

/// Appends the varint encoding of `value` to `out`.
void append_varint32(std::string& out, std::uint32_t value);

/// `m` serialised behind its varint32 size.
std::string encode_frame(const google::protobuf::MessageLite& m);

/// Splits a byte stream into frames. Feed bytes with append(); take frames with next().
class FrameDecoder {
 public:
  enum class Result {
    kNeedMore,   ///< no complete frame buffered yet
    kFrame,      ///< `frame()` holds the next frame's payload (valid until the next call)
    kTooLarge,   ///< the size prefix exceeds the limit (`declared_size()` says what it was)
    kBadPrefix,  ///< the size prefix is not a valid varint32
  };

  explicit FrameDecoder(std::size_t max_frame_bytes) : max_(max_frame_bytes) {}

  void append(const char* data, std::size_t n);
  /// Decodes the next frame. After kTooLarge or kBadPrefix the stream cannot be resynchronised.
  Result next();
  [[nodiscard]] std::string_view frame() const noexcept { return frame_; }
  [[nodiscard]] std::uint64_t declared_size() const noexcept { return declared_; }
  /// Bytes buffered but not yet returned as frames.
  [[nodiscard]] std::size_t buffered() const noexcept { return buf_.size() - pos_; }
  /// When mid-frame: the expected payload size (0 if the prefix is incomplete).
  [[nodiscard]] std::uint64_t pending_size() const noexcept { return declared_; }

 private:
  std::size_t max_;
  std::string buf_;
  std::size_t pos_ = 0;
  std::string_view frame_;
  std::uint64_t declared_ = 0;
};

}  // namespace contourd::wire
