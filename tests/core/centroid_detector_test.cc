#include "core/detect/centroid_detector.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numeric>
#include <opencv2/imgproc.hpp>

#include "core/sim/rng.h"
#include "core/sim/target_renderer.h"
#include "tests/support/allocation_counter.h"
#include "tests/support/sanitizer.h"

namespace sepadj {
namespace {

// A field of targets rendered once with unit signal and no background, so
// that one geometry can be exposed at many signal levels.
struct UnitField {
  TargetField field;
  Irradiance unit;
};

UnitField RenderUnitField(TargetFieldOptions field_options, double psf_sigma_px) {
  field_options.signal_e = 1;
  UnitField out;
  Result<TargetField> field = MakeTargetField(field_options);
  EXPECT_TRUE(field.ok()) << field.error().message;
  out.field = std::move(field).value();
  RenderOptions render;
  render.psf_sigma_px = psf_sigma_px;
  render.background_e = 0;
  Result<Irradiance> unit = RenderIrradiance(out.field.camera, out.field.scene, render);
  EXPECT_TRUE(unit.ok()) << unit.error().message;
  out.unit = std::move(unit).value();
  return out;
}

// Exposure of a unit field at signal_e per target on background_e (plus a
// gradient), 8-bit or 12-bit; full well a little above the brightest level.
struct Exposure {
  RenderOptions options;
  RenderedFrame frame;
  std::vector<double> peak_snr;  // per scene target
};

RenderOptions ExposureOptions(PixelFormat format, double signal_e, double background_e) {
  RenderOptions o;
  o.format = format;
  o.bit_depth = format == PixelFormat::kMono8 ? 8 : 12;
  o.background_e = background_e;
  o.read_noise_e = 5;
  o.full_well_e = 1.3 * (signal_e + background_e);
  return o;
}

Irradiance Scaled(const UnitField& f, double signal_e, double background_e,
                  const Eigen::Vector2d& gradient = Eigen::Vector2d::Zero()) {
  Irradiance e = f.unit;
  const int w = e.width, h = e.height;
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) {
      const double b = background_e + gradient.dot(Eigen::Vector2d(u - w / 2.0, v - h / 2.0));
      double& x = e.electrons[static_cast<size_t>(v) * w + u];
      x = std::max(0.0, b) + signal_e * x;
    }
  }
  return e;
}

double PeakSnr(const RenderOptions& o, double peak_e, double background_e) {
  const double q = 1.0 / o.DnPerE();
  return peak_e / std::sqrt(peak_e + background_e + o.read_noise_e * o.read_noise_e + q * q / 12);
}

DetectorOptions OptionsFor(const RenderOptions& o) {
  DetectorOptions d;
  d.electrons_per_dn = 1.0 / o.DnPerE();
  return d;
}

CentroidDetector MakeDetector(const DetectorOptions& options, int width, int height) {
  Result<CentroidDetector> d = CentroidDetector::Create(options, width, height);
  EXPECT_TRUE(d.ok()) << d.error().message;
  return std::move(d).value();
}

// Index of the detection nearest to uv within max_px, or -1.
int Nearest(std::span<const Detection> detections, const Eigen::Vector2d& uv, double max_px) {
  int best = -1;
  double best_d2 = max_px * max_px;
  for (size_t i = 0; i < detections.size(); ++i) {
    const double d2 = (detections[i].uv - uv).squaredNorm();
    if (d2 < best_d2) {
      best_d2 = d2;
      best = static_cast<int>(i);
    }
  }
  return best;
}

struct ErrorStats {
  int n = 0, missed = 0, unmatched = 0;
  Eigen::Vector2d bias = Eigen::Vector2d::Zero(), rms = Eigen::Vector2d::Zero();
  double min_snr = 1e300;
};

// Errors of the detections against the region centroids of the first
// target_count (inner, unoccluded) targets with diameter in [dmin, dmax].
ErrorStats Compare(std::span<const Detection> detections, const std::vector<TargetTruth>& truth,
                   int target_count, const std::vector<double>& snr, double dmin = 0,
                   double dmax = 1e9) {
  ErrorStats s;
  std::vector<bool> used(detections.size(), false);
  for (int t = 0; t < target_count; ++t) {
    const TargetTruth& tr = truth[t];
    const int k = Nearest(detections, tr.region_centroid_px, 1.0);
    if (k >= 0) used[k] = true;
    if (tr.diameter_px < dmin || tr.diameter_px > dmax) continue;
    if (k < 0) {
      ++s.missed;
      continue;
    }
    const Eigen::Vector2d e = detections[k].uv - tr.region_centroid_px;
    s.bias += e;
    s.rms += e.cwiseProduct(e);
    s.min_snr = std::min(s.min_snr, snr[t]);
    ++s.n;
  }
  for (bool u : used) s.unmatched += !u;
  if (s.n > 0) {
    s.bias /= s.n;
    s.rms = (s.rms / s.n).cwiseSqrt();
  }
  return s;
}

