#include "daemon/service/notifier.h"

#include <systemd/sd-daemon.h>

namespace sepadj::service {

void Notifier::Send(const std::string& message) { sd_notify(0, message.c_str()); }

uint64_t Notifier::WatchdogIntervalUs() {
  uint64_t usec = 0;
  return sd_watchdog_enabled(0, &usec) > 0 ? usec : 0;
}

}  // namespace sepadj::service
