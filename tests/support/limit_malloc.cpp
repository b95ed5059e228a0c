// The counting replacement of the global operator new behind limit_malloc.hpp.
// The replacement is malloc-based; GCC flags its inlined pairing with free().
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
#endif

#include "limit_malloc.hpp"

#include <sys/prctl.h>

#include <atomic>
#include <cstdlib>
#include <cstring>
#include <new>

namespace contourd::test::allocations {
namespace {

std::atomic<bool> g_armed{false};
std::atomic<long> g_count{0};
std::atomic<const char*> g_thread_name{nullptr};

bool counts_this_thread() noexcept {
  const char* wanted = g_thread_name.load(std::memory_order_relaxed);
  if (wanted == nullptr) return true;
  char name[17] = {};
  if (::prctl(PR_GET_NAME, name, 0, 0, 0) != 0) return false;
  return std::strcmp(name, wanted) == 0;
}

}  // namespace

// Called by the replaced operator new on every allocation.
void on_allocation() noexcept;

void count_only_on_threads_named(const char* thread_name) noexcept {
  g_thread_name.store(thread_name, std::memory_order_relaxed);
}
void arm() noexcept { g_armed.store(true); }
void disarm() noexcept { g_armed.store(false); }
long counted() noexcept { return g_count.load(); }
void reset(long n) noexcept { g_count.store(n); }

void on_allocation() noexcept {
  if (g_armed.load(std::memory_order_relaxed) && counts_this_thread())
    g_count.fetch_add(1, std::memory_order_relaxed);
}

}  // namespace contourd::test::allocations

void* operator new(std::size_t size) {
  contourd::test::allocations::on_allocation();
  if (void* p = std::malloc(size == 0 ? 1 : size)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t /*size*/) noexcept { std::free(p); }
