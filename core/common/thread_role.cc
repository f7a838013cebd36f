#include "core/common/thread_role.h"

#include <pthread.h>
#include <sched.h>

#include <algorithm>
#include <atomic>
#include <cstdio>

namespace sepadj {
namespace {

std::atomic<int> g_policy{SCHED_OTHER};
std::atomic<int> g_priority{0};

}  // namespace

bool CaptureSchedulingPlan() noexcept {
  int policy = SCHED_OTHER;
  sched_param param{};
  if (pthread_getschedparam(pthread_self(), &policy, &param) != 0) return false;
  const bool realtime = policy == SCHED_FIFO || policy == SCHED_RR;
  g_priority.store(realtime ? param.sched_priority : 0);
  g_policy.store(realtime ? policy : SCHED_OTHER);
  return realtime;
}

void EnterThreadRole(ThreadRole role, const char* name) noexcept {
  if (name != nullptr) {
    char full[16];
    std::snprintf(full, sizeof full, "sepadj-%s", name);
    (void)pthread_setname_np(pthread_self(), full);
  }
  const int policy = g_policy.load();
  if (policy == SCHED_OTHER) return;
  const int base = g_priority.load();
  const int lowest = sched_get_priority_min(policy);
  sched_param param{};
  switch (role) {
    case ThreadRole::kCamera:
      param.sched_priority = base;
      break;
    case ThreadRole::kOutput:
      param.sched_priority = std::max(lowest, base - 1);
      break;
    case ThreadRole::kPipeline:
      param.sched_priority = std::max(lowest, base - 2);
      break;
    case ThreadRole::kBackground:
      param.sched_priority = 0;
      (void)pthread_setschedparam(pthread_self(), SCHED_OTHER, &param);
      return;
  }
  (void)pthread_setschedparam(pthread_self(), policy, &param);
}

}  // namespace sepadj
