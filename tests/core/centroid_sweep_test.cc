// The accuracy sweep of issue 3, printed as tables, and the same images
// through OpenCV (threshold + connectedComponentsWithStats centroids, and
// cv::SimpleBlobDetector), side by side.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "core/detect/centroid_detector.h"
#include "core/sim/target_renderer.h"
#include "tests/support/sanitizer.h"

namespace sepadj {
namespace {

struct Cell {
  int n = 0, expected = 0;
  double rms = 0, bias_u = 0, bias_v = 0;
};

// Per-axis RMS and bias of `found` (x, y) against the region centroids,
// matching within 1 px.
Cell Score(const std::vector<Eigen::Vector2d>& found, const std::vector<TargetTruth>& truth,
           int count) {
  Cell c;
  c.expected = count;
  double su = 0, sv = 0, s2 = 0;
  for (int t = 0; t < count; ++t) {
    const Eigen::Vector2d& g = truth[t].region_centroid_px;
    int best = -1;
    double best_d = 1.0;
    for (size_t k = 0; k < found.size(); ++k) {
      const double d = (found[k] - g).norm();
      if (d < best_d) {
        best_d = d;
        best = static_cast<int>(k);
      }
    }
    if (best < 0) continue;
    const Eigen::Vector2d e = found[best] - g;
    su += e.x();
    sv += e.y();
    s2 += e.squaredNorm();
    ++c.n;
  }
  if (c.n > 0) {
    c.rms = std::sqrt(s2 / (2.0 * c.n));
    c.bias_u = su / c.n;
    c.bias_v = sv / c.n;
  }
  return c;
}

TEST(CentroidSweep, SepadjAgainstOpenCvOverDiametersAndSnr) {
#if defined(SEPADJ_ASAN)
  GTEST_SKIP() << "statistics over hundreds of rendered targets: run in the release tree (the "
                  "detector's code paths run under the sanitizers in the other tests; CI time)";
#endif
  // 16-bit frames (quantisation out of the way), blur 1 px, tilts to 40 deg.
  const double background_e = 100, read_noise_e = 5;
  std::printf(
      "  D px  SNR | sepadj RMS   bias u   bias v  found | CC RMS  found | blob RMS  found\n");
  for (const double diameter : {4.0, 6.0, 8.0, 12.0, 20.0, 30.0}) {
    TargetFieldOptions fo;
    fo.width = 720;
    fo.height = 720;
    fo.targets = diameter <= 12 ? 100 : 36;
    fo.min_diameter_px = fo.max_diameter_px = diameter;
    fo.signal_e = 1;
    fo.seed = static_cast<uint64_t>(diameter * 10);
    Result<TargetField> field = MakeTargetField(fo);
    ASSERT_TRUE(field.ok()) << field.error().message;
    RenderOptions render;
    render.background_e = 0;
    render.psf_sigma_px = 1.0;
    Result<Irradiance> unit = RenderIrradiance(field->camera, field->scene, render);
    ASSERT_TRUE(unit.ok());
    std::vector<double> peaks;
    for (int t = 0; t < field->target_count; ++t) peaks.push_back(unit->truth[t].peak_signal_e);
    std::nth_element(peaks.begin(), peaks.begin() + peaks.size() / 2, peaks.end());
    const double peak = peaks[peaks.size() / 2];
    for (const double snr : {10.0, 20.0, 50.0, 100.0, 200.0}) {
      // Signal whose median peak has this SNR: x^2 = snr^2 (x + b).
      const double b = background_e + read_noise_e * read_noise_e;
      const double x = 0.5 * (snr * snr + std::sqrt(snr * snr * snr * snr + 4 * snr * snr * b));
      const double signal = x / peak;
      Irradiance e = *unit;
      for (double& v : e.electrons) v = background_e + signal * v;
      RenderOptions o;
      o.format = PixelFormat::kMono16;
      o.bit_depth = 16;
      o.background_e = background_e;
      o.read_noise_e = read_noise_e;
      o.full_well_e = 1.2 * (x + background_e);
      o.dn_per_e = 60000 / o.full_well_e;
      const RenderedFrame frame = Expose(e, o, 77);
      DetectorOptions options;
      options.electrons_per_dn = 1.0 / o.dn_per_e;
      Result<CentroidDetector> detector =
          CentroidDetector::Create(options, frame.width, frame.height);
      ASSERT_TRUE(detector.ok());
      ASSERT_TRUE(detector->Detect(frame.view()).ok());
      std::vector<Eigen::Vector2d> ours;
      for (const Detection& d : detector->detections()) ours.push_back(d.uv);
      const Cell s = Score(ours, unit->truth, field->target_count);
      // OpenCV, at the same threshold: labelled blobs' centroids.
      const cv::Mat image(frame.height, frame.width, CV_16UC1,
                          const_cast<uint16_t*>(frame.mono16.data()));
      cv::Mat binary, labels, stats, centroids;
      cv::threshold(image, binary, detector->summary().threshold_dn, 255, cv::THRESH_BINARY);
      binary.convertTo(binary, CV_8U);
      const int n = cv::connectedComponentsWithStats(binary, labels, stats, centroids, 8);
      std::vector<Eigen::Vector2d> cc;
      for (int i = 1; i < n; ++i) {
        if (stats.at<int>(i, cv::CC_STAT_AREA) >= options.min_area_px) {
          cc.emplace_back(centroids.at<double>(i, 0), centroids.at<double>(i, 1));
        }
      }
      const Cell c = Score(cc, unit->truth, field->target_count);
      // cv::SimpleBlobDetector on the 8-bit rescaled frame (it needs 8 bits).
      cv::Mat eight;
      image.convertTo(eight, CV_8U, 255.0 / 60000.0);
      cv::SimpleBlobDetector::Params p;
      p.filterByColor = true;
      p.blobColor = 255;
      p.minThreshold = static_cast<float>(detector->summary().threshold_dn * 255.0 / 60000.0);
      p.maxThreshold = 250;
      p.thresholdStep = 10;
      p.minArea = static_cast<float>(options.min_area_px);
      p.maxArea = 5000;
      p.filterByInertia = p.filterByConvexity = p.filterByCircularity = false;
      std::vector<cv::KeyPoint> keypoints;
      cv::SimpleBlobDetector::create(p)->detect(eight, keypoints);
      std::vector<Eigen::Vector2d> blobs;
      for (const cv::KeyPoint& k : keypoints) blobs.emplace_back(k.pt.x, k.pt.y);
      const Cell sb = Score(blobs, unit->truth, field->target_count);
      std::printf("  %4.0f  %3.0f |    %.4f  %+.4f  %+.4f %3d/%-3d | %.4f %3d | %.4f  %3d\n",
                  diameter, snr, s.rms, s.bias_u, s.bias_v, s.n, s.expected, c.rms, c.n, sb.rms,
                  sb.n);
      // Wherever both find most targets, sepadj is the more precise.
      if (s.n >= 0.8 * s.expected && c.n >= 0.8 * c.expected) {
        EXPECT_LT(s.rms, c.rms) << "D " << diameter << " SNR " << snr;
      }
      if (s.n >= 0.8 * s.expected && sb.n >= 0.8 * sb.expected) {
        EXPECT_LT(s.rms, sb.rms) << "D " << diameter << " SNR " << snr;
      }
      // Every target of 6 px and more is found from SNR 50 on (below, the
      // shape filters reject some noisy blobs: the table shows how many).
      if (diameter >= 6 && snr >= 50) {
        EXPECT_EQ(s.n, s.expected) << diameter << " " << snr;
      }
      // The goal region, here in 16 bits at blur 1 (the 8/12-bit test is in
      // centroid_detector_test.cc).
      if (diameter >= 6 && diameter <= 12 && snr >= 50) {
        EXPECT_LE(s.rms, 0.012);
        EXPECT_LE(std::max(std::abs(s.bias_u), std::abs(s.bias_v)), 0.003);
      }
    }
  }
}

}  // namespace
}  // namespace sepadj