std::vector<double> Snrs(const UnitField& f, const RenderOptions& o, double signal_e,
                         double background_e) {
  std::vector<double> out;
  for (const TargetTruth& t : f.unit.truth) {
    out.push_back(PeakSnr(o, signal_e * t.peak_signal_e, background_e));
  }
  return out;
}

TEST(CentroidDetector, AccuracyOnSixToTwelvePixelTargetsAtPeakSnr50) {
#if defined(SEPADJ_ASAN)
  GTEST_SKIP() << "statistics over hundreds of rendered targets: run in the release tree (the "
                  "detector's code paths run under the sanitizers in the other tests; CI time)";
#endif
  // The DESIGN.md goal: RMS <= 0.012 px and |bias| <= 0.003 px on 6-12 px
  // targets at peak SNR >= 50, 8-bit and 12-bit, against the centre of the
  // imaged region (not the projected centre: the eccentricity is the
  // geometry's, not the centroid's).
  TargetFieldOptions fo;
  fo.width = 800;
  fo.height = 800;
  fo.targets = 324;
  fo.seed = 11;
  std::printf("  format  blur  targets  min SNR   RMS u    RMS v    bias u   bias v\n");
  // Signal per blur such that the faintest peak is just above SNR 50.
  for (const auto& [blur, signal] : {std::pair{0.5, 2750.0}, {1.0, 2850.0}, {2.0, 4150.0}}) {
    fo.seed += 1;
    const UnitField f = RenderUnitField(fo, blur);
    for (const PixelFormat format : {PixelFormat::kMono8, PixelFormat::kMono16}) {
      const double background = 100;
      const RenderOptions o = ExposureOptions(format, signal, background);
      const RenderedFrame frame = Expose(Scaled(f, signal, background), o, 5);
      CentroidDetector detector = MakeDetector(OptionsFor(o), frame.width, frame.height);
      ASSERT_TRUE(detector.Detect(frame.view()).ok());
      const std::vector<double> snr = Snrs(f, o, signal, background);
      const ErrorStats s =
          Compare(detector.detections(), f.unit.truth, f.field.target_count, snr, 6, 12);
      std::printf("  %-6s  %4.1f  %7d  %7.1f  %.4f   %.4f  %+.4f  %+.4f\n",
                  format == PixelFormat::kMono8 ? "mono8" : "mono12", blur, s.n, s.min_snr,
                  s.rms.x(), s.rms.y(), s.bias.x(), s.bias.y());
      EXPECT_EQ(s.missed, 0);
      EXPECT_EQ(s.unmatched, 0);
      EXPECT_GT(s.n, 250);
      EXPECT_GE(s.min_snr, 50);
      EXPECT_LE(s.rms.maxCoeff(), 0.012) << "blur " << blur;
      EXPECT_LE(s.bias.cwiseAbs().maxCoeff(), 0.003) << "blur " << blur;
    }
  }
}

// Runs Detect over many noisy exposures of one field and compares, per
// target, the scatter of the centres with the predicted sigma_px.
void ExpectSigmaMatchesScatter(PixelFormat format, double signal, double blur, double min_diameter,
                               uint64_t seed) {
  TargetFieldOptions fo;
  fo.width = 640;
  fo.height = 640;
  fo.targets = 100;
  fo.min_diameter_px = min_diameter;
  fo.max_diameter_px = 16;
  fo.seed = seed;
  const UnitField f = RenderUnitField(fo, blur);
  const double background = 150;
  const RenderOptions o = ExposureOptions(format, signal, background);
  const Irradiance irradiance = Scaled(f, signal, background);
  CentroidDetector detector = MakeDetector(OptionsFor(o), fo.width, fo.height);
  constexpr int kExposures = 40;
  const int n = f.field.target_count;
  std::vector<Eigen::Vector2d> sum(n, Eigen::Vector2d::Zero()), sum2(n, Eigen::Vector2d::Zero()),
      predicted_var(n, Eigen::Vector2d::Zero());
  std::vector<int> count(n, 0);
  for (int e = 0; e < kExposures; ++e) {
    const RenderedFrame frame = Expose(irradiance, o, 1000 + e);
    ASSERT_TRUE(detector.Detect(frame.view()).ok());
    for (int t = 0; t < n; ++t) {
      const int k = Nearest(detector.detections(), f.unit.truth[t].region_centroid_px, 1.0);
      if (k < 0) continue;
      const Detection& d = detector.detections()[k];
      const Eigen::Vector2d x = d.uv - f.unit.truth[t].region_centroid_px;
      sum[t] += x;
      sum2[t] += x.cwiseProduct(x);
      predicted_var[t] += d.sigma_px.cwiseProduct(d.sigma_px);
      ++count[t];
    }
  }
  double empirical = 0, predicted = 0;
  int within = 0, targets = 0;
  for (int t = 0; t < n; ++t) {
    ASSERT_EQ(count[t], kExposures) << "target " << t << " not always found";
    const Eigen::Vector2d mean = sum[t] / kExposures;
    const Eigen::Vector2d var =
        (sum2[t] / kExposures - mean.cwiseProduct(mean)) * kExposures / (kExposures - 1.0);
    const Eigen::Vector2d pred = predicted_var[t] / kExposures;
    empirical += var.sum();
    predicted += pred.sum();
    // Each target's ratio scatters by ~1/sqrt(2 * 2 * 39) = 8% around 1.
    const double ratio = std::sqrt(var.sum() / pred.sum());
    within += ratio > 0.7 && ratio < 1.3;
    ++targets;
  }
  const double pooled = std::sqrt(empirical / predicted);
  std::printf(
      "  %s signal %.0f e- blur %.1f: observed / predicted sigma = %.3f (%d of %d targets "
      "within 30%%)\n",
      format == PixelFormat::kMono8 ? "mono8" : "mono12", signal, blur, pooled, within, targets);
  EXPECT_NEAR(pooled, 1.0, 0.2);
  EXPECT_GE(within, 0.95 * targets);
}

