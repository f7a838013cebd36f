// PlayerSource: a recording (recording.h) played back as a FrameSource.
// A real backend, not a test double: the daemon runs on it unchanged.
//
// Plays one camera of the recording or all of them interleaved in capture
// order; at the recorded pace (sleeping until each frame's time, scaled by
// `speed`) or as fast as the consumer takes frames; once or in a loop;
// from a start offset. Frames carry the recorded sequence numbers and
// timestamps; in a loop, each pass adds the recording's span (plus one
// mean frame period) to the timestamps so they keep increasing.
//
// A damaged frame (missing, truncated, bad header, CRC mismatch) makes
// Next() return kCorruptFrame naming the file, the frame and the sequence;
// the next call plays the frame after it. Damaged index lines are skipped
// at Open() and listed in warnings().
//
// Spec: "player:DIR[?camera=ID][&pace=recorded|fast][&speed=X][&loop=1]
// [&start_s=S][&preload=1]". Next() reads into a preallocated pool: no
// allocation on the success path (file reads are system calls).
//
// preload=1: Open() reads every frame of a pass once (checking its CRC)
// into memory, and Next() lends frames from there, without a copy or a
// system call, as a camera's driver lends its DMA buffers. For replays
// that measure the pipeline rather than the disk; the memory is the
// pass's frames (refused above preload_limit_bytes). A damaged frame is
// found at Open() (listed in warnings()) and still reported by Next() in
// its turn.
#pragma once

#include <atomic>
#include <memory>
#include <string>
#include <vector>

#include "core/common/result.h"
#include "drivers/frame_pool.h"
#include "drivers/frame_source.h"
#include "drivers/player/recording.h"

namespace sepadj::drivers {

struct PlayerOptions {
  enum class Pace { kRecorded, kFast };
  std::string directory;
  std::string camera;  // empty: all cameras, interleaved by timestamp
  Pace pace = Pace::kFast;
  double speed = 1.0;  // kRecorded: 2 plays twice as fast
  bool loop = false;
  double start_offset_s = 0;  // from the first recorded frame
  bool verify_checksums = true;
  int buffer_count = 8;  // frames the consumer may hold at once
  bool preload = false;
  std::size_t preload_limit_bytes = std::size_t{8} << 30;

  Status Validate() const;
};

Result<PlayerOptions> ParsePlayerAddress(const std::string& address);
Result<std::unique_ptr<FrameSource>> CreatePlayerSource(const std::string& address);

class PlayerSource final : public FrameSource, private BufferOwner {
 public:
  explicit PlayerSource(PlayerOptions options);
  ~PlayerSource() override;

  const Manifest& manifest() const { return manifest_; }
  const std::vector<std::string>& warnings() const { return warnings_; }
  // Frames one pass plays (after the start offset).
  std::size_t frames_per_pass() const { return order_.size() - first_; }

 protected:
  Status OpenImpl() override;
  Result<ConfigReport> ConfigureImpl(const CameraSettings& settings) override;
  Status StartImpl() override;
  void StopImpl() noexcept override;
  void CloseImpl() noexcept override;
  FrameResult NextImpl(Deadline deadline) noexcept override;

 private:
  struct Entry {
    int camera;
    const IndexEntry* index;
  };
  struct FreeAligned {
    void operator()(std::byte* p) const noexcept;
  };
  Status Preload();
  const RecordedCamera& CameraOf(const Entry& e) const;
  std::size_t FrameBytes(const Entry& e) const;
  PgmExpectation Expectation(const Entry& e) const;
  // A read error with the camera, frame and sequence it concerns.
  std::string DamagedFrame(const Status& read, const Entry& e) const;
  // A preloaded frame given back (BufferOwner).
  void ReturnBuffer(void* handle, uint32_t slot) noexcept override;

  PlayerOptions options_;
  Manifest manifest_;
  std::vector<CameraIndex> indexes_;
  std::vector<Entry> order_;
  std::vector<std::string> warnings_;
  std::unique_ptr<FramePool> pool_;
  std::vector<char> path_;
  std::size_t first_ = 0;   // first entry at or after the start offset
  std::size_t cursor_ = 0;  // next entry to play
  int64_t loop_shift_ns_ = 0;
  int64_t pass_span_ns_ = 0;
  int64_t play_start_host_ns_ = 0;
  int64_t first_timestamp_ns_ = 0;
  // preload: the pass's frames, and per entry of order_ its offset in
  // there or the error that made it unreadable.
  std::unique_ptr<std::byte, FreeAligned> preloaded_;
  std::vector<std::size_t> preloaded_offset_;
  std::vector<std::string> preload_errors_;
  std::atomic<int> lent_{0};
};

}  // namespace sepadj::drivers
