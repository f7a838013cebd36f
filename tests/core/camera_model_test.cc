// Camera models against numerical differentiation and against OpenCV.
#include "core/camera/camera_model.h"

#include <gtest/gtest.h>

#include <opencv2/calib3d.hpp>
#include <random>

#include "core/geometry/rotation.h"

namespace sepadj {
namespace {

Intrinsics OpenCvIntrinsics() {
  Intrinsics k;
  k.model = CameraModel::kOpenCv;
  using namespace opencv_index;
  k[kFx] = 2400;
  k[kFy] = 2390;
  k[kCx] = 1020.3;
  k[kCy] = 1030.7;
  k[kK1] = -0.12;
  k[kK2] = 0.07;
  k[kP1] = 3e-4;
  k[kP2] = -2e-4;
  k[kK3] = -0.01;
  return k;
}

Intrinsics PhotogrammetricIntrinsics() {
  Intrinsics k;
  k.model = CameraModel::kPhotogrammetric;
  k.pixel_size_mm = {0.0055, 0.0056};
  using namespace photogrammetric_index;
  k[kC] = 12.3;
  k[kXp] = 5.62;
  k[kYp] = 5.71;
  k[kK1] = 2e-4;
  k[kK2] = -3e-7;
  k[kK3] = 1e-9;
  k[kP1] = 1e-5;
  k[kP2] = -2e-5;
  k[kB1] = 3e-5;
  k[kB2] = -1e-5;
  return k;
}

// Central differences of the residual with respect to the point and to
// each interior parameter; step relative to the value's scale.
void CheckJacobians(const Intrinsics& k, const Eigen::Vector3d& p, const Eigen::Vector2d& uv) {
  Eigen::Vector2d r;
  Eigen::Matrix<double, 2, 3> dp;
  IntrinsicsJacobian dk;
  ASSERT_TRUE(ObservationResidual(k, p, uv, &r, &dp, &dk));
  for (int a = 0; a < 3; ++a) {
    const double h = 1e-4 * p.norm();
    Eigen::Vector3d p1 = p, p2 = p;
    p1[a] += h;
    p2[a] -= h;
    Eigen::Vector2d r1, r2;
    ObservationResidual(k, p1, uv, &r1, nullptr, nullptr);
    ObservationResidual(k, p2, uv, &r2, nullptr, nullptr);
    const Eigen::Vector2d numeric = (r1 - r2) / (2 * h);
    EXPECT_NEAR((dp.col(a) - numeric).norm(), 0.0, 1e-6 * (1 + numeric.norm()))
        << ModelName(k.model) << " d r / d point[" << a << "]";
  }
  for (int i = 0; i < IntrinsicCount(k.model); ++i) {
    const double h = 1e-6 * std::max(1.0, std::abs(k[i]));
    Intrinsics k1 = k, k2 = k;
    k1[i] += h;
    k2[i] -= h;
    Eigen::Vector2d r1, r2;
    ObservationResidual(k1, p, uv, &r1, nullptr, nullptr);
    ObservationResidual(k2, p, uv, &r2, nullptr, nullptr);
    const Eigen::Vector2d numeric = (r1 - r2) / (2 * h);
    EXPECT_NEAR((dk.col(i) - numeric).norm(), 0.0, 1e-5 * (1 + numeric.norm()))
        << ModelName(k.model) << " d r / d " << IntrinsicNames(k.model)[i];
  }
}

TEST(CameraModel, OpenCvJacobiansMatchNumericalDifferentiation) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-400, 400), z(1500, 4000), pix(0, 2047);
  for (int n = 0; n < 50; ++n) {
    CheckJacobians(OpenCvIntrinsics(), {u(rng), u(rng), z(rng)}, {pix(rng), pix(rng)});
  }
}

TEST(CameraModel, PhotogrammetricJacobiansMatchNumericalDifferentiation) {
  std::mt19937 rng(4);
  std::uniform_real_distribution<double> u(-400, 400), z(1500, 4000), pix(0, 2047);
  for (int n = 0; n < 50; ++n) {
    CheckJacobians(PhotogrammetricIntrinsics(), {u(rng), u(rng), z(rng)}, {pix(rng), pix(rng)});
  }
}

