// Thread names and real-time priorities by role.
//
// Every long-lived thread of sepadj calls EnterThreadRole once at its
// start: it is named "sepadj-<name>" (top -H, ps -L, the journal's
// backtraces) and, when the service was started under a real-time policy
// (systemd's CPUSchedulingPolicy=fifo|rr, which every thread inherits),
// given the priority of its role below that base priority P:
//
//   kCamera    P      a camera's receive thread (its driver's threads, created
//                     from it, inherit it): a frame missed is lost
//   kOutput    P - 1  the hand-over of a frame set to DDS and the results file:
//                     it comes before the next set's measurement
//   kPipeline  P - 2  sync, centroiding, correspondence, adjustment
//   kBackground       the policy the process had before (SCHED_OTHER): status,
//                     reloads, re-orientation, logging, DDS's own threads
//
// Equal real-time priorities never pre-empt each other, so the stages get
// distinct ones: a later stage of a frame set pre-empts the start of the
// next. CaptureSchedulingPlan() records P from the calling thread (sepadjd's
// main, before any other thread starts); without it, or when the process is
// not real-time, EnterThreadRole only names the thread.
#pragma once

namespace sepadj {

enum class ThreadRole { kCamera, kOutput, kPipeline, kBackground };

// Records the calling thread's policy as the base for the roles. True when it
// is real-time (SCHED_FIFO or SCHED_RR).
bool CaptureSchedulingPlan() noexcept;

// The real-time priority a role takes under the captured plan; 0 without
// one (or for kBackground).
int RolePriority(ThreadRole role) noexcept;

// Names the calling thread ("sepadj-" + name, cut to 15 characters; null:
// not renamed, e.g. the main thread, whose name is the process's) and, with
// a real-time plan, sets its role's priority (kBackground: SCHED_OTHER).
// Failures (no permission) are ignored: the thread keeps what it inherited.
void EnterThreadRole(ThreadRole role, const char* name) noexcept;

}  // namespace sepadj
