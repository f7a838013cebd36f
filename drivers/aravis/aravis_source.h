// AravisSource: a GigE Vision (or USB3 Vision) camera through Aravis 0.8,
// or Aravis's in-process fake camera, as a FrameSource.
//
// Address forms (the part after "aravis:"):
//   127.0.0.1, 192.168.1.20   IPv4 address: the device is opened directly
//                             (arv_gv_device_new), no discovery packet is
//                             sent; the local interface is the one whose
//                             subnet holds the address (loopback for 127.x).
//   fake, fake:SERIAL         Aravis's in-process fake camera
//                             (arv_fake_device_new), no network at all.
//   anything else             serial number or user id, found by Aravis's
//                             discovery (arv_camera_new): this BROADCASTS
//                             on every interface; never use it in tests.
// Opening by name never falls back to discovery for the first two forms.
//
// Frames borrow the ArvBuffers of the stream's pool (CameraSettings::
// buffer_count buffers of one payload each, allocated at Start()); a
// released Frame pushes its buffer back (arv_stream_push_buffer). The
// receive path uses no packet socket by default (an unprivileged service
// has no CAP_NET_RAW) and then needs the automatic socket buffer.
//
// Timestamps: the camera's timestamp plus an offset to the host clock,
// the smallest (receive time - camera time) of the last 64 frames (the
// frame with the least transport delay); reset when the camera reconnects.
// Frames with missing packets are counted (stats().frames_incomplete) and
// dropped unless deliver_incomplete; gaps in the frame ids between two
// complete frames, less the incomplete ones in between, are counted as
// lost (frames that found no free buffer among them).
//
// Device loss: Aravis's "control-lost" signal (heartbeat failure) or the
// device's errors make Next() return kDeviceLost once; the following
// Next() calls reconnect with exponential back-off (initial_backoff_ms
// doubling to max_backoff_ms), re-apply the configuration, restart the
// stream, and deliver frames again. A reconnection attempt blocks for the
// GVCP time-outs (about a second) when the camera does not answer.
//
// Thread-bound like every FrameSource. Next() does not allocate on the
// success and timeout paths.
#pragma once

#include <memory>
#include <string>

#include "core/common/result.h"
#include "drivers/frame_source.h"

struct _ArvFakeCamera;

namespace sepadj::drivers {

struct AravisOptions {
  std::string address;
  bool packet_socket = false;  // true needs CAP_NET_RAW
  int initial_backoff_ms = 100;
  // At most this long between attempts: a camera that comes back is
  // streaming again within about a second (a GVCP attempt is one unicast
  // packet to its address).
  int max_backoff_ms = 1000;
};

Result<std::unique_ptr<FrameSource>> CreateAravisSource(const std::string& address);

class AravisSource final : public FrameSource, private BufferOwner {
 public:
  explicit AravisSource(AravisOptions options);
  ~AravisSource() override;

  // The in-process fake camera behind an "aravis:fake" source, from Open()
  // until Close() (e.g. for arv_fake_camera_set_fill_pattern); null for
  // real cameras.
  _ArvFakeCamera* fake_camera() const;

 protected:
  Status OpenImpl() override;
  Result<ConfigReport> ConfigureImpl(const CameraSettings& settings) override;
  Status StartImpl() override;
  void StopImpl() noexcept override;
  void CloseImpl() noexcept override;
  FrameResult NextImpl(Deadline deadline) noexcept override;
  Status SoftwareTriggerImpl() override;

 private:
  struct Impl;
  void ReturnBuffer(void* handle, uint32_t slot) noexcept override;
  std::unique_ptr<Impl> impl_;
};

}  // namespace sepadj::drivers
