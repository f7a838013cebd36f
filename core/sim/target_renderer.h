// Renderer of frames of circular retro-reflective targets, with the ground
// truth a test of the centroiding needs. Used by tests, benchmarks, the
// `sepadj render` command and (later) the synthetic camera.
//
// Image formation, in electrons (e-) per pixel, pixel (i, j) centred at
// integer coordinates (the spec's convention):
//
//   E(i, j) = B(i, j) + sum_t  S_t * integral over pixel (i, j) of (D_t * PSF)
//
// D_t is the indicator of target t's imaged region (the projection of its rim
// through the full camera model, distortion included, optionally clipped by
// an occluding half-plane), PSF a normalised Gaussian of std dev
// psf_sigma_px (defocus), S_t the target's signal (e- per pixel fully inside
// it), B the background: a level and a gradient. Pixel area sampling is
// exact in the sense that the pixel integral of the blurred indicator is
// computed, not a point sample: with the separable kernel
// g(s) = Phi((s + 1/2) / sigma) - Phi((s - 1/2) / sigma) (a unit pixel box
// convolved with the 1-D Gaussian) and its primitive
// G(s) = Psi(s + 1/2) - Psi(s - 1/2), Psi(u) = u Phi(u/sigma) + sigma phi(u/sigma),
// Green's theorem turns the area integral over D into a line integral over
// its boundary:
//
//   integral_D g(x - i) g(y - j) dx dy = oint_dD G(x - i) g(y - j) dy,
//
// evaluated with the midpoint rule on the rim polygon, whose edges are at
// most max_edge_px long (error O(edge^2), far below 1e-4 px in the centre of
// any target larger than a pixel). Only a window around each target is
// touched.
//
// Exposure: shot noise (Poisson on E), read noise (Gaussian, read_noise_e),
// saturation at full_well_e, conversion to DN (dn_per_e) with rounding,
// clamped to the format's range (Mono8 0..255, Mono16 0..2^bit_depth - 1).
//
// Ground truth per target: the exact projection of the 3D centre, and apart
// from it the centroid of the imaged region (for a camera without
// distortion, the centre of the imaged ellipse); their difference is the
// eccentricity error (core/camera/imaged_disc.h).
//
// Distractors, drawn with the same optics: glints (tiny, far brighter than a
// target, saturated), elongated blobs (image-space ellipses of large aspect,
// a cable or an edge), targets cut by the image border (just place them
// there), partly occluded targets (a half-plane in the image removes part of
// the region before the blur, as a real occluder in front of the lens would).
//
// Not for the real-time path: allocates.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <optional>
#include <span>
#include <vector>

#include "core/camera/camera_model.h"
#include "core/camera/imaged_disc.h"
#include "core/common/image_view.h"
#include "core/common/result.h"
#include "core/geometry/rigid.h"

namespace sepadj {

struct RenderCamera {
  Intrinsics intrinsics;
  Rigid3 cam_from_world;
  int width = 0, height = 0;  // px
};

// An occluder in front of the target: removes the part of the imaged region
// where (uv - point_px) . normal_px > 0.
struct ImageHalfPlane {
  Eigen::Vector2d point_px = Eigen::Vector2d::Zero();
  Eigen::Vector2d normal_px = Eigen::Vector2d::UnitX();
};

struct SceneTarget {
  int64_t id = 0;
  DiscTarget disc;
  double signal_e = 2000;  // e- in a pixel fully inside the (unblurred) target, > 0
  std::optional<ImageHalfPlane> occluder;
};

// An image-space elliptical blob (glint, reflection of a cable, ...).
struct ImageBlob {
  Eigen::Vector2d center_px = Eigen::Vector2d::Zero();
  double semi_major_px = 1, semi_minor_px = 1;
  double angle_rad = 0;  // of the major axis, from +u towards +v
  double signal_e = 2000;
};

struct RenderScene {
  std::vector<SceneTarget> targets;
  std::vector<ImageBlob> blobs;
};

struct RenderOptions {
  PixelFormat format = PixelFormat::kMono8;
  int bit_depth = 8;          // Mono8: 8; Mono16: 9..16 (12: 12-bit camera)
  double psf_sigma_px = 0.8;  // Gaussian defocus, >= 0.25 (any real lens blurs)
  double background_e = 100;  // at the image centre, >= 0
  Eigen::Vector2d background_gradient_e_per_px = Eigen::Vector2d::Zero();
  double read_noise_e = 5;  // >= 0
  bool shot_noise = true;
  double full_well_e = 4000;  // > 0
  double dn_per_e = 0;        // > 0; 0: full well maps to the format's maximum
  double max_edge_px = 0.05;  // boundary polygon edge, (0, 0.5]
  uint64_t seed = 1;

