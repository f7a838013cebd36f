// Centroiding of retro-reflective targets: a frame in, image observations
// (sub-pixel centre, its standard deviation, size, peak) out.
//
// Stages, each one pass and allocation-free once the detector is sized:
//
//  1. Background. The frame is cut into tiles of tile_px; in each tile every
//     background_step-th pixel of every background_step-th row is sampled
//     and a clipped mean and standard deviation (median +- 4 robust sigma,
//     so that targets do not enter) give the tile's level and noise (the
//     noise includes quantisation, which is real). A 3x3 median over the
//     tiles removes tiles that a large target fills. kGlobal uses the median
//     level and noise of all tiles everywhere; kLocal each tile's own
//     (uneven lighting). Threshold: level + max(threshold_sigmas * noise,
//     min_threshold_dn).
//  2. Runs and components in one pass over the image: each row is scanned
//     for runs of pixels above the threshold (each pixel against its tile's
//     threshold through a per-pixel threshold row: bit masks of 64 pixels,
//     dark 256-pixel spans skipped with one vectorised test), and each run is joined
//     to the runs of the previous row that touch it (8-connectivity) by
//     union-find on runs. A pass over the runs, not the image, then gives
//     each blob its area, bounding box, peak, saturated-pixel count and
//     binary moments up to second order (closed forms per run).
//  3. Filters, cheapest first, each rejection counted by reason (RejectReason):
//     area, border contact, saturated pixels, bounding-box and moment aspect,
//     fill of the moment ellipse, then (after the local background) contrast
//     and symmetry (third moments, significant against their own noise).
//  4. Centre of each surviving blob: the local background is a plane fitted
//     to an annulus around it and subtracted, J = I - plane; then the
//     centroid in a soft-edged circular aperture of radius
//     R = sqrt(area / pi) + aperture_margin_px, re-centred on its own result
//     (centroid_iterations times):
//
//        c <- c + sum_i a_i w(J_i) (x_i - c) / sum_i a_i w(J_i),
//        a_i = clamp(R + 1/2 - |x_i - c|, 0, 1),  w(J) = J  (or J^2).
//
//     At the fixed point the aperture is centred on the result, so for a
//     centrally symmetric image (an ellipse, blurred) the truncation of the
//     blur tails is symmetric and does not bias the centre; only the pixel
//     sampling does (well below 0.003 px above ~5 px diameter).
//  5. Uncertainty. The fixed point solves F(c, J) = sum a w(J) (x - c) = 0;
//     to first order
//
//        sigma_u^2 = sum_i (a_i w'(J_i) (x_i - c))^2 var_i / (dF/dc)^2,
//        dF/dc = -sum a w(J) + sum_{ramp} w(J) (x - c)^2 / r,
//        var_i = noise_dn^2 + max(J_i, 0) / electrons_per_dn,
//
//     with the tile's noise and, when the camera's gain is given, the shot
//     noise of the target's own signal (without it the estimate is only
//     right for background-limited targets).
//
// Optional corrections: a Prediction may carry the eccentricity error of its
// target (ImagedDisc::EccentricityPx, core/camera/imaged_disc.h), which is
// then subtracted, so that `uv` estimates the projection of the 3D centre.
//
// Windowed mode (tracking): with predictions, only windows of
// radius_px + search_px around them are scanned (same thresholds, from the
// last full-frame background), and a detection found in several windows is
// reported once; Track() runs a full-frame pass every full_frame_interval
// calls to acquire new targets.
//
// Formats: Mono8, and Mono16 with bit_depth significant bits; a pixel at
// 2^bit_depth - 1 counts as saturated. The frame is a borrowed ImageView,
// never copied. Threading: one detector per thread (or camera).
// Real-time path: Detect/DetectWindows/Track allocate nothing, take no lock
// and make no system call; errors (a frame that does not match the size)
// are a Status whose message is only built on failure.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <span>
#include <string_view>
#include <vector>

#include "core/common/image_view.h"
#include "core/common/result.h"