TEST(CentroidDetector, PredictedSigmaMatchesObservedScatter) {
#if defined(SEPADJ_ASAN)
  GTEST_SKIP() << "statistics over hundreds of rendered targets: run in the release tree (the "
                  "detector's code paths run under the sanitizers in the other tests; CI time)";
#endif
  ExpectSigmaMatchesScatter(PixelFormat::kMono8, 3000, 1.0, 5, 21);  // peak SNR ~ 50
  ExpectSigmaMatchesScatter(PixelFormat::kMono16, 500, 0.7, 7, 22);  // ~ 15, background matters
  ExpectSigmaMatchesScatter(PixelFormat::kMono16, 20000, 1.5, 5,
                            23);  // ~ 140, shot noise dominates
}

TEST(CentroidDetector, EveryDistractorIsRejectedByItsReasonAndTargetsSurvive) {
  TargetFieldOptions fo;
  fo.width = 900;
  fo.height = 900;
  fo.targets = 40;
  fo.glints = 6;
  fo.elongated = 6;
  fo.crosses = 6;
  fo.occluded = 6;
  fo.border = 6;
  fo.seed = 31;
  Result<TargetField> field = MakeTargetField(fo);
  ASSERT_TRUE(field.ok()) << field.error().message;
  const RenderOptions o = ExposureOptions(PixelFormat::kMono8, 3000, 100);
  Result<RenderedScene> r = Render(field->camera, field->scene, o);
  ASSERT_TRUE(r.ok());
  CentroidDetector detector = MakeDetector(OptionsFor(o), fo.width, fo.height);
  ASSERT_TRUE(detector.Detect(r->frame.view()).ok());
  const DetectionSummary& s = detector.summary();
  auto rejected = [&s](RejectReason reason) { return s.rejected[static_cast<int>(reason)]; };
  EXPECT_EQ(rejected(RejectReason::kSaturated), 6);
  EXPECT_EQ(rejected(RejectReason::kElongated), 6);
  EXPECT_EQ(rejected(RejectReason::kLowFill), 6);
  EXPECT_EQ(rejected(RejectReason::kAsymmetric), 6);
  EXPECT_EQ(rejected(RejectReason::kBorder), 6);
  EXPECT_EQ(s.accepted, 40);
  for (int t = 0; t < field->target_count; ++t) {
    EXPECT_GE(Nearest(detector.detections(), r->truth[t].region_centroid_px, 0.1), 0) << t;
  }
  for (size_t t = field->target_count; t < r->truth.size(); ++t) {
    EXPECT_LT(Nearest(detector.detections(), r->truth[t].projected_center_px, 5.0), 0) << t;
  }
  for (const ImageBlob& b : field->scene.blobs) {
    EXPECT_LT(Nearest(detector.detections(), b.center_px, 5.0), 0);
  }
}

TEST(CentroidDetector, OccludedTargetsAreRejectedAsAsymmetric) {
  // 30-50% of each disc hidden by a straight edge, at peak SNR ~ 50.
  TargetFieldOptions fo;
  fo.width = 900;
  fo.height = 900;
  fo.targets = 0;
  fo.occluded = 100;
  fo.seed = 32;
  Result<TargetField> field = MakeTargetField(fo);
  ASSERT_TRUE(field.ok()) << field.error().message;
  const RenderOptions o = ExposureOptions(PixelFormat::kMono8, 3000, 100);
  Result<RenderedScene> r = Render(field->camera, field->scene, o);
  ASSERT_TRUE(r.ok());
  CentroidDetector detector = MakeDetector(OptionsFor(o), fo.width, fo.height);
  ASSERT_TRUE(detector.Detect(r->frame.view()).ok());
  const int asymmetric = detector.summary().rejected[static_cast<int>(RejectReason::kAsymmetric)];
  std::printf("  occluded 30-50%%: %d of 100 rejected as asymmetric, %d accepted\n", asymmetric,
              detector.summary().accepted);
  EXPECT_GE(asymmetric, 95);
}

