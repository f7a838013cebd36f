#include "drivers/frame_source.h"

namespace sepadj::drivers {

std::string_view SourceStateName(SourceState state) noexcept {
  switch (state) {
    case SourceState::kClosed:
      return "closed";
    case SourceState::kOpen:
      return "open";
    case SourceState::kStreaming:
      return "streaming";
  }
  return "?";
}

std::string_view SourceErrorKindName(SourceErrorKind kind) noexcept {
  switch (kind) {
    case SourceErrorKind::kTimeout:
      return "timeout";
    case SourceErrorKind::kDeviceLost:
      return "device lost";
    case SourceErrorKind::kBadConfiguration:
      return "bad configuration";
    case SourceErrorKind::kCorruptFrame:
      return "corrupt frame";
    case SourceErrorKind::kEndOfStream:
      return "end of stream";
    case SourceErrorKind::kNotFound:
      return "not found";
    case SourceErrorKind::kWrongState:
      return "wrong state";
    case SourceErrorKind::kIo:
      return "I/O error";
  }
  return "?";
}

namespace {
Error WrongState(const std::string& spec, std::string_view what, SourceState state) {
  return Error{spec + ": " + std::string(what) + " is not possible while the source is " +
               std::string(SourceStateName(state))};
}
}  // namespace

Status FrameSource::Open() {
  if (state_ != SourceState::kClosed) return WrongState(spec_, "Open()", state_);
  Status s = OpenImpl();
  if (s.ok()) state_ = SourceState::kOpen;
  return s;
}

Result<ConfigReport> FrameSource::Configure(const CameraSettings& settings) {
  if (state_ != SourceState::kOpen) return WrongState(spec_, "Configure()", state_);
  if (settings.buffer_count < 2 || settings.buffer_count > 64) {
    return Error{spec_ + ": buffer_count " + std::to_string(settings.buffer_count) +
                 " refused: 2 to 64 buffers are possible"};
  }
  if (settings.socket_buffer_bytes < 0) {
    return Error{spec_ + ": socket_buffer_bytes must be 0 (automatic) or a size in bytes"};
  }
  return ConfigureImpl(settings);
}

Status FrameSource::Start() {
  if (state_ != SourceState::kOpen) return WrongState(spec_, "Start()", state_);
  Status s = StartImpl();
  if (s.ok()) state_ = SourceState::kStreaming;
  return s;
}

Status FrameSource::Stop() {
  if (state_ != SourceState::kStreaming) return WrongState(spec_, "Stop()", state_);
  StopImpl();
  state_ = SourceState::kOpen;
  return Status::Ok();
}

void FrameSource::Close() noexcept {
  if (state_ == SourceState::kStreaming) StopImpl();
  if (state_ != SourceState::kClosed) CloseImpl();
  state_ = SourceState::kClosed;
}

FrameResult FrameSource::Next(Deadline deadline) noexcept {
  if (state_ != SourceState::kStreaming) {
    return FrameResult(SourceErrorKind::kWrongState,
                       spec_ + ": Next() needs a streaming source (call Start())");
  }
  FrameResult result = NextImpl(deadline);
  if (result.ok()) {
    ++stats_.frames_delivered;
  } else if (result.kind() == SourceErrorKind::kTimeout) {
    ++stats_.timeouts;
  }
  return result;
}

Status FrameSource::SoftwareTrigger() {
  if (state_ != SourceState::kStreaming) return WrongState(spec_, "SoftwareTrigger()", state_);
  return SoftwareTriggerImpl();
}

Status FrameSource::SoftwareTriggerImpl() {
  return Error{spec_ + ": this source has no software trigger"};
}

}  // namespace sepadj::drivers
