#pragma once
/// @file
/// Numbers given as text, all of the text or nothing: "12.5" is a number, "12.5mm", "" and "nan"
/// are not. Callers word their own error, since only they know which value was meant.

#include <cmath>
#include <cstdint>
#include <exception>
#include <optional>
#include <string>
#include <string_view>

namespace contourd::textparse {

/// `text` as a finite number (std::stod's syntax, leading blanks allowed); nullopt when it is not
/// one or has anything after the number.
[[nodiscard]] inline std::optional<double> finite_number(std::string_view text) {
  const std::string s(text);
  try {
    std::size_t used = 0;
    const double d = std::stod(s, &used);
    if (used != s.size() || !std::isfinite(d)) return std::nullopt;
    return d;
  } catch (const std::exception&) {
    return std::nullopt;
  }
}

/// `text` as an unsigned integer in C notation (0x8611, 0755, 33297) no larger than `max`;
/// nullopt for a sign, an empty text, anything after the number, or a value over `max`.
[[nodiscard]] inline std::optional<std::uint64_t> unsigned_number(std::string_view text,
                                                                  std::uint64_t max) {
  if (text.empty() || text.front() == '-') return std::nullopt;
  const std::string s(text);
  try {
    std::size_t used = 0;
    const unsigned long long v = std::stoull(s, &used, 0);
    if (used != s.size() || v > max) return std::nullopt;
    return v;
  } catch (const std::exception&) {
    return std::nullopt;
  }
}

}  // namespace contourd::textparse