// A hand-made scene on a 400 x 300 frame: image-space blobs only.
RenderedFrame BlobFrame(const std::vector<ImageBlob>& blobs, const RenderOptions& o) {
  RenderCamera camera;
  camera.width = 400;
  camera.height = 300;
  camera.intrinsics[opencv_index::kFx] = camera.intrinsics[opencv_index::kFy] = 500;
  RenderScene scene;
  scene.blobs = blobs;
  Result<RenderedScene> r = Render(camera, scene, o);
  EXPECT_TRUE(r.ok());
  return std::move(r)->frame;
}

TEST(CentroidDetector, SizeAndContrastFilters) {
  const RenderOptions o = ExposureOptions(PixelFormat::kMono8, 3000, 100);
  const RenderedFrame frame = BlobFrame({{{60, 60}, 0.5, 0.5, 0, 1500},  // speck: too small
                                         {{250, 150}, 60, 60, 0, 3000},  // lamp: too large
                                         {{60, 240}, 4, 4, 0, 700},      // faint: low contrast
                                         {{140, 60}, 4, 4, 0, 3000}},    // a target
                                        o);
  DetectorOptions options = OptionsFor(o);
  options.min_area_px = 12;      // the blurred speck covers fewer pixels
  options.min_contrast_dn = 60;  // the faint one peaks ~45 DN above the background
  CentroidDetector detector = MakeDetector(options, 400, 300);
  ASSERT_TRUE(detector.Detect(frame.view()).ok());
  const DetectionSummary& s = detector.summary();
  EXPECT_EQ(s.rejected[static_cast<int>(RejectReason::kTooSmall)], 1);
  EXPECT_EQ(s.rejected[static_cast<int>(RejectReason::kTooLarge)], 1);
  EXPECT_EQ(s.rejected[static_cast<int>(RejectReason::kLowContrast)], 1);
  ASSERT_EQ(s.accepted, 1);
  EXPECT_LT((detector.detections()[0].uv - Eigen::Vector2d(140, 60)).norm(), 0.01);
  // Every reason has a distinct name.
  for (int a = 0; a < kRejectReasonCount; ++a) {
    for (int b = a + 1; b < kRejectReasonCount; ++b) {
      EXPECT_NE(RejectReasonName(static_cast<RejectReason>(a)),
                RejectReasonName(static_cast<RejectReason>(b)));
    }
  }
}

TEST(CentroidDetector, SaturatedTargetsAreRejectedUnlessAllowed) {
  RenderOptions o = ExposureOptions(PixelFormat::kMono16, 3000, 100);
  o.full_well_e = 2000;  // the target's plateau clips
  const RenderedFrame frame = BlobFrame({{{200, 150}, 5, 5, 0, 3000}}, o);
  DetectorOptions options = OptionsFor(o);
  CentroidDetector strict = MakeDetector(options, 400, 300);
  ASSERT_TRUE(strict.Detect(frame.view()).ok());
  EXPECT_EQ(strict.summary().rejected[static_cast<int>(RejectReason::kSaturated)], 1);
  EXPECT_EQ(strict.summary().accepted, 0);
  options.max_saturated_px = 1000;
  CentroidDetector lenient = MakeDetector(options, 400, 300);
  ASSERT_TRUE(lenient.Detect(frame.view()).ok());
  ASSERT_EQ(lenient.summary().accepted, 1);
  // A clipped symmetric blob is still centred (the clipping is symmetric too).
  EXPECT_LT((lenient.detections()[0].uv - Eigen::Vector2d(200, 150)).norm(), 0.02);
}

