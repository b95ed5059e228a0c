// visit_params: the one by-name list of TrackerParams covers every field, once, in order.
#include <gtest/gtest.h>

#include <cstddef>
#include <cstring>
#include <set>
#include <string>
#include <type_traits>
#include <utility>

#include "contourd/tracker/params_visit.hpp"

using contourd::tracker::TrackerParams;
using contourd::tracker::visit_params;

namespace {

// Converts to any field type, so that T{AnyField{}, ...} compiles for as many initialisers as
// the aggregate T has fields and no more: that counts the fields without naming them.
struct AnyField {
  template <typename U>
  constexpr operator U() const noexcept;  // declared only: used in unevaluated contexts
};

template <typename T, std::size_t... I>
constexpr bool brace_initialisable(std::index_sequence<I...>) {
  return requires { T{(static_cast<void>(I), AnyField{})...}; };
}

template <typename T, std::size_t N = 0>
constexpr std::size_t aggregate_field_count() {
  if constexpr (brace_initialisable<T>(std::make_index_sequence<N + 1>{}))
    return aggregate_field_count<T, N + 1>();
  else
    return N;
}

constexpr std::size_t visited_field_count() {
  const TrackerParams p{};
  std::size_t n = 0;
  visit_params(p, [&](const char*, const auto&) { ++n; });
  return n;
}

TEST(ParamsVisit, ListsEveryFieldButModeAndDirection) {
  static_assert(std::is_aggregate_v<TrackerParams>);
  // mode and direction are set by their own request fields, not by number.
  EXPECT_EQ(visited_field_count() + 2, aggregate_field_count<TrackerParams>());
}

TEST(ParamsVisit, ListsEachNameOnceWithItsUnitSuffixAsTheFieldIsNamed) {
  std::set<std::string> names;
  const TrackerParams p;
  visit_params(p, [&](const char* name, const auto&) {
    EXPECT_TRUE(names.insert(name).second) << name << " listed twice";
  });
  EXPECT_EQ(names.size(), visited_field_count());
  EXPECT_TRUE(names.count("step_m"));
  EXPECT_TRUE(names.count("f_touch_n"));
  EXPECT_TRUE(names.count("estimate_friction"));
  EXPECT_FALSE(names.count("mode"));
  EXPECT_FALSE(names.count("direction"));
}

// Every visited field is written through the visitor with a value of its own; read back, each
// still holds its own value (no two names share a field) and the struct's fields hold them.
TEST(ParamsVisit, ReachesEachFieldThroughItsName) {
  TrackerParams p;
  int k = 0;
  visit_params(p, [&](const char*, auto& field) {
    using Field = std::remove_reference_t<decltype(field)>;
    ++k;
    if constexpr (std::is_same_v<Field, bool>)
      field = !field;
    else
      field = static_cast<Field>(1000 + k);
  });
  const TrackerParams defaults;
  k = 0;
  visit_params(p, [&](const char* name, const auto& field) {
    using Field = std::remove_cvref_t<decltype(field)>;
    ++k;
    if constexpr (!std::is_same_v<Field, bool>) {
      EXPECT_EQ(field, static_cast<Field>(1000 + k)) << name;
    }
  });
  EXPECT_EQ(p.step_m, 1000.0 + 18);  // the 18th field in declaration order
  EXPECT_EQ(p.bias_samples, 1007);   // the 7th
  EXPECT_NE(p.estimate_friction, defaults.estimate_friction);
  EXPECT_EQ(p.mode, defaults.mode);
  EXPECT_EQ(p.direction, defaults.direction);
}

TEST(ParamsVisit, GivesConstFieldsForAConstStruct) {
  const TrackerParams p;
  visit_params(p, [](const char*, auto& field) {
    static_assert(std::is_const_v<std::remove_reference_t<decltype(field)>>);
  });
}

}  // namespace
