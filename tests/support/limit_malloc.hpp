#pragma once
/// @file
/// Counts heap allocations, for the tests that prove a real-time path never allocates. Linking
/// contourd_test_limit_malloc replaces the global operator new of the test binary with one that
/// counts while armed (and otherwise allocates as usual).

namespace contourd::test::allocations {

/// Counts only the allocations made on threads named `thread_name` (as pthread_setname_np sets
/// it); nullptr (the default) counts them on every thread. Call it while disarmed.
void count_only_on_threads_named(const char* thread_name) noexcept;

/// Starts counting, adding to what was counted before.
void arm() noexcept;
/// Stops counting; the count stays.
void disarm() noexcept;
/// Allocations counted since the last reset().
[[nodiscard]] long counted() noexcept;
/// Sets the count to `n` (default zero).
void reset(long n = 0) noexcept;

}  // namespace contourd::test::allocations
