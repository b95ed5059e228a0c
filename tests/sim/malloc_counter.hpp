#pragma once
// Counts heap allocations, ODE's too (it calls malloc from libode.so: the executable's malloc
// interposes), so a test can assert that a path makes none: g_allocations. glibc only; not under
// sanitizers, which bring their own allocator. It defines malloc, calloc and realloc: include it
// from one source file of a test binary only.
#include <atomic>
#include <cstddef>

#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
#define CONTOURD_COUNT_MALLOC 0
#else
#define CONTOURD_COUNT_MALLOC 1
#endif
namespace {
std::atomic<long> g_allocations{0};
}
#if CONTOURD_COUNT_MALLOC
extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* malloc(std::size_t n) {
  g_allocations.fetch_add(1, std::memory_order_relaxed);
  return __libc_malloc(n);
}
void* calloc(std::size_t n, std::size_t m) {
  g_allocations.fetch_add(1, std::memory_order_relaxed);
  return __libc_calloc(n, m);
}
void* realloc(void* p, std::size_t n) {
  g_allocations.fetch_add(1, std::memory_order_relaxed);
  return __libc_realloc(p, n);
}
}
#endif
