// Counts every heap allocation of a test program (all threads, malloc and
// all its relatives, so operator new and Eigen's aligned allocator too).
//
// Include from exactly one translation unit of a test executable: it
// defines the allocator entry points. Under AddressSanitizer the sanitizer
// owns malloc, so the count comes from its allocation hook instead.
#ifndef SEPADJ_TESTS_SUPPORT_ALLOCATION_COUNTER_H_
#define SEPADJ_TESTS_SUPPORT_ALLOCATION_COUNTER_H_

#include <atomic>
#include <cstddef>

#include "tests/support/sanitizer.h"

#if defined(SEPADJ_ASAN)
// From the sanitizer runtime (sanitizer/allocator_interface.h, which GCC's
// Debian packages do not install).
extern "C" int __sanitizer_install_malloc_and_free_hooks(void (*malloc_hook)(const volatile void*,
                                                                             std::size_t),
                                                         void (*free_hook)(const volatile void*));
#endif

namespace sepadj::test_support {

inline std::atomic<long> g_allocations{0};
inline std::atomic<bool> g_counting{false};

// This thread's share of the count.
inline thread_local long t_allocations = 0;

inline void CountAllocation() {
  if (g_counting.load(std::memory_order_relaxed)) {
    g_allocations.fetch_add(1, std::memory_order_relaxed);
    ++t_allocations;
  }
}

// Heap allocations the calling thread made while counting was on.
inline long ThreadAllocations() { return t_allocations; }

// Heap allocations made while it lives.
class AllocationScope {
 public:
  AllocationScope() : start_(g_allocations.load()) { g_counting.store(true); }
  ~AllocationScope() { g_counting.store(false); }
  AllocationScope(const AllocationScope&) = delete;
  AllocationScope& operator=(const AllocationScope&) = delete;
  long count() const { return g_allocations.load() - start_; }

 private:
  long start_;
};

}  // namespace sepadj::test_support

#if defined(SEPADJ_ASAN)
namespace {
void OnMalloc(const volatile void*, std::size_t) { sepadj::test_support::CountAllocation(); }
void OnFree(const volatile void*) {}
[[maybe_unused]] const int kHooksInstalled =
    __sanitizer_install_malloc_and_free_hooks(OnMalloc, OnFree);
}  // namespace
#else
extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* __libc_memalign(std::size_t, std::size_t);
void __libc_free(void*);

void* malloc(std::size_t n) {
  sepadj::test_support::CountAllocation();
  return __libc_malloc(n);
}
void* calloc(std::size_t n, std::size_t s) {
  sepadj::test_support::CountAllocation();
  return __libc_calloc(n, s);
}
void* realloc(void* p, std::size_t n) {
  sepadj::test_support::CountAllocation();
  return __libc_realloc(p, n);
}
void free(void* p) { __libc_free(p); }
void* memalign(std::size_t a, std::size_t n) {
  sepadj::test_support::CountAllocation();
  return __libc_memalign(a, n);
}
void* aligned_alloc(std::size_t a, std::size_t n) {
  sepadj::test_support::CountAllocation();
  return __libc_memalign(a, n);
}
int posix_memalign(void** p, std::size_t a, std::size_t n) {
  sepadj::test_support::CountAllocation();
  *p = __libc_memalign(a, n);
  return *p != nullptr ? 0 : 12;  // ENOMEM
}
}
#endif

#endif  // SEPADJ_TESTS_SUPPORT_ALLOCATION_COUNTER_H_
