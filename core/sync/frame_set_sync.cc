#include "core/sync/frame_set_sync.h"

#include <algorithm>
#include <cstdlib>
#include <limits>
#include <string>

namespace sepadj {

Status SyncOptions::Validate(int cameras) const {
  if (cameras < 1) return Error{"sync: at least one camera is needed"};
  if (mode == SyncMode::kTimestamp && !(tolerance_ns > 0)) {
    return Error{"sync: tolerance must be positive, got " + std::to_string(tolerance_ns) + " ns"};
  }
  if (max_wait_ns < 0) {
    return Error{"sync: max_wait must not be negative, got " + std::to_string(max_wait_ns) + " ns"};
  }
  if (min_cameras < 1 || min_cameras > cameras) {
    return Error{"sync: min_cameras must be 1.." + std::to_string(cameras) + ", got " +
                 std::to_string(min_cameras)};
  }
  if (restart_after < 1) {
    return Error{"sync: restart_after must be at least 1, got " + std::to_string(restart_after)};
  }
  if (absent_after < 0) {
    return Error{"sync: absent_after must not be negative, got " + std::to_string(absent_after)};
  }
  if (absent_wait_ns < 0) {
    return Error{"sync: absent_wait must not be negative, got " + std::to_string(absent_wait_ns) +
                 " ns"};
  }
  if (max_pending < 1 || max_pending > 64) {
    return Error{"sync: max_pending must be 1..64, got " + std::to_string(max_pending)};
  }
  if (!sequence_offset.empty() && static_cast<int>(sequence_offset.size()) != cameras) {
    return Error{"sync: sequence_offset has " + std::to_string(sequence_offset.size()) +
                 " entries for " + std::to_string(cameras) + " cameras"};
  }
  return Status::Ok();
}

Result<FrameSetSync> FrameSetSync::Create(const SyncOptions& options, int cameras) {
  if (Status s = options.Validate(cameras); !s.ok()) return Error{s.message()};
  return FrameSetSync(options, cameras);
}

FrameSetSync::FrameSetSync(const SyncOptions& options, int cameras)
    : options_(options), cameras_(cameras) {
  if (options_.sequence_offset.empty()) options_.sequence_offset.assign(cameras, 0);
  consecutive_late_.assign(cameras, 0);
  missed_.assign(cameras, 0);
  absent_.assign(cameras, 0);
  stats_.clock_offset_ns.assign(cameras, 0.0);
  pending_.resize(options_.max_pending);
  for (Pending& p : pending_) {
    p.handle.assign(cameras, -1);
    p.sequence.assign(cameras, 0);
    p.timestamp_ns.assign(cameras, 0);
  }
  // One Add (the frame, an evicted set) plus one Pop (every pending set).
  discarded_.resize(static_cast<size_t>(cameras) * (options_.max_pending + 2) + 1);
}

FrameSet FrameSetSync::MakeFrameSet() const {
  FrameSet set;
  set.handle.assign(cameras_, -1);
  set.camera_timestamp_ns.assign(cameras_, 0);
  return set;
}

void FrameSetSync::Discard(int handle) {
  if (discarded_count_ < static_cast<int>(discarded_.size())) {
    discarded_[discarded_count_++] = handle;
  }
}

int FrameSetSync::Oldest() const {
  int best = -1;
  for (int p = 0; p < static_cast<int>(pending_.size()); ++p) {
    if (pending_[p].used && (best < 0 || pending_[p].key < pending_[best].key)) best = p;
  }
  return best;
}

bool FrameSetSync::Close(int p, FrameSet* out) {
  Pending& set = pending_[p];
  set.used = false;
  for (int c = 0; c < cameras_; ++c) {
    if (set.handle[c] >= 0 || absent_[c] || options_.absent_after == 0) continue;
    if (++missed_[c] >= options_.absent_after) {
      absent_[c] = 1;
      ++stats_.absences;
    }
  }
  if (!emitted_any_ || set.key > last_key_) last_key_ = set.key;
  emitted_any_ = true;
  const bool complete = set.present == cameras_;
  const bool keep = complete || (options_.partial && set.present >= options_.min_cameras);
  if (!keep) {
    ++stats_.dropped;
    for (int c = 0; c < cameras_; ++c) {
      if (set.handle[c] >= 0) Discard(set.handle[c]);
      set.handle[c] = -1;
    }
    set.present = 0;
    return false;
  }
  ++(complete ? stats_.complete : stats_.partial);
  out->key = set.key;
  out->present = set.present;
  out->sequence = 0;
  bool first = true;
  // Mean of the present timestamps, relative to the first (no overflow).
  int64_t base = 0;
  int64_t sum = 0;
  for (int c = 0; c < cameras_; ++c) {
    out->handle[c] = set.handle[c];
    out->camera_timestamp_ns[c] = set.handle[c] >= 0 ? set.timestamp_ns[c] : 0;
    if (set.handle[c] < 0) continue;
    if (first) {
      out->sequence = set.sequence[c];
      base = set.timestamp_ns[c];
      first = false;
    }
    sum += set.timestamp_ns[c] - base;
    set.handle[c] = -1;
  }
  out->timestamp_ns = base + sum / set.present;
  if (set.present >= 2) {
    // Each camera's offset from the set's mean capture time.
    constexpr double kWeight = 1.0 / 16;
    for (int c = 0; c < cameras_; ++c) {
      if (out->handle[c] < 0) continue;
      const double offset = static_cast<double>(out->camera_timestamp_ns[c] - out->timestamp_ns);
      double& average = stats_.clock_offset_ns[c];
      average += kWeight * (offset - average);
    }
  }
  set.present = 0;
  return true;
}

Status FrameSetSync::Add(const SyncFrame& f, int64_t now_ns) {
  if (f.camera < 0 || f.camera >= cameras_) {
    Discard(f.handle);
    return Error{"sync: camera index " + std::to_string(f.camera) + " out of range"};
  }
  // A frame, even a late one: the camera is alive, its sets wait for it.
  missed_[f.camera] = 0;
  absent_[f.camera] = 0;
  const bool by_sequence = options_.mode == SyncMode::kSequence;
  int64_t key = by_sequence ? static_cast<int64_t>(f.sequence) + options_.sequence_offset[f.camera]
                            : f.timestamp_ns;
  const int64_t reach = by_sequence ? 0 : options_.tolerance_ns;
  if (emitted_any_ && key <= last_key_ + reach) {
    if (!by_sequence || ++consecutive_late_[f.camera] < options_.restart_after) {
      ++stats_.late;
      Discard(f.handle);
      return Status::Ok();
    }
    // The counter restarted. Its frame belongs to the pending set whose
    // capture time is nearest its own (among those it is missing from),
    // else to the instant after the newest one seen; so do its next ones.
    int best = -1;
    int64_t best_distance = std::numeric_limits<int64_t>::max();
    for (int p = 0; p < static_cast<int>(pending_.size()); ++p) {
      const Pending& set = pending_[p];
      if (!set.used || set.handle[f.camera] >= 0) continue;
      for (int c = 0; c < cameras_; ++c) {
        if (set.handle[c] < 0) continue;
        const int64_t d = std::abs(set.timestamp_ns[c] - f.timestamp_ns);
        if (d < best_distance) {
          best_distance = d;
          best = p;
        }
        break;
      }
    }
    const int64_t target = best >= 0 ? pending_[best].key : std::max(newest_key_, last_key_) + 1;
    options_.sequence_offset[f.camera] += target - key;
    key = target;
    ++stats_.restarts;
  }
  consecutive_late_[f.camera] = 0;
  newest_key_ = std::max(newest_key_, key);
  int slot = -1;
  for (int p = 0; p < static_cast<int>(pending_.size()); ++p) {
    const Pending& set = pending_[p];
    if (!set.used) continue;
    const int64_t d = key - set.key;
    if (d <= reach && d >= -reach) {
      slot = p;
      break;
    }
  }
  if (slot >= 0 && pending_[slot].handle[f.camera] >= 0) {
    ++stats_.duplicates;
    Discard(f.handle);
    return Status::Ok();
  }
  if (slot < 0) {
    for (int p = 0; p < static_cast<int>(pending_.size()); ++p) {
      if (!pending_[p].used) {
        slot = p;
        break;
      }
    }
    if (slot < 0) {
      // Every slot is taken: the oldest pending set is closed early. Add
      // cannot hand a set out, so it is dropped (counted as evicted too).
      const int oldest = Oldest();
      if (key < pending_[oldest].key) {
        // Older than everything pending: nothing to make room for.
        ++stats_.late;
        Discard(f.handle);
        return Status::Ok();
      }
      ++stats_.evicted;
      Pending& set = pending_[oldest];
      for (int c = 0; c < cameras_; ++c) {
        if (set.handle[c] >= 0) Discard(set.handle[c]);
        set.handle[c] = -1;
      }
      set.present = 0;
      set.used = false;
      if (!emitted_any_ || set.key > last_key_) last_key_ = set.key;
      emitted_any_ = true;
      ++stats_.dropped;
      slot = oldest;
    }
    Pending& set = pending_[slot];
    set.used = true;
    set.key = key;
    set.first_arrival_ns = now_ns;
    set.present = 0;
  }
  Pending& set = pending_[slot];
  set.handle[f.camera] = f.handle;
  set.sequence[f.camera] = f.sequence;
  set.timestamp_ns[f.camera] = f.timestamp_ns;
  ++set.present;
  return Status::Ok();
}

bool FrameSetSync::Pop(int64_t now_ns, FrameSet* out) {
  for (;;) {
    const int oldest = Oldest();
    if (oldest < 0) return false;
    const Pending& set = pending_[oldest];
    const int64_t waited = now_ns - set.first_arrival_ns;
    bool ready = set.present == cameras_ || waited >= options_.max_wait_ns;
    if (!ready) {
      // Cameras deliver in order: a camera that has a frame in a newer set
      // will not deliver this one. When that holds for every missing camera
      // (or it is absent and the set has waited absent_wait for it) the set
      // is as complete as it will get.
      ready = true;
      const bool absent_waited = waited >= options_.absent_wait_ns;
      for (int c = 0; c < cameras_ && ready; ++c) {
        if (set.handle[c] >= 0 || (absent_[c] && absent_waited)) continue;
        bool newer = false;
        for (const Pending& other : pending_) {
          if (other.used && other.key > set.key && other.handle[c] >= 0) newer = true;
        }
        ready = newer;
      }
    }
    if (!ready) return false;
    if (Close(oldest, out)) return true;
  }
}

bool FrameSetSync::Flush(FrameSet* out) {
  for (;;) {
    const int oldest = Oldest();
    if (oldest < 0) return false;
    if (Close(oldest, out)) return true;
  }
}

}  // namespace sepadj