TEST(CentroidDetector, PeaksAndSaturatedCountsAreThoseOfTheBlobsOwnPixels) {
  // The Mono8 scan takes a run's peak and its pixels at the format's
  // maximum from masks of its 64-pixel block (the frame's last, partial
  // block pixel by pixel). Pairs of targets 16 px apart in a row, the one
  // on the left brighter, so that a block holds pixels of both: each
  // detection's peak must be the largest pixel of its own 8-connected
  // component of `pixel > ThresholdAt(u, v)`, and the saturated-pixel
  // filter must count the component's own pixels at 255. Pairs within a
  // block, across block borders (64, 128, 320) and across the border of the
  // partial block (384..399).
  RenderOptions o = ExposureOptions(PixelFormat::kMono8, 3000, 100);
  std::vector<ImageBlob> blobs;
  const double left_x[] = {20, 56, 120, 200, 312, 368};
  const double signal[] = {3900, 4500, 6000, 2000, 8000, 4100};
  for (int k = 0; k < 6; ++k) {
    const double y = 30 + 45 * k;
    blobs.push_back({{left_x[k], y}, 4, 4, 0, signal[k]});
    blobs.push_back({{left_x[k] + 16, y}, 4, 4, 0, signal[k] * 0.4});
  }
  const RenderedFrame frame = BlobFrame(blobs, o);
  DetectorOptions options = OptionsFor(o);
  options.max_saturated_px = 1000;
  CentroidDetector lenient = MakeDetector(options, 400, 300);
  ASSERT_TRUE(lenient.Detect(frame.view()).ok());
  auto reasons = [](const DetectionSummary& summary) {
    std::string text;
    for (int r = 0; r < kRejectReasonCount; ++r) {
      text += " " + std::string(RejectReasonName(static_cast<RejectReason>(r))) + " " +
              std::to_string(summary.rejected[r]);
    }
    return text;
  };
  ASSERT_EQ(lenient.summary().accepted, 12) << reasons(lenient.summary());
  cv::Mat image(300, 400, CV_8UC1, const_cast<uint8_t*>(frame.mono8.data()));
  cv::Mat above(300, 400, CV_8U);
  for (int v = 0; v < 300; ++v) {
    for (int u = 0; u < 400; ++u) {
      above.at<uint8_t>(v, u) = image.at<uint8_t>(v, u) > lenient.ThresholdAt(u, v) ? 255 : 0;
    }
  }
  cv::Mat labels;
  const int n = cv::connectedComponents(above, labels, 8);
  std::vector<int> peak(n, 0), saturated(n, 0);
  for (int v = 0; v < 300; ++v) {
    for (int u = 0; u < 400; ++u) {
      const int l = labels.at<int>(v, u), x = image.at<uint8_t>(v, u);
      peak[l] = std::max(peak[l], x);
      saturated[l] += x == 255;
    }
  }
  int with_few = 0, with_many = 0, dim_beside_brighter = 0;
  for (const Detection& d : lenient.detections()) {
    const int l = labels.at<int>(static_cast<int>(std::lround(d.uv.y())),
                                 static_cast<int>(std::lround(d.uv.x())));
    ASSERT_GT(l, 0);
    EXPECT_EQ(d.peak, peak[l]) << "at " << d.uv.transpose();
    with_few += saturated[l] > 0 && saturated[l] <= 4;
    with_many += saturated[l] > 4;
    dim_beside_brighter += peak[l] < 255;
  }
  EXPECT_GT(with_few, 0);
  EXPECT_GT(with_many, 0);
  EXPECT_GE(dim_beside_brighter, 6);
  options.max_saturated_px = 4;
  CentroidDetector strict = MakeDetector(options, 400, 300);
  ASSERT_TRUE(strict.Detect(frame.view()).ok());
  EXPECT_EQ(strict.summary().rejected[static_cast<int>(RejectReason::kSaturated)], with_many);
  EXPECT_EQ(strict.summary().accepted, 12 - with_many);
  std::printf("  %d of 12 targets with 1-4 saturated pixels, %d with more\n", with_few, with_many);
}

TEST(CentroidDetector, WindowedModeFindsThePredictedTargetsExactlyAsTheFullFrame) {
  TargetFieldOptions fo;
  fo.width = 640;
  fo.height = 480;
  fo.targets = 60;
  fo.seed = 41;
  Result<TargetField> field = MakeTargetField(fo);
  ASSERT_TRUE(field.ok());
  const RenderOptions o = ExposureOptions(PixelFormat::kMono8, 3000, 100);
  Result<RenderedScene> r = Render(field->camera, field->scene, o);
  ASSERT_TRUE(r.ok());
  DetectorOptions options = OptionsFor(o);
  options.full_frame_interval = 3;
  CentroidDetector detector = MakeDetector(options, fo.width, fo.height);
  ASSERT_TRUE(detector.Detect(r->frame.view()).ok());
  ASSERT_EQ(detector.summary().accepted, 60);
  const std::vector<Detection> full(detector.detections().begin(), detector.detections().end());
  std::vector<Prediction> predictions;
  for (int t = 0; t < 30; ++t) {  // half the targets, predicted 1.5 px off
    Prediction p;
    p.uv = r->truth[t].region_centroid_px + Eigen::Vector2d(1.2, -0.9);
    p.radius_px = r->truth[t].diameter_px / 2;
    predictions.push_back(p);
  }
  predictions.push_back(predictions[0]);  // twice: reported once
  ASSERT_TRUE(detector.DetectWindows(r->frame.view(), predictions).ok());
  EXPECT_FALSE(detector.summary().full_frame);
  EXPECT_EQ(detector.summary().windows, 31);
  ASSERT_EQ(detector.summary().accepted, 30);
  for (const Detection& d : detector.detections()) {
    ASSERT_GE(d.prediction, 0);
    const int k = Nearest(full, d.uv, 0.5);
    ASSERT_GE(k, 0);
    EXPECT_EQ(d.uv, full[k].uv);  // same pixels, same arithmetic
    EXPECT_EQ(d.sigma_px, full[k].sigma_px);
    EXPECT_LT((d.uv - r->truth[d.prediction].region_centroid_px).norm(), 0.05);
  }
  // Track: a full-frame pass on the first call and every 3rd.
  std::vector<bool> pattern;
  for (int call = 0; call < 7; ++call) {
    ASSERT_TRUE(detector.Track(r->frame.view(), predictions).ok());
    pattern.push_back(detector.summary().full_frame);
    EXPECT_EQ(detector.summary().accepted, pattern.back() ? 60 : 30);
  }
  EXPECT_EQ(pattern, (std::vector<bool>{true, false, false, true, false, false, true}));
  ASSERT_TRUE(detector.Track(r->frame.view(), {}).ok());
  EXPECT_TRUE(detector.summary().full_frame);  // nothing predicted: acquire
}

