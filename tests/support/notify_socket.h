// Test helper: the NOTIFY_SOCKET of a service under test (as systemd
// gives it), and sepadjd started as systemd would start it. Not for
// production code.
#pragma once

#include <poll.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "tests/support/process.h"

namespace sepadj::testing {

class NotifySocket {
 public:
  explicit NotifySocket(const std::filesystem::path& path) : path_(path) {
    fd_ = ::socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    sockaddr_un addr{};
    addr.sun_family = AF_UNIX;
    std::snprintf(addr.sun_path, sizeof addr.sun_path, "%s", path.c_str());
    bound_ = ::bind(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0;
  }
  ~NotifySocket() { ::close(fd_); }
  bool bound() const { return bound_; }

  // Waits (at most 30 s: a bound against hanging, not a timing check)
  // until a message containing `text` arrives; keeps all messages seen.
  bool WaitFor(const std::string& text) {
    for (size_t i = seen_; i < messages_.size(); ++i) {
      if (messages_[i].find(text) != std::string::npos) {
        seen_ = i + 1;
        return true;
      }
    }
    seen_ = messages_.size();
    const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(30);
    while (std::chrono::steady_clock::now() < end) {
      pollfd p{fd_, POLLIN, 0};
      if (::poll(&p, 1, 100) <= 0) continue;
      char buffer[4096];
      const ssize_t n = ::recv(fd_, buffer, sizeof buffer, 0);
      if (n <= 0) continue;
      messages_.emplace_back(buffer, static_cast<size_t>(n));
      times_.push_back(std::chrono::steady_clock::now());
      seen_ = messages_.size();
      if (messages_.back().find(text) != std::string::npos) return true;
    }
    return false;
  }
  const std::vector<std::string>& messages() const { return messages_; }
  // The longest time between two consecutive messages containing `text`
  // (seconds), among those received so far.
  double LongestGap(const std::string& text) const {
    double longest = 0;
    std::optional<std::chrono::steady_clock::time_point> last;
    for (size_t i = 0; i < messages_.size(); ++i) {
      if (messages_[i].find(text) == std::string::npos) continue;
      if (last)
        longest = std::max(longest, std::chrono::duration<double>(times_[i] - *last).count());
      last = times_[i];
    }
    return longest;
  }

 private:
  std::filesystem::path path_;
  int fd_ = -1;
  bool bound_ = false;
  std::vector<std::string> messages_;
  std::vector<std::chrono::steady_clock::time_point> times_;
  size_t seen_ = 0;
};

// sepadjd started as systemd would: NOTIFY_SOCKET (and WATCHDOG_USEC when
// given) in its environment only, stderr captured with stdout.
inline std::unique_ptr<ChildProcess> StartUnderNotify(const std::vector<std::string>& argv,
                                                      const std::filesystem::path& socket,
                                                      const char* watchdog_usec = nullptr) {
  ::setenv("NOTIFY_SOCKET", socket.c_str(), 1);
  if (watchdog_usec != nullptr) ::setenv("WATCHDOG_USEC", watchdog_usec, 1);
  auto process = std::make_unique<ChildProcess>(argv, /*capture_stderr=*/true);
  ::unsetenv("NOTIFY_SOCKET");
  ::unsetenv("WATCHDOG_USEC");
  return process;
}

}  // namespace sepadj::testing
