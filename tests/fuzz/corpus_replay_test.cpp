// Replays the fuzz targets of tests/fuzz (and the CANopen device side of tests/drivers/fuzz)
// under GoogleTest, without libFuzzer: every file of the target's corpus (tests/fuzz/corpus/
// <target>/), then seeded mutations and splices of them. A violated invariant aborts the
// binary, which fails the test; each test also checks that the valid seeds reach the accepting
// paths, not only the rejecting ones.

#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <random>
#include <string>
#include <vector>

#include "fuzz_mutate.hpp"
#include "fuzz_target.hpp"

namespace fs = std::filesystem;
using contourd::fuzz::Bytes;

namespace {

using Target = int (*)(const std::uint8_t*, std::size_t);

std::vector<Bytes> corpus(const std::string& target) {
  const fs::path dir = fs::path(CONTOURD_FUZZ_CORPUS_DIR) / target;
  std::vector<fs::path> files;
  for (const auto& e : fs::directory_iterator(dir))
    if (e.is_regular_file()) files.push_back(e.path());
  std::sort(files.begin(), files.end());
  std::vector<Bytes> out;
  for (const auto& f : files) {
    std::ifstream in(f, std::ios::binary);
    out.emplace_back(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  }
  return out;
}

void run(Target t, const Bytes& b) { t(b.empty() ? nullptr : b.data(), b.size()); }

/// Every seed as it is, then `runs` inputs: a seed mutated, or two spliced and mutated.
void replay(Target t, const std::vector<Bytes>& seeds, std::uint32_t seed, int runs) {
  std::mt19937 rng(seed);
  for (int i = 0; i < runs; ++i) {
    Bytes in = seeds[rng() % seeds.size()];
    if (i % 3 == 0) {
      const Bytes& other = seeds[rng() % seeds.size()];
      in.resize(rng() % (in.size() + 1));
      in.insert(in.end(), other.begin() + static_cast<std::ptrdiff_t>(rng() % (other.size() + 1)),
                other.end());
    }
    run(t, contourd::fuzz::mutate(std::move(in), rng));
  }
  run(t, {});
}

void seeds_only(Target t, const std::vector<Bytes>& seeds) {
  for (const auto& s : seeds) run(t, s);
}

}  // namespace

TEST(FuzzCorpus, ApiSessionAnswersEveryRequestFrameOnceAndInOrder) {
  const auto seeds = corpus("api_session");
  ASSERT_GE(seeds.size(), 5u);
  seeds_only(contourd_fuzz_api_session, seeds);
  const auto& st = contourd_fuzz_stats();
  EXPECT_GE(st.api_requests, 30u);
  EXPECT_GE(st.api_answers_not_errors, 10u) << "status, lease, lists and config are answered";
  replay(contourd_fuzz_api_session, seeds, 16, 1500);
}

TEST(FuzzCorpus, ConfigReaderAcceptsOrNamesTheFileAndItsOutputReadsBack) {
  const auto seeds = corpus("config_toml");
  ASSERT_GE(seeds.size(), 5u);
  seeds_only(contourd_fuzz_config_toml, seeds);
  EXPECT_GE(contourd_fuzz_stats().configs_accepted, 3u)
      << "the shipped file, the CAN/ATI one and the empty one are valid";
  replay(contourd_fuzz_config_toml, seeds, 8, 1500);
}

TEST(FuzzCorpus, PartReaderAcceptsOnlyPlacedSimplePolygons) {
  const auto seeds = corpus("part_file");
  ASSERT_GE(seeds.size(), 5u);
  seeds_only(contourd_fuzz_part_file, seeds);
  EXPECT_GE(contourd_fuzz_stats().parts_accepted, 5u);
  replay(contourd_fuzz_part_file, seeds, 60, 4000);
}

TEST(FuzzCorpus, CellReaderAcceptsOrNamesTheFile) {
  const auto seeds = corpus("cell_file");
  ASSERT_GE(seeds.size(), 4u);
  seeds_only(contourd_fuzz_cell_file, seeds);
  EXPECT_GE(contourd_fuzz_stats().cells_accepted, 3u) << "nominal, typical and worn";
  replay(contourd_fuzz_cell_file, seeds, 5, 4000);
}

TEST(FuzzCorpus, UrdfReaderAcceptsOnlyRevoluteChainsWithLimits) {
  const auto seeds = corpus("urdf");
  ASSERT_GE(seeds.size(), 3u);
  seeds_only(contourd_fuzz_urdf, seeds);
  EXPECT_GE(contourd_fuzz_stats().urdf_accepted, 2u) << "arm5 and the two-joint arm";
  replay(contourd_fuzz_urdf, seeds, 5, 2000);
}

TEST(FuzzCorpus, CanopenDeviceSideAnswersEachSdoRequestOnce) {
  const auto seeds = corpus("canopen_slave");
  ASSERT_GE(seeds.size(), 4u);
  seeds_only(contourd_fuzz_canopen_slave, seeds);
  const auto& st = contourd_fuzz_stats();
  EXPECT_GE(st.sdo_served, 25u);
  EXPECT_GE(st.rpdos, 2u);
  EXPECT_GE(st.tpdos, 2u);
  replay(contourd_fuzz_canopen_slave, seeds, 301, 20000);
}