TEST(CentroidDetector, UnevenBackgroundNeedsTheLocalThresholdAndThePlane) {
  TargetFieldOptions fo;
  fo.width = 800;
  fo.height = 800;
  fo.targets = 200;
  fo.seed = 51;
  const UnitField f = RenderUnitField(fo, 1.0);
  // Background from ~0 to ~3000 e- across the image (a lamp to one side).
  const double signal = 6000, background = 1500;
  const Eigen::Vector2d gradient(3.7, 0.5);
  RenderOptions o = ExposureOptions(PixelFormat::kMono16, signal, background);
  o.full_well_e = 12000;
  const RenderedFrame frame = Expose(Scaled(f, signal, background, gradient), o, 3);
  const std::vector<double> snr = Snrs(f, o, signal, background);
  DetectorOptions options = OptionsFor(o);
  options.threshold_mode = ThresholdMode::kGlobal;
  CentroidDetector global = MakeDetector(options, fo.width, fo.height);
  ASSERT_TRUE(global.Detect(frame.view()).ok());
  const ErrorStats g = Compare(global.detections(), f.unit.truth, f.field.target_count, snr);
  options.threshold_mode = ThresholdMode::kLocal;
  CentroidDetector local = MakeDetector(options, fo.width, fo.height);
  ASSERT_TRUE(local.Detect(frame.view()).ok());
  const ErrorStats l = Compare(local.detections(), f.unit.truth, f.field.target_count, snr);
  options.background_plane = false;
  CentroidDetector level = MakeDetector(options, fo.width, fo.height);
  ASSERT_TRUE(level.Detect(frame.view()).ok());
  const ErrorStats lv = Compare(level.detections(), f.unit.truth, f.field.target_count, snr);
  std::printf(
      "  global threshold: %d found, %d missed; local: %d found, %d missed, RMS %.4f "
      "%.4f, bias %+.4f %+.4f; local without plane: bias %+.4f %+.4f\n",
      g.n, g.missed, l.n, l.missed, l.rms.x(), l.rms.y(), l.bias.x(), l.bias.y(), lv.bias.x(),
      lv.bias.y());
  EXPECT_GT(g.missed, f.field.target_count / 4);
  EXPECT_EQ(l.missed, 0);
  EXPECT_EQ(l.unmatched, 0);
  EXPECT_LE(l.rms.maxCoeff(), 0.015);
  EXPECT_LE(l.bias.cwiseAbs().maxCoeff(), 0.003);
  EXPECT_GT(std::abs(lv.bias.x()), 0.006);  // a level leaves the gradient in: biased along it
}

TEST(CentroidDetector, EccentricityCorrectionRecoversTheProjectedCentre) {
  RenderCamera camera;
  camera.width = 640;
  camera.height = 480;
  using namespace opencv_index;
  camera.intrinsics[kFx] = camera.intrinsics[kFy] = 600;
  camera.intrinsics[kCx] = 319.5;
  camera.intrinsics[kCy] = 239.5;
  camera.intrinsics[kK1] = -0.05;
  SceneTarget target;
  target.disc.center_in_world = {0.2, 0.1, 1.0};
  target.disc.normal_in_world = Eigen::Vector3d(-0.8, 0.1, -0.45).normalized();  // ~60 deg
  target.disc.diameter = 0.06;                                                   // ~36 px
  target.signal_e = 3000;
  RenderScene scene;
  scene.targets.push_back(target);
  RenderOptions o = ExposureOptions(PixelFormat::kMono16, 3000, 100);
  o.bit_depth = 16;
  o.read_noise_e = 0;
  o.shot_noise = false;
  Result<RenderedScene> r = Render(camera, scene, o);
  ASSERT_TRUE(r.ok());
  const auto imaged = ImageDisc(camera.intrinsics, camera.cam_from_world, target.disc);
  ASSERT_TRUE(imaged);
  const Eigen::Vector2d ecc = imaged->EccentricityPx();
  ASSERT_GT(ecc.norm(), 0.1);
  DetectorOptions options = OptionsFor(o);
  options.max_aspect = 3.5;
  CentroidDetector detector = MakeDetector(options, 640, 480);
  Prediction p;
  p.uv = imaged->projected_center_px;
  p.radius_px = 20;
  ASSERT_TRUE(detector.DetectWindows(r->frame.view(), std::span(&p, 1)).ok());
  ASSERT_EQ(detector.summary().accepted, 1);
  const Eigen::Vector2d raw = detector.detections()[0].uv;
  EXPECT_LT((raw - imaged->region_centroid_px).norm(), 0.005);
  p.eccentricity_px = ecc;
  ASSERT_TRUE(detector.DetectWindows(r->frame.view(), std::span(&p, 1)).ok());
  ASSERT_EQ(detector.summary().accepted, 1);
  EXPECT_LT((detector.detections()[0].uv - imaged->projected_center_px).norm(), 0.005);
  EXPECT_EQ(detector.detections()[0].eccentricity_px, ecc);
}

