// The options part of a source address, "BACKEND:WHAT?key=value&flag&...":
// the pairs in order, a bare key standing for "key=1", empty items
// skipped. Shared by the backends that take options (player, synthetic).
#pragma once

#include <charconv>
#include <string>
#include <string_view>
#include <system_error>

#include "core/common/result.h"

namespace sepadj::drivers {

// Calls on_option(key, value) for each option of `query` (the text after
// '?'); stops at and returns the first error it returns.
template <class OnOption>
Status ForEachAddressOption(std::string_view query, OnOption&& on_option) {
  std::size_t start = 0;
  while (start <= query.size()) {
    const std::size_t amp = std::min(query.find('&', start), query.size());
    const std::string_view item = query.substr(start, amp - start);
    start = amp + 1;
    if (item.empty()) continue;
    const std::size_t eq = item.find('=');
    const std::string key(item.substr(0, eq));
    const std::string value = eq == std::string_view::npos ? "1" : std::string(item.substr(eq + 1));
    if (Status s = on_option(key, value); !s.ok()) return s;
  }
  return Status::Ok();
}

// `value` as a whole number text, into *out.
inline bool ParseAddressNumber(const std::string& value, double* out) {
  auto [p, ec] = std::from_chars(value.data(), value.data() + value.size(), *out);
  return ec == std::errc() && p == value.data() + value.size();
}

}  // namespace sepadj::drivers
