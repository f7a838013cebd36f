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

int RolePriority(ThreadRole role) noexcept {
  const int policy = g_policy.load();
  if (policy == SCHED_OTHER || role == ThreadRole::kBackground) return 0;
  const int base = g_priority.load();
  const int lowest = sched_get_priority_min(policy);
  const int below = role == ThreadRole::kCamera ? 0 : role == ThreadRole::kOutput ? 1 : 2;
  return std::max(lowest, base - below);
}

void EnterThreadRole(ThreadRole role, const char* name) noexcept {
  if (name != nullptr) {
    char full[16];
    std::snprintf(full, sizeof full, "sepadj-%s", name);
    (void)pthread_setname_np(pthread_self(), full);
  }
  const int policy = g_policy.load();
  if (policy == SCHED_OTHER) return;
  sched_param param{};
  param.sched_priority = RolePriority(role);
  (void)pthread_setschedparam(pthread_self(),
                              role == ThreadRole::kBackground ? SCHED_OTHER : policy, &param);
}

}  // namespace sepadj