TEST(CentroidDetector, NoHeapAllocationPerFrameOnceSized) {
  TargetFieldOptions fo;
  fo.width = 512;
  fo.height = 384;
  fo.targets = 40;
  fo.glints = 3;
  fo.occluded = 3;
  fo.border = 3;
  Result<TargetField> field = MakeTargetField(fo);
  ASSERT_TRUE(field.ok());
  for (const PixelFormat format : {PixelFormat::kMono8, PixelFormat::kMono16}) {
    const RenderOptions o = ExposureOptions(format, 3000, 100);
    Result<RenderedScene> r = Render(field->camera, field->scene, o);
    ASSERT_TRUE(r.ok());
    std::vector<Prediction> predictions(20);
    for (int t = 0; t < 20; ++t) predictions[t].uv = r->truth[t].region_centroid_px;
    CentroidDetector detector = MakeDetector(OptionsFor(o), fo.width, fo.height);
    const ImageView view = r->frame.view();
    ASSERT_TRUE(detector.Detect(view).ok());
    long allocations = 0;
    {
      test_support::AllocationScope scope;
      for (int i = 0; i < 5; ++i) {
        (void)detector.Detect(view);
        (void)detector.DetectWindows(view, predictions);
        (void)detector.Track(view, predictions);
      }
      allocations = scope.count();
    }
    EXPECT_EQ(allocations, 0);
    EXPECT_EQ(detector.summary().accepted, 20);
  }
}

TEST(CentroidDetector, BorrowsStridedBuffers) {
  // The same frame in a wider buffer (stride > width): the same detections.
  TargetFieldOptions fo;
  fo.width = 300;
  fo.height = 200;
  fo.targets = 12;
  Result<TargetField> field = MakeTargetField(fo);
  ASSERT_TRUE(field.ok());
  const RenderOptions o = ExposureOptions(PixelFormat::kMono16, 3000, 100);
  Result<RenderedScene> r = Render(field->camera, field->scene, o);
  ASSERT_TRUE(r.ok());
  const int stride_px = 320;
  std::vector<uint16_t> wide(static_cast<size_t>(stride_px) * fo.height, 65535);
  for (int v = 0; v < fo.height; ++v) {
    std::copy_n(r->frame.mono16.begin() + v * fo.width, fo.width, wide.begin() + v * stride_px);
  }
  ImageView view = r->frame.view();
  CentroidDetector a = MakeDetector(OptionsFor(o), fo.width, fo.height);
  ASSERT_TRUE(a.Detect(view).ok());
  view.data = reinterpret_cast<const std::byte*>(wide.data());
  view.stride_bytes = 2 * stride_px;
  CentroidDetector b = MakeDetector(OptionsFor(o), fo.width, fo.height);
  ASSERT_TRUE(b.Detect(view).ok());
  ASSERT_EQ(a.summary().accepted, 12);
  ASSERT_EQ(b.summary().accepted, 12);
  for (int i = 0; i < 12; ++i) EXPECT_EQ(a.detections()[i].uv, b.detections()[i].uv);
}

TEST(CentroidDetector, ConnectedComponentsAgreeWithOpenCv) {
  // A random binary image: many 8-connected shapes of every form.
  const int w = 301, h = 207;
  cv::Mat image(h, w, CV_8UC1, cv::Scalar(0));
  Rng rng(61);
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) image.at<uint8_t>(v, u) = rng.Bernoulli(0.3) ? 200 : 0;
  }
  ImageView view;
  view.data = reinterpret_cast<const std::byte*>(image.data);
  view.width = w;
  view.height = h;
  view.stride_bytes = static_cast<std::ptrdiff_t>(image.step);
  DetectorOptions options;
  options.threshold_mode = ThresholdMode::kGlobal;
  options.min_area_px = 4;
  CentroidDetector detector = MakeDetector(options, w, h);
  ASSERT_TRUE(detector.Detect(view).ok());
  EXPECT_EQ(detector.summary().threshold_dn, 2.0);  // background 0, noise 0: the floor
  cv::Mat labels, stats, centroids;
  const int n = cv::connectedComponentsWithStats(image > 2, labels, stats, centroids, 8);
  int small = 0;
  for (int i = 1; i < n; ++i) small += stats.at<int>(i, cv::CC_STAT_AREA) < 4;
  EXPECT_EQ(detector.summary().blobs, n - 1);
  EXPECT_EQ(detector.summary().rejected[static_cast<int>(RejectReason::kTooSmall)], small);
}

