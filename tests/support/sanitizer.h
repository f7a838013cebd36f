// SEPADJ_ASAN: defined when the program is built with AddressSanitizer.
// GCC defines __SANITIZE_ADDRESS__ under -fsanitize=address; Clang 14 only
// answers __has_feature(address_sanitizer).
#ifndef SEPADJ_TESTS_SUPPORT_SANITIZER_H_
#define SEPADJ_TESTS_SUPPORT_SANITIZER_H_

#if defined(__SANITIZE_ADDRESS__)
#define SEPADJ_ASAN 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define SEPADJ_ASAN 1
#endif
#endif

#endif  // SEPADJ_TESTS_SUPPORT_SANITIZER_H_
