// Frame-set synchronisation: frames of several cameras, arriving in any
// order, grouped into frame sets (one frame per camera of the same
// instant).
//
// Which frames belong together:
//   - kSequence: equal frame counters (sequence + the camera's
//     sequence_offset). Hardware-triggered cameras, the synthetic source
//     and its recordings count the same trigger pulses. A camera whose
//     counter restarts (power-cycled: its frames all arrive "late") is
//     re-aligned after restart_after consecutive late frames: its offset
//     is changed so that its next frame joins the newest instant's
//     successor, and the restart is counted.
//   - kTimestamp: capture times (host clock, drivers/host_clock.h) within
//     tolerance_ns of the set's first frame. Free-running cameras.
//
// A set is handed out (Pop) when every camera has delivered, or, when it
// is older than max_wait_ns (by the clock the caller passes) and either a
// newer set is complete or the wait is over: with `partial`, if at least
// min_cameras are present (the missing cameras are marked absent, the
// frame is flagged downstream); otherwise it is dropped. Sets leave in the
// order of their instant. A camera that has missed absent_after sets in a
// row (not one frame of it in them) is absent: a set then waits at most
// absent_wait_ns for it instead of max_wait_ns, so that a dead camera does
// not delay every set; its next frame makes it present again (that frame
// still joins its set if it comes within absent_wait_ns). A frame for an instant at or before the
// last set handed out is late, a second frame of a camera for a pending set is a duplicate; both
// are discarded, as are the frames of dropped sets. Discarded frames are given back through
// discarded() so that the caller, who owns the frames, releases them. A set is pending in a fixed
// number of slots (max_pending); when a frame needs a new slot and none is free, the oldest pending
// set is closed early (partial or dropped).
//
// The frames themselves stay with the caller: the sync sees a handle per
// frame (the caller's index of where it keeps the frame).
//
// Real-time path: Add, Pop and discarded() allocate nothing, take no lock
// and make no system call (capacities fixed at Create). Single-threaded.
#pragma once

#include <cstdint>
#include <span>
#include <vector>

#include "core/common/result.h"

namespace sepadj {

enum class SyncMode { kSequence, kTimestamp };

struct SyncOptions {
  SyncMode mode = SyncMode::kSequence;
  int64_t tolerance_ns = 500'000;    // kTimestamp: > 0
  int64_t max_wait_ns = 20'000'000;  // >= 0
  bool partial = true;               // hand out incomplete sets (else drop them)
  int min_cameras = 2;               // 1..cameras: fewest frames in a partial set
  int max_pending = 8;               // 1..64 sets waiting for their frames
  int restart_after = 3;  // kSequence: consecutive late frames that mean a restart (>= 1)
  int absent_after = 2;   // sets missed in a row that make a camera absent; 0: never
  int64_t absent_wait_ns = 5'000'000;  // >= 0: how long a set waits for an absent camera
  // kSequence: added to each camera's sequence (empty: all 0).
  std::vector<int64_t> sequence_offset;

  Status Validate(int cameras) const;
};

struct SyncFrame {
  int camera = 0;
  uint64_t sequence = 0;
  int64_t timestamp_ns = 0;
  int handle = 0;  // the caller's, returned in the set or in discarded()
};

struct FrameSet {
  int64_t key = 0;           // kSequence: the offset sequence; kTimestamp: first timestamp
  int64_t timestamp_ns = 0;  // mean capture time of the present frames
  uint64_t sequence = 0;     // the first present camera's raw sequence
  int present = 0;           // cameras with a frame
  std::vector<int> handle;   // per camera, -1: absent (sized at Create)
  std::vector<int64_t> camera_timestamp_ns;  // per camera, 0 when absent
};

struct SyncStats {
  uint64_t complete = 0;
  uint64_t partial = 0;
  uint64_t dropped = 0;     // incomplete sets dropped (too few cameras, or !partial)
  uint64_t late = 0;        // frames for an instant already handed out
  uint64_t duplicates = 0;  // a second frame of a camera for the same set
  uint64_t evicted = 0;     // sets closed early because every slot was taken
  uint64_t restarts = 0;    // kSequence: cameras whose counter restarted, re-aligned
  uint64_t absences = 0;    // times a camera became absent (see the header)
  // Per camera: its capture clock's offset from the mean of the cameras
  // in the sets it was part of (ns; exponential average over the last
  // ~16 sets with two or more cameras), 0 until then. A camera whose
  // timestamps lag or lead shows here (a wrong PTP / host mapping).
  std::vector<double> clock_offset_ns;
};

class FrameSetSync {
 public:
  static Result<FrameSetSync> Create(const SyncOptions& options, int cameras);

  // A frame of camera f.camera, received at now_ns. Error only for a camera
  // index out of range (the frame is then discarded too).
  Status Add(const SyncFrame& f, int64_t now_ns);

  // The next set that is ready at now_ns (see the header), into *out
  // (sized at Create: no allocation). False when none is ready.
  bool Pop(int64_t now_ns, FrameSet* out);

  // At the end of a stream: every pending set, in order, as if its wait
  // were over. False when none is left.
  bool Flush(FrameSet* out);

  // Handles of the frames discarded since the last ClearDiscarded().
  std::span<const int> discarded() const {
    return {discarded_.data(), static_cast<size_t>(discarded_count_)};
  }
  void ClearDiscarded() { discarded_count_ = 0; }

  const SyncStats& stats() const { return stats_; }
  bool absent(int camera) const { return absent_[camera] != 0; }
  int cameras() const { return cameras_; }
  // A FrameSet sized for this sync.
  FrameSet MakeFrameSet() const;

 private:
  struct Pending {
    bool used = false;
    int64_t key = 0;
    int64_t first_arrival_ns = 0;
    int present = 0;
    std::vector<int> handle;
    std::vector<uint64_t> sequence;
    std::vector<int64_t> timestamp_ns;
  };

  FrameSetSync(const SyncOptions& options, int cameras);
  void Discard(int handle);
  int Oldest() const;  // index of the pending set with the smallest key, -1
  // Hands out or drops slot p; true when handed out into *out.
  bool Close(int p, FrameSet* out);

  SyncOptions options_;
  int cameras_ = 0;
  std::vector<Pending> pending_;
  bool emitted_any_ = false;
  int64_t last_key_ = 0;               // of the last set handed out or dropped
  std::vector<int> consecutive_late_;  // per camera
  std::vector<int> missed_;            // per camera: sets closed in a row without it
  std::vector<uint8_t> absent_;        // per camera
  int64_t newest_key_ = 0;             // the largest key seen
  std::vector<int> discarded_;
  int discarded_count_ = 0;
  SyncStats stats_;
};

}  // namespace sepadj