TEST(CentroidDetector, ComponentsFollowTheLocalThresholdsInBothFormats) {
  // Random shapes on a background that rises across the tiles (local
  // thresholds differ from tile to tile, runs cross tile borders), a width
  // that is no multiple of the scan's blocks: the detector's blobs are the
  // 8-connected components of `pixel > ThresholdAt(u, v)`, in Mono8 and in
  // Mono16 (12 bits), full frame and in a window.
  const int w = 333, h = 211;
  Rng rng(62);
  // Background level + 0..2 DN; a quarter of the pixels 0..59 DN brighter
  // (many near the thresholds, so that a pixel judged against another tile's
  // threshold changes the runs).
  cv::Mat level(h, w, CV_32S);
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) {
      // (One draw per statement: the operands of + are unsequenced.)
      const int jitter = static_cast<int>(rng.Uniform(0, 3));
      const int speck = rng.Bernoulli(0.25) ? static_cast<int>(rng.Uniform(0, 60)) : 0;
      level.at<int>(v, u) = 10 + u / 3 + v / 5 + jitter + speck;
    }
  }
  for (const int scale : {1, 16}) {
    cv::Mat image(h, w, scale == 1 ? CV_8UC1 : CV_16UC1);
    for (int v = 0; v < h; ++v) {
      for (int u = 0; u < w; ++u) {
        const int x = level.at<int>(v, u) * scale;
        if (scale == 1) {
          image.at<uint8_t>(v, u) = static_cast<uint8_t>(x);
        } else {
          image.at<uint16_t>(v, u) = static_cast<uint16_t>(x);
        }
      }
    }
    ImageView view;
    view.data = reinterpret_cast<const std::byte*>(image.data);
    view.width = w;
    view.height = h;
    view.stride_bytes = static_cast<std::ptrdiff_t>(image.step);
    if (scale != 1) {
      view.format = PixelFormat::kMono16;
      view.bit_depth = 12;
    }
    DetectorOptions options;
    options.tile_px = 32;
    options.background_step = 2;
    options.min_area_px = 3;
    CentroidDetector detector = MakeDetector(options, w, h);
    ASSERT_TRUE(detector.Detect(view).ok());
    // The reference: each pixel against the threshold the pass used there.
    cv::Mat above(h, w, CV_8U);
    int thresholds_seen = 0, runs = 0;
    double last = -1;
    for (int v = 0; v < h; ++v) {
      for (int u = 0; u < w; ++u) {
        const double t = detector.ThresholdAt(u, v);
        const int x = scale == 1 ? image.at<uint8_t>(v, u) : image.at<uint16_t>(v, u);
        above.at<uint8_t>(v, u) = x > t ? 255 : 0;
        runs += x > t && (u == 0 || above.at<uint8_t>(v, u - 1) == 0);
        thresholds_seen += t != last;
        last = t;
      }
    }
    EXPECT_GT(thresholds_seen, 1000) << "the thresholds must vary along the rows";
    cv::Mat labels, stats, centroids;
    const int n = cv::connectedComponentsWithStats(above, labels, stats, centroids, 8);
    int small = 0;
    for (int i = 1; i < n; ++i) small += stats.at<int>(i, cv::CC_STAT_AREA) < 3;
    EXPECT_GT(n, 500);
    EXPECT_EQ(detector.summary().runs, runs) << "scale " << scale;
    EXPECT_EQ(detector.summary().blobs, n - 1) << "scale " << scale;
    EXPECT_EQ(detector.summary().rejected[static_cast<int>(RejectReason::kTooSmall)], small)
        << "scale " << scale;
    // A window at the right edge (partial blocks, the frame's last pixel):
    // its blobs are the components of the window's own crop.
    std::vector<Prediction> predictions(1);
    predictions[0].uv = {w - 8.0, h / 2.0};  // the window is cut by the right edge
    predictions[0].radius_px = 12;
    ASSERT_TRUE(detector.DetectWindows(view, predictions).ok());
    const double half = predictions[0].radius_px + options.search_px;
    const int u0 = static_cast<int>(std::floor(predictions[0].uv.x() - half));
    const int v0 = static_cast<int>(std::floor(predictions[0].uv.y() - half));
    const int v1 = static_cast<int>(std::ceil(predictions[0].uv.y() + half));
    const cv::Mat crop = above(cv::Range(v0, v1 + 1), cv::Range(u0, w));
    const int m = cv::connectedComponents(crop, labels, 8);
    EXPECT_EQ(detector.summary().blobs, m - 1) << "scale " << scale;
  }
}

TEST(CentroidDetector, ErrorsAreNamed) {
  DetectorOptions options;
  options.tile_px = 5;
  Result<CentroidDetector> bad = CentroidDetector::Create(options, 100, 100);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.error().message.find("tile_px"), std::string::npos);
  CentroidDetector detector = MakeDetector(DetectorOptions{}, 100, 100);
  std::vector<uint8_t> pixels(120 * 100, 0);
  ImageView view;
  view.data = reinterpret_cast<const std::byte*>(pixels.data());
  view.width = 120;
  view.height = 100;
  view.stride_bytes = 120;
  const Status s = detector.Detect(view);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.message().find("120 x 100"), std::string::npos);
  EXPECT_NE(s.message().find("100 x 100"), std::string::npos);
  view.width = 100;
  view.stride_bytes = 50;  // shorter than a row
  EXPECT_FALSE(detector.Detect(view).ok());
}

}  // namespace
}  // namespace sepadj