namespace sepadj {

enum class RejectReason : int {
  kTooSmall,     // area < min_area_px (noise, specks)
  kTooLarge,     // area > max_area_px (a lamp, a reflecting surface)
  kBorder,       // touches the image (or search window) border, or its aperture leaves the image
  kSaturated,    // more than max_saturated_px pixels at the format's maximum (glints)
  kElongated,    // bounding-box or moment aspect ratio > max_aspect (cables, edges)
  kLowFill,      // area / area of its moment ellipse < min_fill (rings, irregular shapes)
  kAsymmetric,   // third moments of its image too large (partly occluded targets)
  kLowContrast,  // peak above the local background < min_contrast_dn
  kCount
};
inline constexpr int kRejectReasonCount = static_cast<int>(RejectReason::kCount);
// "too_small", "too_large", "border", "saturated", "elongated", "low_fill",
// "asymmetric", "low_contrast".
std::string_view RejectReasonName(RejectReason reason);

enum class ThresholdMode { kGlobal, kLocal };
enum class CentroidWeighting { kIntensity, kSquared };

struct DetectorOptions {
  // Background and threshold.
  ThresholdMode threshold_mode = ThresholdMode::kLocal;
  int tile_px = 64;               // 16..1024
  int background_step = 8;        // 1..tile_px / 2
  double threshold_sigmas = 6.0;  // > 0
  double min_threshold_dn = 2.0;  // >= 0, floor of the threshold above the background
  // Filters.
  int min_area_px = 5;      // >= 1
  int max_area_px = 5000;   // >= min_area_px
  double max_aspect = 3.0;  // >= 1; a disc seen at 70 deg from its normal: 2.9
  double min_fill = 0.8;    // [0, 1]
  // |normalised third moments| of the background-subtracted blob (its box,
  // re-thresholded against the local background plane): below 0.04 for
  // centrally symmetric targets without noise, 0.07-0.2 for a disc 30-50%
  // occluded. A blob is rejected when its asymmetry exceeds this by 3 of its
  // own noise standard deviations (propagated like sigma_px).
  double max_asymmetry = 0.05;   // >= 0
  int max_saturated_px = 0;      // >= 0
  double min_contrast_dn = 8.0;  // >= 0
  // Centre and uncertainty.
  CentroidWeighting weighting = CentroidWeighting::kIntensity;
  double aperture_margin_px = 1.5;  // [0, 20]
  int centroid_iterations = 2;      // 1..20
  bool background_plane = true;     // fit a plane (gradient), else a level
  double electrons_per_dn = 0;      // camera gain for the shot noise in sigma_px; 0: unknown
  // Windowed mode.
  double search_px = 4.0;        // window half-size beyond the predicted radius, > 0
  int full_frame_interval = 10;  // Track(): every n-th call is a full-frame pass, >= 1
  // Capacity, fixed at Create (no allocation afterwards).
  int max_runs = 1 << 18;
  int max_blobs = 1 << 16;
  int max_detections = 1 << 14;

  // Names the first option out of range and its range.
  Status Validate() const;
};

struct Detection {
  Eigen::Vector2d uv = Eigen::Vector2d::Zero();        // px, spec convention
  Eigen::Vector2d sigma_px = Eigen::Vector2d::Zero();  // standard deviation of u, v
  double diameter_px = 0;  // 2 sqrt(area_px / pi) of the thresholded blob
  double peak = 0;         // DN, raw
  double background = 0;   // DN, local level at the centre
  double flux = 0;         // DN, background-subtracted sum in the aperture
  double snr = 0;          // (peak - background) / noise at the peak
  int area_px = 0;         // thresholded pixels
  int prediction = -1;     // index of the prediction whose window found it, or -1
  Eigen::Vector2d eccentricity_px = Eigen::Vector2d::Zero();  // subtracted from uv
};

// Where a known target is expected (tracking, correspondence).
struct Prediction {
  Eigen::Vector2d uv = Eigen::Vector2d::Zero();
  double radius_px = 5;                                       // expected blob radius
  Eigen::Vector2d eccentricity_px = Eigen::Vector2d::Zero();  // of its imaged disc, or 0
};

struct DetectionSummary {
  bool full_frame = true;
  int windows = 0;
  double background_dn = 0;  // median tile level
  double noise_dn = 0;       // median tile noise
  double threshold_dn = 0;   // median tile threshold
  int runs = 0;
  int blobs = 0;
  int accepted = 0;
  bool overflow = false;  // a capacity was reached: blobs or detections are missing
  std::array<int, kRejectReasonCount> rejected{};
};

class CentroidDetector {
 public:
  // Sized for frames of width x height; all memory is taken here.
  static Result<CentroidDetector> Create(const DetectorOptions& options, int width, int height);