TEST(CameraModel, OpenCvAgreesWithCvProjectPoints) {
  const Intrinsics k = OpenCvIntrinsics();
  using namespace opencv_index;
  const cv::Matx33d camera_matrix(k[kFx], 0, k[kCx], 0, k[kFy], k[kCy], 0, 0, 1);
  const cv::Vec<double, 5> dist(k[kK1], k[kK2], k[kP1], k[kP2], k[kK3]);
  const Eigen::Vector3d rvec_e(0.1, -0.2, 0.05), tvec_e(10, -20, 3000);
  const Eigen::Matrix3d r = RotationFromVector(rvec_e);
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(-600, 600);
  std::vector<cv::Point3d> world;
  for (int n = 0; n < 200; ++n) world.emplace_back(u(rng), u(rng), u(rng));
  std::vector<cv::Point2d> image;
  cv::projectPoints(world, cv::Vec3d(rvec_e.x(), rvec_e.y(), rvec_e.z()),
                    cv::Vec3d(tvec_e.x(), tvec_e.y(), tvec_e.z()), camera_matrix, dist, image);
  double worst = 0;
  for (size_t n = 0; n < world.size(); ++n) {
    const Eigen::Vector3d x(world[n].x, world[n].y, world[n].z);
    const auto uv = Project(k, r * x + tvec_e);
    ASSERT_TRUE(uv.has_value());
    worst = std::max(worst, (*uv - Eigen::Vector2d(image[n].x, image[n].y)).norm());
    Eigen::Vector2d res;
    ObservationResidual(k, r * x + tvec_e, Eigen::Vector2d(image[n].x, image[n].y), &res, nullptr,
                        nullptr);
    EXPECT_LT(res.norm(), 1e-8);
  }
  EXPECT_LT(worst, 1e-8) << "px";
}

TEST(CameraModel, PhotogrammetricProjectionHasZeroResidual) {
  const Intrinsics k = PhotogrammetricIntrinsics();
  std::mt19937 rng(6);
  std::uniform_real_distribution<double> u(-500, 500), z(1500, 4000);
  for (int n = 0; n < 200; ++n) {
    const Eigen::Vector3d p(u(rng), u(rng), z(rng));
    const auto uv = Project(k, p);
    ASSERT_TRUE(uv.has_value());
    Eigen::Vector2d r;
    ASSERT_TRUE(ObservationResidual(k, p, *uv, &r, nullptr, nullptr));
    EXPECT_LT(r.norm(), 1e-9);
  }
}

TEST(CameraModel, PhotogrammetricFollowsTheSpecWithoutDistortion) {
  // No distortion: x = u sx - xp = c X / Z and y = yp - v sy = -c Y / Z.
  Intrinsics k;
  k.model = CameraModel::kPhotogrammetric;
  k.pixel_size_mm = {0.005, 0.005};
  using namespace photogrammetric_index;
  k[kC] = 10;
  k[kXp] = 5.0;
  k[kYp] = 4.0;
  const Eigen::Vector3d p(100, 50, 2000);
  const auto uv = Project(k, p);
  ASSERT_TRUE(uv.has_value());
  EXPECT_NEAR((*uv)[0], (10 * 100.0 / 2000 + 5.0) / 0.005, 1e-9);
  EXPECT_NEAR((*uv)[1], (4.0 + 10 * 50.0 / 2000) / 0.005, 1e-9);
  // The spec's residual sign: (computed - corrected measured) / s, y up.
  Eigen::Vector2d r;
  ObservationResidual(k, p, *uv + Eigen::Vector2d(1, 1), &r, nullptr, nullptr);
  EXPECT_NEAR(r[0], -1.0, 1e-9);
  EXPECT_NEAR(r[1], 1.0, 1e-9);
}

TEST(CameraModel, PointBehindTheCameraIsRejected) {
  Eigen::Vector2d r;
  EXPECT_FALSE(ObservationResidual(OpenCvIntrinsics(), {0, 0, -5}, {0, 0}, &r, nullptr, nullptr));
  EXPECT_FALSE(
      ObservationResidual(PhotogrammetricIntrinsics(), {0, 0, 0}, {0, 0}, &r, nullptr, nullptr));
  EXPECT_FALSE(Project(OpenCvIntrinsics(), {1, 2, -3}).has_value());
}

TEST(CameraModel, NamesAndIndices) {
  EXPECT_EQ(IntrinsicCount(CameraModel::kOpenCv), 9);
  EXPECT_EQ(IntrinsicCount(CameraModel::kPhotogrammetric), 10);
  EXPECT_EQ(IntrinsicIndex(CameraModel::kOpenCv, "k3"), opencv_index::kK3);
  EXPECT_EQ(IntrinsicIndex(CameraModel::kPhotogrammetric, "b2"), photogrammetric_index::kB2);
  EXPECT_FALSE(IntrinsicIndex(CameraModel::kPhotogrammetric, "pixel_size_mm").has_value());
  EXPECT_FALSE(IntrinsicIndex(CameraModel::kOpenCv, "c_mm").has_value());
  EXPECT_EQ(ModelFromName("photogrammetric"), CameraModel::kPhotogrammetric);
  EXPECT_FALSE(ModelFromName("pinhole").has_value());
}

}  // namespace
}  // namespace sepadj
