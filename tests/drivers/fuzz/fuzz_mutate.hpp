#pragma once
// Mutations for replaying fuzz targets under GoogleTest without libFuzzer: bit flips, byte
// insertions, deletions, truncations and overwrites, from a seeded generator.

#include <cstdint>
#include <random>
#include <vector>

namespace contourd::fuzz {

using Bytes = std::vector<std::uint8_t>;

inline Bytes mutate(Bytes b, std::mt19937& rng) {
  const int edits = 1 + static_cast<int>(rng() % 6);
  for (int i = 0; i < edits; ++i) {
    switch (rng() % 5) {
      case 0:
        if (!b.empty()) b[rng() % b.size()] ^= static_cast<std::uint8_t>(1u << (rng() % 8));
        break;
      case 1:
        b.insert(b.begin() + static_cast<std::ptrdiff_t>(b.empty() ? 0 : rng() % b.size()),
                 static_cast<std::uint8_t>(rng()));
        break;
      case 2:
        if (!b.empty()) b.erase(b.begin() + static_cast<std::ptrdiff_t>(rng() % b.size()));
        break;
      case 3:
        if (!b.empty()) b.resize(rng() % b.size());
        break;
      default:
        if (!b.empty()) b[rng() % b.size()] = static_cast<std::uint8_t>(rng());
        break;
    }
  }
  return b;
}

}  // namespace contourd::fuzz
