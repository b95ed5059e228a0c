#include "contour/v1/framing.hpp"

#include <google/protobuf/message_lite.h>

namespace contourd::wire {

void append_varint32(std::string& out, std::uint32_t value) {
  while (value >= 0x80U) {
    out.push_back(static_cast<char>((value & 0x7FU) | 0x80U));
    value >>= 7;
  }
  out.push_back(static_cast<char>(value));
}

std::string encode_frame(const google::protobuf::MessageLite& m) {
  std::string out;
  const auto size = m.ByteSizeLong();
  out.reserve(size + kMaxVarint32Bytes);
  append_varint32(out, static_cast<std::uint32_t>(size));
  const std::size_t head = out.size();
  out.resize(head + size);
  m.SerializeWithCachedSizesToArray(reinterpret_cast<std::uint8_t*>(out.data() + head));
  return out;
}

void FrameDecoder::append(const char* data, std::size_t n) {
  if (pos_ > 0 && pos_ == buf_.size()) {
    buf_.clear();
    pos_ = 0;
  } else if (pos_ > 65536 && pos_ * 2 > buf_.size()) {
    buf_.erase(0, pos_);
    pos_ = 0;
  }
  buf_.append(data, n);
}

FrameDecoder::Result FrameDecoder::next() {
  frame_ = {};
  const std::size_t avail = buf_.size() - pos_;
  std::uint64_t len = 0;
  std::size_t i = 0;
  bool done = false;
  for (; i < avail && i < kMaxVarint32Bytes; ++i) {
    const auto b = static_cast<std::uint8_t>(buf_[pos_ + i]);
    len |= static_cast<std::uint64_t>(b & 0x7FU) << (7 * i);
    if ((b & 0x80U) == 0) {
      done = true;
      ++i;
      break;
    }
  }
  if (!done) {
    declared_ = 0;
    if (i >= kMaxVarint32Bytes) return Result::kBadPrefix;
    return Result::kNeedMore;
  }
  declared_ = len;
  if (len > 0xFFFFFFFFULL) return Result::kBadPrefix;
  if (len > max_) return Result::kTooLarge;
  if (avail - i < len) return Result::kNeedMore;
  frame_ = std::string_view(buf_).substr(pos_ + i, static_cast<std::size_t>(len));
  pos_ += i + static_cast<std::size_t>(len);
  declared_ = 0;
  return Result::kFrame;
}

}  // namespace contourd::wire