  Status Validate() const;
  double DnPerE() const;
  int MaxValue() const { return (1 << bit_depth) - 1; }
};

struct TargetTruth {
  int64_t id = 0;
  bool visible = false;  // in front of the camera, facing it, region inside the window
  Eigen::Vector2d projected_center_px = Eigen::Vector2d::Zero();
  Eigen::Vector2d region_centroid_px = Eigen::Vector2d::Zero();  // unoccluded region
  double area_px2 = 0;
  double diameter_px = 0;      // 2 sqrt(area / pi)
  bool cut_by_border = false;  // some of its blurred image falls outside the frame
  bool occluded = false;
  double occluded_fraction = 0;  // of the region's area
  // Noise-free peak above the background (e-, DN) and the peak SNR: peak
  // signal over the noise standard deviation at the peak (shot noise of
  // signal and background, read noise, quantisation).
  double peak_signal_e = 0;
  double peak_signal_dn = 0;
  double peak_snr = 0;
  bool saturated = false;  // the noise-free peak reaches the full well
};

// Noise-free image in electrons, and the truth.
struct Irradiance {
  int width = 0, height = 0;
  std::vector<double> electrons;   // row-major, width * height
  std::vector<TargetTruth> truth;  // one per scene target, same order
};

// An owning frame; view() borrows it.
struct RenderedFrame {
  int width = 0, height = 0;
  PixelFormat format = PixelFormat::kMono8;
  int bit_depth = 8;
  std::vector<uint8_t> mono8;
  std::vector<uint16_t> mono16;
  ImageView view() const;
};

Result<Irradiance> RenderIrradiance(const RenderCamera& camera, const RenderScene& scene,
                                    const RenderOptions& options);

// Noise, saturation and quantisation of an irradiance; `seed` overrides
// options.seed (to draw many noisy frames of one scene).
RenderedFrame Expose(const Irradiance& irradiance, const RenderOptions& options, uint64_t seed);

// Both steps with options.seed.
struct RenderedScene {
  RenderedFrame frame;
  std::vector<TargetTruth> truth;
};
Result<RenderedScene> Render(const RenderCamera& camera, const RenderScene& scene,
                             const RenderOptions& options);

// A field of targets for tests, benchmarks and `sepadj render`: a camera at
// the origin looking along +z (either model, realistic distortion), and
// `targets` discs on a jittered grid over the image (one per cell, at a
// random sub-pixel position, never overlapping), each `distance` away with a
// random image diameter in [min_diameter_px, max_diameter_px] and a random
// tilt of its normal up to max_tilt_deg from the line of sight. Distractors
// come in their own cells: glints (saturating specks), elongated blobs,
// crosses (two crossed bars: a non-convex blob), targets occluded by 30-50%
// and targets cut by the image border. Target ids are 1..targets, then the
// occluded and border targets.
struct TargetFieldOptions {
  int width = 1024, height = 1024;  // 64..20000
  CameraModel model = CameraModel::kOpenCv;
  bool distortion = true;
  int targets = 100;                                 // 0..100000
  double min_diameter_px = 6, max_diameter_px = 12;  // 1..500
  double max_tilt_deg = 40;                          // 0..80
  double distance = 1000;                            // network unit, > 0
  double signal_e = 3000;                            // of every target and blob
  int glints = 0, elongated = 0, crosses = 0, occluded = 0, border = 0;
  uint64_t seed = 1;
  Status Validate() const;
};
struct TargetField {
  RenderCamera camera;
  RenderScene scene;
  int target_count = 0;  // the first target_count scene targets are the unoccluded, inner ones
};
Result<TargetField> MakeTargetField(const TargetFieldOptions& options);

// The pixel integral of the PSF-blurred indicator of a simple polygon
// (either orientation), times `scale`, added into `image` (row-major,
// width x height) over the window that the blur can reach; edges longer than
// max_edge_px are subdivided. Returns the largest value added (the noise-free
// peak). Exposed for tests.
double AddBlurredPolygon(const std::vector<Eigen::Vector2d>& polygon, double psf_sigma_px,
                         double max_edge_px, double scale, int width, int height,
                         std::vector<double>* image);

// Scratch memory of the workspace form below: it grows to the largest
// polygon and window seen, then is reused (no allocation after that).
struct BlurWorkspace {
  std::vector<Eigen::Vector3d> pieces;  // (x_mid, y_mid, dy) of the subdivided edges
  std::vector<double> gx, gy, window;
};
// The same into `image` (row-major, width x height, not resized), with the
// scratch in `workspace`: allocation-free once the workspace is large
// enough. The synthetic camera renders each target into a small window
// with it (polygon in window coordinates).
double AddBlurredPolygon(std::span<const Eigen::Vector2d> polygon, double psf_sigma_px,
                         double max_edge_px, double scale, int width, int height, double* image,
                         BlurWorkspace* workspace);

}  // namespace sepadj
