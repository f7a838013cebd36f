#include "core/sim/target_renderer.h"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <numbers>

#include "core/geometry/rotation.h"

namespace sepadj {
namespace {

constexpr double kPi = std::numbers::pi;

Intrinsics OpenCvIntrinsics(bool distortion) {
  Intrinsics k;
  k.model = CameraModel::kOpenCv;
  using namespace opencv_index;
  k[kFx] = 1200;
  k[kFy] = 1201;
  k[kCx] = 319.5;
  k[kCy] = 239.5;
  if (distortion) {
    k[kK1] = -0.12;
    k[kK2] = 0.05;
    k[kP1] = 2e-4;
    k[kP2] = -1e-4;
  }
  return k;
}

Intrinsics PhotogrammetricIntrinsics() {
  Intrinsics k;
  k.model = CameraModel::kPhotogrammetric;
  using namespace photogrammetric_index;
  k.pixel_size_mm = {0.005, 0.005};
  k[kC] = 6.0;
  k[kXp] = 319.5 * 0.005 + 0.01;
  k[kYp] = 239.5 * 0.005 - 0.02;
  k[kK1] = -3e-3;
  k[kK2] = 1e-5;
  k[kP1] = 2e-5;
  k[kB1] = 1e-4;
  return k;
}

RenderCamera Camera(const Intrinsics& k) {
  RenderCamera c;
  c.intrinsics = k;
  c.width = 640;
  c.height = 480;
  return c;  // at the origin looking along +z
}

// Reference for AddBlurredPolygon: the area integral by brute force on a
// fine grid (point in polygon), with the same kernel.
double BruteForcePixel(const std::vector<Eigen::Vector2d>& polygon, double sigma, int i, int j) {
  auto inside = [&](double x, double y) {
    bool in = false;
    for (size_t a = 0, b = polygon.size() - 1; a < polygon.size(); b = a++) {
      if ((polygon[a].y() > y) != (polygon[b].y() > y) &&
          x < (polygon[b].x() - polygon[a].x()) * (y - polygon[a].y()) /
                      (polygon[b].y() - polygon[a].y()) +
                  polygon[a].x()) {
        in = !in;
      }
    }
    return in;
  };
  auto g = [sigma](double s) {
    auto phi = [](double x) { return 0.5 * std::erfc(-x / std::sqrt(2.0)); };
    return phi((s + 0.5) / sigma) - phi((s - 0.5) / sigma);
  };
  constexpr int kSub = 64;
  const double h = 1.0 / kSub;
  double sum = 0;
  const double reach = 0.5 + 6 * sigma;
  for (double y = j - reach + h / 2; y < j + reach; y += h) {
    for (double x = i - reach + h / 2; x < i + reach; x += h) {
      if (inside(x, y)) sum += g(x - i) * g(y - j);
    }
  }
  return sum * h * h;
}

TEST(TargetRenderer, BlurredPolygonMatchesBruteForceAreaIntegral) {
  // A triangle and a rotated square: arbitrary slopes, no symmetry to hide in.
  const std::vector<std::vector<Eigen::Vector2d>> shapes = {
      {{10.3, 10.1}, {16.7, 12.2}, {12.1, 17.9}},
      {{24.0, 10.0}, {27.5, 12.6}, {24.9, 16.1}, {21.4, 13.5}}};
  for (const double sigma : {0.4, 1.0}) {
    for (const auto& shape : shapes) {
      std::vector<double> image(40 * 30, 0.0);
      AddBlurredPolygon(shape, sigma, 0.05, 1.0, 40, 30, &image);
      const auto m = PolygonMoments(shape);
      ASSERT_TRUE(m);
      double total = 0;
      for (double x : image) total += x;
      EXPECT_NEAR(total, m->area, 1e-4 * m->area) << sigma;
      // A few pixels inside, on the edge and outside the shape.
      const Eigen::Vector2d c = m->centroid;
      for (const Eigen::Vector2i& p :
           {Eigen::Vector2i(std::lround(c.x()), std::lround(c.y())),
            Eigen::Vector2i(std::lround(shape[0].x()), std::lround(shape[0].y())),
            Eigen::Vector2i(std::lround(shape[1].x()) + 1, std::lround(shape[1].y()))}) {
        EXPECT_NEAR(image[p.y() * 40 + p.x()], BruteForcePixel(shape, sigma, p.x(), p.y()), 2e-3)
            << "sigma " << sigma << " pixel " << p.transpose();
      }
    }
  }
}

TEST(TargetRenderer, FrontoParallelDiscImagesAsCircleCentredOnProjection) {
  const RenderCamera camera = Camera(OpenCvIntrinsics(false));
  DiscTarget disc{{0.01, -0.02, 1.0}, {0, 0, -1}, 0.008};  // 8 mm at 1 m: 9.6 px
  const auto imaged = ImageDisc(camera.intrinsics, camera.cam_from_world, disc, 1024);
  ASSERT_TRUE(imaged);
  EXPECT_LT((imaged->region_centroid_px - imaged->projected_center_px).norm(), 1e-9);
  const double r_px = 1200 * 0.004;  // fx ~ fy; fy differs by 1/1200
  EXPECT_NEAR(imaged->area_px2, kPi * r_px * r_px * 1201.0 / 1200.0, 1e-4 * imaged->area_px2);
}

// Centre of the conic through the points (algebraic fit, exact for points on
// an ellipse).
Eigen::Vector2d ConicCenter(std::span<const Eigen::Vector2d> points, Eigen::Vector2d origin) {
  Eigen::MatrixXd a(points.size(), 6);
  for (size_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector2d p = points[i] - origin;
    a.row(i) << p.x() * p.x(), p.x() * p.y(), p.y() * p.y(), p.x(), p.y(), 1.0;
  }
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(a, Eigen::ComputeFullV);
  const Eigen::VectorXd q = svd.matrixV().col(5);
  Eigen::Matrix2d m;
  m << 2 * q[0], q[1], q[1], 2 * q[2];
  return origin + m.inverse() * (-Eigen::Vector2d(q[3], q[4]));
}

TEST(TargetRenderer, ObliqueDiscRegionCentroidIsTheEllipseCentreNotTheProjection) {
  const RenderCamera camera = Camera(OpenCvIntrinsics(false));
  // 20 mm disc at 0.8 m, tilted 60 degrees: ~30 px, a strong eccentricity.
  const Eigen::Vector3d normal(std::sin(60 * kPi / 180), 0, -std::cos(60 * kPi / 180));
  DiscTarget disc{{0.05, 0.03, 0.8}, normal, 0.02};
  const auto imaged = ImageDisc(camera.intrinsics, camera.cam_from_world, disc, 1024);
  ASSERT_TRUE(imaged);
  std::vector<Eigen::Vector2d> rim(200);
  ASSERT_TRUE(ImageDiscRim(camera.intrinsics, camera.cam_from_world, disc, rim));
  const Eigen::Vector2d ellipse_center = ConicCenter(rim, imaged->projected_center_px);
  EXPECT_LT((imaged->region_centroid_px - ellipse_center).norm(), 2e-5);
  EXPECT_GT(imaged->EccentricityPx().norm(), 0.02);  // not negligible: it must be known
}

TEST(TargetRenderer, FluxAndCentroidOfRenderedTargetsBothModels) {
  for (const Intrinsics& k : {OpenCvIntrinsics(true), PhotogrammetricIntrinsics()}) {
    const RenderCamera camera = Camera(k);
    RenderScene scene;
    // 8 mm targets at 0.9 m, ~9-10 px, tilted, off-axis (distortion acts).
    for (int t = 0; t < 6; ++t) {
      SceneTarget target;
      target.id = t;
      target.disc.center_in_world = {-0.15 + 0.06 * t, 0.1 - 0.04 * t, 0.9};
      target.disc.normal_in_world = Eigen::Vector3d(0.3 * (t - 2.5) / 2.5, 0.2, -1).normalized();
      target.disc.diameter = 0.008;
      target.signal_e = 1000;
      scene.targets.push_back(target);
    }
    RenderOptions options;
    options.background_e = 0;
    const auto irradiance = RenderIrradiance(camera, scene, options);
    ASSERT_TRUE(irradiance.ok()) << irradiance.error().message;
    for (const TargetTruth& truth : irradiance->truth) {
      ASSERT_TRUE(truth.visible);
      EXPECT_FALSE(truth.cut_by_border);
      // Sum and first moments of a window around the target.
      const Eigen::Vector2d c = truth.region_centroid_px;
      double flux = 0;
      Eigen::Vector2d moment = Eigen::Vector2d::Zero();
      for (int v = static_cast<int>(c.y()) - 15; v <= static_cast<int>(c.y()) + 15; ++v) {
        for (int u = static_cast<int>(c.x()) - 15; u <= static_cast<int>(c.x()) + 15; ++u) {
          const double e = irradiance->electrons[v * camera.width + u];
          flux += e;
          moment += e * Eigen::Vector2d(u, v);
        }
      }
      EXPECT_NEAR(flux, 1000 * truth.area_px2, 1e-4 * flux);
      // The flux centroid of an area-sampled, blurred disc differs from the
      // region centroid only by the pixel sampling (tiny at 9 px, sigma 0.8).
      EXPECT_LT((moment / flux - c).norm(), 1e-3) << ModelName(k.model) << " target " << truth.id;
      EXPECT_GT(truth.diameter_px, 8.5);
      EXPECT_LT(truth.diameter_px, 11.0);
      EXPECT_NEAR(truth.peak_signal_e, 1000, 5);  // a 9 px disc at sigma 0.8 reaches the full value
    }
  }
}

TEST(TargetRenderer, NoiseSaturationAndFormats) {
  const RenderCamera camera = Camera(OpenCvIntrinsics(false));
  RenderOptions options;
  options.background_e = 1000;
  options.read_noise_e = 10;
  options.full_well_e = 4000;
  const auto irradiance = RenderIrradiance(camera, RenderScene{}, options);
  ASSERT_TRUE(irradiance.ok());
  for (const PixelFormat format : {PixelFormat::kMono8, PixelFormat::kMono16}) {
    options.format = format;
    options.bit_depth = format == PixelFormat::kMono8 ? 8 : 12;
    const RenderedFrame frame = Expose(*irradiance, options, 7);
    const double gain = options.DnPerE();
    double sum = 0, sum2 = 0;
    const size_t n = static_cast<size_t>(frame.width) * frame.height;
    for (size_t i = 0; i < n; ++i) {
      const double x = format == PixelFormat::kMono8 ? frame.mono8[i] : frame.mono16[i];
      sum += x;
      sum2 += x * x;
    }
    const double mean = sum / n, var = sum2 / n - mean * mean;
    EXPECT_NEAR(mean, 1000 * gain, 0.01 * 1000 * gain);
    const double expected_var = gain * gain * (1000 + 100) + 1.0 / 12;
    EXPECT_NEAR(var, expected_var, 0.03 * expected_var) << options.bit_depth;
    // Same seed, same frame; another seed, another.
    const RenderedFrame again = Expose(*irradiance, options, 7);
    const RenderedFrame other = Expose(*irradiance, options, 8);
    EXPECT_EQ(frame.mono8, again.mono8);
    EXPECT_EQ(frame.mono16, again.mono16);
    EXPECT_TRUE(frame.mono8 != other.mono8 || frame.mono16 != other.mono16);
  }
  // Saturation: far beyond the full well clips at the format's maximum.
  options.format = PixelFormat::kMono16;
  options.bit_depth = 12;
  options.background_e = 9000;
  const auto bright = RenderIrradiance(camera, RenderScene{}, options);
  ASSERT_TRUE(bright.ok());
  const RenderedFrame frame = Expose(*bright, options, 1);
  for (uint16_t x : frame.mono16) ASSERT_EQ(x, 4095);
}

TEST(TargetRenderer, DistractorTruth) {
  const RenderCamera camera = Camera(OpenCvIntrinsics(false));
  RenderScene scene;
  SceneTarget occluded;
  occluded.id = 1;
  occluded.disc = {{0, 0, 1}, {0, 0, -1}, 0.01};
  const Eigen::Vector2d c = *Project(camera.intrinsics, occluded.disc.center_in_world);
  occluded.occluder = ImageHalfPlane{c, {1, 0}};  // the right half is hidden
  scene.targets.push_back(occluded);
  SceneTarget border;
  border.id = 2;
  border.disc = {{-319.5 / 1200, 0, 1}, {0, 0, -1}, 0.01};  // centred on u = 0
  scene.targets.push_back(border);
  SceneTarget behind = border;
  behind.id = 3;
  behind.disc.normal_in_world = {0, 0, 1};  // faces away
  scene.targets.push_back(behind);
  const auto irradiance = RenderIrradiance(camera, scene, RenderOptions{});
  ASSERT_TRUE(irradiance.ok());
  EXPECT_TRUE(irradiance->truth[0].occluded);
  EXPECT_NEAR(irradiance->truth[0].occluded_fraction, 0.5, 1e-3);
  EXPECT_FALSE(irradiance->truth[0].cut_by_border);
  EXPECT_TRUE(irradiance->truth[1].visible);
  EXPECT_TRUE(irradiance->truth[1].cut_by_border);
  EXPECT_FALSE(irradiance->truth[2].visible);
}

TEST(TargetRenderer, InvalidOptionsAreNamed) {
  RenderOptions options;
  options.psf_sigma_px = 0.1;
  EXPECT_NE(options.Validate().message().find("psf_sigma_px"), std::string::npos);
  options = RenderOptions{};
  options.format = PixelFormat::kMono16;
  options.bit_depth = 8;
  EXPECT_NE(options.Validate().message().find("bit_depth"), std::string::npos);
  EXPECT_FALSE(RenderIrradiance(Camera(OpenCvIntrinsics(false)), RenderScene{}, options).ok());
}

}  // namespace
}  // namespace sepadj