  // Full-frame pass. Error (no detections) when the frame does not match the
  // size or is not a consistent view.
  Status Detect(const ImageView& frame);
  // Windows around `predictions` only, with the background of the last
  // full-frame pass (estimated now if there was none).
  Status DetectWindows(const ImageView& frame, std::span<const Prediction> predictions);
  // DetectWindows, but a full-frame pass on the first call, every
  // full_frame_interval-th call and whenever `predictions` is empty.
  Status Track(const ImageView& frame, std::span<const Prediction> predictions);

  std::span<const Detection> detections() const {
    return {detections_.data(), static_cast<size_t>(detection_count_)};
  }
  const DetectionSummary& summary() const { return summary_; }
  const DetectorOptions& options() const { return options_; }

  // The threshold and background (DN) the last pass used at pixel (u, v).
  double ThresholdAt(int u, int v) const;
  double BackgroundAt(int u, int v) const;

 private:
  struct Run {
    int32_t y, x0, x1;  // x1 inclusive
    int32_t parent;
    int32_t peak;
    int32_t saturated;
  };
  struct Blob {
    int area = 0, runs = 0;
    int first_run = -1, last_run = -1;   // the blob's runs, linked by run_next_
    int x0 = 0, y0 = 0, x1 = 0, y1 = 0;  // inclusive bounding box
    int peak = 0, saturated = 0;
    // Binary moments: sums of x, y, x^2, xy, y^2 about the blob's first
    // pixel (kept small for precision).
    double ox = 0, oy = 0;
    std::array<double, 5> m{};
  };

  CentroidDetector(const DetectorOptions& options, int width, int height);

  Status CheckFrame(const ImageView& frame) const;
  template <class Pixel>
  void EstimateBackground(const ImageView& frame);
  // Scans [u0, u1] x [v0, v1] into runs_ (from 0); false on overflow.
  template <class Pixel>
  bool ScanRuns(const ImageView& frame, int u0, int v0, int u1, int v1);
  void LabelBlobs();
  template <class Pixel>
  void MeasureBlobs(const ImageView& frame, int u0, int v0, int u1, int v1, int prediction,
                    const Eigen::Vector2d& eccentricity_px);
  template <class Pixel>
  // `centroid`: the blob's binary centroid (from its moments).
  bool Measure(const ImageView& frame, const Blob& blob, const Eigen::Vector2d& centroid,
               Detection* out);
  template <class Pixel>
  Status Process(const ImageView& frame, std::span<const Prediction> predictions, bool full_frame);
  void Reject(RejectReason reason) { ++summary_.rejected[static_cast<int>(reason)]; }

  DetectorOptions options_;
  int width_ = 0, height_ = 0;
  int tiles_x_ = 0, tiles_y_ = 0;
  bool have_background_ = false;
  std::vector<float> tile_level_, tile_noise_, tile_threshold_, tile_scratch_;
  std::vector<int32_t> tile_threshold_int_;
  std::vector<uint16_t> samples_;
  // The scan's per-pixel thresholds of a row of tiles (Mono8 or Mono16
  // words), width + 64 pixels.
  std::vector<uint8_t> threshold_row_;
  std::vector<Run> runs_;
  int run_count_ = 0;
  std::vector<Blob> blobs_;
  int blob_count_ = 0;
  std::vector<int32_t> run_blob_;
  std::vector<int32_t> run_next_;
  std::vector<Detection> detections_;
  int detection_count_ = 0;
  // Windowed passes: the detections by tile of their position (heads, -1:
  // none, and links), to find one already reported by an overlapping window.
  std::vector<int32_t> tile_detections_, next_detection_;
  int track_calls_ = 0;
  DetectionSummary summary_;
};

}  // namespace sepadj
