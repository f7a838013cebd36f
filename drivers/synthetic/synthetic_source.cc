#include "drivers/synthetic/synthetic_source.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <numbers>
#include <string>
#include <thread>

#include "core/camera/imaged_disc.h"
#include "core/sim/rng.h"

namespace sepadj::drivers {
namespace {

// Must match the reach of AddBlurredPolygon (target_renderer.cc): beyond
// it the blurred image of a target is below 1e-9 of its signal.
constexpr double kReachSigmas = 6.0;
constexpr int kCoarseRimPoints = 64;
// Workspaces are sized at Open() for targets up to this image diameter;
// a larger target makes them grow once (an allocation on that frame).
constexpr double kSizedForDiameterPx = 100;

PixelFormat DriverFormat(::sepadj::PixelFormat f) {
  return f == ::sepadj::PixelFormat::kMono8 ? PixelFormat::kMono8 : PixelFormat::kMono16;
}

std::string Num(double x) {
  char b[32];
  std::snprintf(b, sizeof b, "%g", x);
  return b;
}

}  // namespace

Status SyntheticOptions::Validate() const {
  const std::string who = "synthetic camera '" + camera.id + "': ";
  if (!scene) return Error{who + "no scene"};
  if (camera.width < 1 || camera.height < 1 || camera.width > 20000 || camera.height > 20000) {
    return Error{who + "image size " + std::to_string(camera.width) + " x " +
                 std::to_string(camera.height) + ": must be 1..20000 px each"};
  }
  if (Status s = render.Validate(); !s.ok()) return Error{who + s.message()};
  if (!(signal_e > 0)) return Error{who + "signal_e " + Num(signal_e) + ": must be > 0"};
  if (!(frame_rate_hz > 0) || !std::isfinite(frame_rate_hz)) {
    return Error{who + "frame_rate_hz " + Num(frame_rate_hz) + ": must be > 0"};
  }
  if (frames < 0) return Error{who + "frames must be >= 0 (0: unlimited)"};
  if (buffer_count < 2 || buffer_count > FramePool::kMaxBuffers) {
    return Error{who + "buffer_count " + std::to_string(buffer_count) + ": must be 2..64"};
  }
  if (noise_frames < 1 || noise_frames > 64) {
    return Error{who + "noise_frames " + std::to_string(noise_frames) + ": must be 1..64"};
  }
  if (!(max_edge_px > 0 && max_edge_px <= 0.5)) {
    return Error{who + "max_edge_px " + Num(max_edge_px) + ": must be in (0, 0.5]"};
  }
  return Status::Ok();
}

Result<std::unique_ptr<FrameSource>> MakeSyntheticSource(SyntheticOptions options) {
  if (Status s = options.Validate(); !s.ok()) return Error{s.message()};
  return std::unique_ptr<FrameSource>(new SyntheticSource(std::move(options)));
}

SyntheticSource::SyntheticSource(SyntheticOptions options)
    : FrameSource("synthetic:" + options.camera.id), options_(std::move(options)) {}

SyntheticSource::~SyntheticSource() { Close(); }

Status SyntheticSource::OpenImpl() {
  if (Status s = options_.Validate(); !s.ok()) return s;
  const SyntheticOptions& o = options_;
  const int w = o.camera.width, h = o.camera.height;
  const std::size_t bytes =
      static_cast<std::size_t>(w) * h * (o.render.format == ::sepadj::PixelFormat::kMono8 ? 1 : 2);
  Result<std::unique_ptr<FramePool>> pool = FramePool::Create(o.buffer_count, bytes);
  if (!pool.ok()) return Status(pool.error());
  pool_ = std::move(*pool);

  // The background frames, exposed once by the full renderer.
  RenderCamera camera{o.camera.intrinsics, o.camera.cam_from_world, w, h};
  Result<Irradiance> background = RenderIrradiance(camera, RenderScene{}, o.render);
  if (!background.ok()) return Error{spec() + ": " + background.error().message};
  backgrounds_.assign(static_cast<std::size_t>(o.noise_frames), {});
  for (int i = 0; i < o.noise_frames; ++i) {
    const RenderedFrame f = Expose(*background, o.render, o.seed * 1000003u + i);
    const ImageView v = f.view();
    backgrounds_[i].resize(bytes);
    std::memcpy(backgrounds_[i].data(), v.data, bytes);
  }

  const double reach = 0.5 + kReachSigmas * o.render.psf_sigma_px;
  const int rim_capacity = static_cast<int>(std::numbers::pi * kSizedForDiameterPx / o.max_edge_px);
  const int window_side = static_cast<int>(kSizedForDiameterPx + 2 * reach) + 3;
  rim_.reserve(rim_capacity);
  rim_in_window_.reserve(rim_capacity);
  window_e_.reserve(static_cast<std::size_t>(window_side) * window_side);
  workspace_.pieces.reserve(2 * rim_capacity);
  workspace_.gx.reserve(static_cast<std::size_t>(2 * rim_capacity) * window_side);
  workspace_.gy.reserve(static_cast<std::size_t>(2 * rim_capacity) * window_side);
  workspace_.window.reserve(static_cast<std::size_t>(window_side) * window_side);
  truth_ = SyntheticTruth{};
  truth_.targets.reserve(o.scene->size());
  truth_.images.reserve(o.scene->size());

  description_.camera_id = o.camera.id;
  description_.width = w;
  description_.height = h;
  description_.pixel_format = DriverFormat(o.render.format);
  description_.significant_bits = o.render.bit_depth;
  description_.frame_rate_hz = o.frame_rate_hz;
  return Status::Ok();
}

Result<ConfigReport> SyntheticSource::ConfigureImpl(const CameraSettings& s) {
  // The renderer's camera is what the options say; only the rate and the
  // pool can change.
  std::string refused;
  if (s.pixel_format) {
    const bool same = (s.pixel_format == CameraSettings::Format::kMono8) ==
                      (options_.render.format == ::sepadj::PixelFormat::kMono8);
    if (!same) refused += " pixel_format (set it in the scene's rendering)";
  }
  if (s.roi_x || s.roi_y || s.roi_width || s.roi_height) refused += " roi";
  if (s.exposure_us) refused += " exposure_us";
  if (s.gain_db) refused += " gain_db";
  if (s.trigger != TriggerMode::kFreeRun) refused += " trigger";
  if (s.frame_rate_hz && !(*s.frame_rate_hz > 0)) refused += " frame_rate_hz (must be > 0)";
  if (!refused.empty()) return Error{spec() + ": a synthetic camera cannot change:" + refused};
  if (s.frame_rate_hz) {
    options_.frame_rate_hz = *s.frame_rate_hz;
    description_.frame_rate_hz = *s.frame_rate_hz;
  }
  if (s.buffer_count != options_.buffer_count) {
    Result<std::unique_ptr<FramePool>> pool =
        FramePool::Create(s.buffer_count, pool_->buffer_bytes());
    if (!pool.ok()) return pool.error();
    pool_ = std::move(*pool);
    options_.buffer_count = s.buffer_count;
  }
  return ConfigReport{};
}

Status SyntheticSource::StartImpl() {
  next_frame_ = 0;
  start_ns_ = options_.start_time_ns != 0 ? options_.start_time_ns : HostNowNs();
  return Status::Ok();
}

void SyntheticSource::StopImpl() noexcept {}

void SyntheticSource::CloseImpl() noexcept {
  pool_.reset();
  backgrounds_.clear();
}

int64_t SyntheticSource::TimestampNs(int64_t k) const noexcept {
  return start_ns_ +
         static_cast<int64_t>(std::llround(static_cast<double>(k) * 1e9 / options_.frame_rate_hz));
}

FrameResult SyntheticSource::NextImpl(Deadline deadline) noexcept {
  if (options_.frames > 0 && next_frame_ >= options_.frames) {
    return FrameResult(
        SourceErrorKind::kEndOfStream,
        spec() + ": end of stream after " + std::to_string(options_.frames) + " frames");
  }
  if (options_.real_time) {
    // A free-running camera keeps at most buffer_count frames for a slow
    // consumer; older ones are lost (a gap in the sequence).
    const int64_t now_ns = HostNowNs();
    if (now_ns > start_ns_) {
      const auto newest = static_cast<int64_t>(static_cast<double>(now_ns - start_ns_) * 1e-9 *
                                               options_.frame_rate_hz);
      const int64_t oldest_kept = newest - options_.buffer_count + 1;
      if (next_frame_ < oldest_kept) {
        stats_.frames_lost += static_cast<uint64_t>(oldest_kept - next_frame_);
        next_frame_ = oldest_kept;
      }
    }
    if (options_.frames > 0 && next_frame_ >= options_.frames) {
      return FrameResult(
          SourceErrorKind::kEndOfStream,
          spec() + ": end of stream after " + std::to_string(options_.frames) + " frames");
    }
    const int64_t due_ns = TimestampNs(next_frame_);
    if (due_ns > ToHostNs(deadline)) {
      std::this_thread::sleep_until(deadline);
      return FrameResult(SourceErrorKind::kTimeout);
    }
    std::this_thread::sleep_until(Deadline(std::chrono::nanoseconds(due_ns)));
  }
  const int64_t due_ns = TimestampNs(next_frame_);
  Frame frame = pool_->Acquire();
  if (!frame.valid()) {
    // The frame is lost, as a camera with no free buffer loses it.
    ++stats_.frames_lost;
    ++next_frame_;
    return FrameResult(SourceErrorKind::kWrongState,
                       spec() + ": all " + std::to_string(pool_->count()) +
                           " frame buffers are held by the consumer; release frames");
  }
  const int64_t k = next_frame_++;
  RenderFrame(k, frame.mutable_data(), &truth_);
  frame.camera_id = options_.camera.id;
  frame.sequence = static_cast<uint64_t>(k);
  frame.timestamp_ns = due_ns;
  frame.width = options_.camera.width;
  frame.height = options_.camera.height;
  frame.pixel_format = description_.pixel_format;
  frame.stride_bytes = frame.width * BytesPerPixel(frame.pixel_format);
  frame.significant_bits = description_.significant_bits;
  return frame;
}

void SyntheticSource::RenderFrame(int64_t k, std::byte* pixels, SyntheticTruth* truth) noexcept {
  const SyntheticOptions& o = options_;
  const int w = o.camera.width, h = o.camera.height;
  const bool mono8 = o.render.format == ::sepadj::PixelFormat::kMono8;
  const std::vector<std::byte>& background =
      backgrounds_[static_cast<std::size_t>(k % o.noise_frames)];
  std::memcpy(pixels, background.data(), background.size());

  const double t = static_cast<double>(k) / o.frame_rate_hz;
  truth->sequence = static_cast<uint64_t>(k);
  truth->timestamp_ns = TimestampNs(k);
  truth->time_s = t;
  truth->world_from_part = o.scene->PartPose(t);
  o.scene->TargetsAt(t, &truth->targets);
  truth->images.resize(truth->targets.size());

  const Intrinsics& intrinsics = o.camera.intrinsics;
  const Rigid3& cam_from_world = o.camera.cam_from_world;
  const Eigen::Vector3d center = cam_from_world.Center();
  const double reach = 0.5 + kReachSigmas * o.render.psf_sigma_px;
  const double gain = o.render.DnPerE();
  const double max_dn = o.render.MaxValue();
  const double full_well_dn = std::min(max_dn, std::floor(o.render.full_well_e * gain + 0.5));
  // One stream per frame (and camera seed): frame k is the same whenever
  // it is rendered.
  Rng rng(o.seed * 0x9E3779B97F4A7C15ull + static_cast<uint64_t>(k) * 0xBF58476D1CE4E5B9ull + 1);

  for (std::size_t i = 0; i < truth->targets.size(); ++i) {
    const SceneTargetState& target = truth->targets[i];
    SyntheticTargetImage& image = truth->images[i];
    image = SyntheticTargetImage{};
    const Eigen::Vector3d in_cam = cam_from_world * target.xyz;
    if (in_cam.z() <= 0) continue;
    if (const std::optional<Eigen::Vector2d> uv = Project(intrinsics, in_cam)) {
      image.projected_center_px = *uv;
    }
    if ((center - target.xyz).dot(target.normal) <= 0) continue;  // seen from behind
    const DiscTarget disc{target.xyz, target.normal, target.diameter};
    rim_.resize(kCoarseRimPoints);
    if (!ImageDiscRim(intrinsics, cam_from_world, disc, rim_)) continue;
    double perimeter = 0;
    for (std::size_t j = 0; j < rim_.size(); ++j) {
      perimeter += (rim_[(j + 1) % rim_.size()] - rim_[j]).norm();
    }
    rim_.resize(static_cast<std::size_t>(std::clamp(
        static_cast<int>(std::ceil(1.01 * perimeter / o.max_edge_px)), kCoarseRimPoints, 1 << 16)));
    if (!ImageDiscRim(intrinsics, cam_from_world, disc, rim_)) continue;
    Eigen::Vector2d lo = rim_[0], hi = rim_[0];
    for (const Eigen::Vector2d& p : rim_) {
      lo = lo.cwiseMin(p);
      hi = hi.cwiseMax(p);
    }
    const int i0 = std::max(0, static_cast<int>(std::floor(lo.x() - reach)));
    const int i1 = std::min(w - 1, static_cast<int>(std::ceil(hi.x() + reach)));
    const int j0 = std::max(0, static_cast<int>(std::floor(lo.y() - reach)));
    const int j1 = std::min(h - 1, static_cast<int>(std::ceil(hi.y() + reach)));
    if (i0 > i1 || j0 > j1) continue;  // outside the image
    if (const std::optional<RegionMoments> m = PolygonMoments(rim_)) {
      image.diameter_px = 2 * std::sqrt(m->area / std::numbers::pi);
    }
    image.rendered = true;
    const int wx = i1 - i0 + 1, wy = j1 - j0 + 1;
    rim_in_window_.resize(rim_.size());
    const Eigen::Vector2d origin(i0, j0);
    for (std::size_t j = 0; j < rim_.size(); ++j) rim_in_window_[j] = rim_[j] - origin;
    window_e_.assign(static_cast<std::size_t>(wx) * wy, 0.0);
    AddBlurredPolygon(rim_in_window_, o.render.psf_sigma_px, o.max_edge_px, o.signal_e, wx, wy,
                      window_e_.data(), &workspace_);
    for (int r = 0; r < wy; ++r) {
      const double* signal = window_e_.data() + static_cast<std::size_t>(r) * wx;
      const std::size_t row = static_cast<std::size_t>(j0 + r) * w + i0;
      for (int c = 0; c < wx; ++c) {
        const double s = signal[c];
        if (s < 1e-3) continue;
        double dn = mono8 ? static_cast<double>(reinterpret_cast<const uint8_t*>(pixels)[row + c])
                          : static_cast<double>(reinterpret_cast<const uint16_t*>(pixels)[row + c]);
        const double e = dn / gain + s;
        if (e >= o.render.full_well_e) {
          dn = std::max(dn, full_well_dn);
        } else {
          const double noise = o.render.shot_noise ? std::sqrt(s) * rng.Normal() : 0.0;
          dn = std::clamp(std::floor(dn + gain * (s + noise) + 0.5), 0.0, max_dn);
        }
        if (mono8) {
          reinterpret_cast<uint8_t*>(pixels)[row + c] = static_cast<uint8_t>(dn);
        } else {
          reinterpret_cast<uint16_t*>(pixels)[row + c] = static_cast<uint16_t>(dn);
        }
      }
    }
  }
}

}  // namespace sepadj::drivers
