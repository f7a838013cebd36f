// The service manager's notification protocol (sd_notify(3), libsystemd):
// READY=1, STATUS=..., WATCHDOG=1, RELOADING=1, STOPPING=1 to the socket
// named by NOTIFY_SOCKET. Without NOTIFY_SOCKET (not started by systemd)
// every call is a no-op. WatchdogInterval reads WATCHDOG_USEC (set by
// WatchdogSec= in the unit). Not real-time (a system call per message).
#pragma once

#include <cstdint>
#include <string>

namespace sepadj::service {

class Notifier {
 public:
  void Ready() { Send("READY=1"); }
  void Stopping() { Send("STOPPING=1"); }
  void Reloading() { Send("RELOADING=1"); }
  void Watchdog() { Send("WATCHDOG=1"); }
  void SetStatus(const std::string& text) { Send("STATUS=" + text); }
  // 0 when the watchdog is off.
  static uint64_t WatchdogIntervalUs();

 private:
  void Send(const std::string& message);
};

}  // namespace sepadj::service
