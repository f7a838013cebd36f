#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <numbers>
#include <random>

#include "core/geometry/helmert.h"
#include "core/geometry/rigid.h"
#include "core/geometry/rotation.h"

namespace sepadj {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

TEST(Rotation, RodriguesRoundTrip) {
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> u(-1, 1);
  for (int n = 0; n < 500; ++n) {
    Eigen::Vector3d axis(u(rng), u(rng), u(rng));
    axis.normalize();
    // Angles from tiny to nearly pi.
    const double angle = std::pow(10.0, -8 + 8.49 * (u(rng) + 1) / 2);
    const Eigen::Vector3d w = axis * std::min(angle, 3.1);
    const Eigen::Matrix3d r = RotationFromVector(w);
    EXPECT_NEAR((r * r.transpose() - Eigen::Matrix3d::Identity()).norm(), 0, 1e-14);
    EXPECT_NEAR(r.determinant(), 1, 1e-14);
    EXPECT_NEAR((VectorFromRotation(r) - w).norm(), 0, 1e-12 * (1 + w.norm()));
  }
}

TEST(Rotation, RodriguesAgreesWithAngleAxis) {
  const Eigen::Vector3d w(0.3, -0.4, 1.2);
  const Eigen::Matrix3d expected = Eigen::AngleAxisd(w.norm(), w.normalized()).toRotationMatrix();
  EXPECT_NEAR((RotationFromVector(w) - expected).norm(), 0, 1e-15);
}

TEST(Rotation, OmegaPhiKappaMatchesTheSpecDefinition) {
  // M = Rz(k) Ry(p) Rx(w), with the spec's passive matrices.
  const double w = 10 * kDeg, p = -25 * kDeg, k = 140 * kDeg;
  Eigen::Matrix3d rx, ry, rz;
  rx << 1, 0, 0, 0, std::cos(w), std::sin(w), 0, -std::sin(w), std::cos(w);
  ry << std::cos(p), 0, -std::sin(p), 0, 1, 0, std::sin(p), 0, std::cos(p);
  rz << std::cos(k), std::sin(k), 0, -std::sin(k), std::cos(k), 0, 0, 0, 1;
  const Eigen::Matrix3d m = MFromOmegaPhiKappa({w, p, k});
  EXPECT_NEAR((m - rz * ry * rx).norm(), 0, 1e-15);
  EXPECT_NEAR((OmegaPhiKappaFromM(m) - Eigen::Vector3d(w, p, k)).norm(), 0, 1e-13);
}

TEST(Rotation, OmegaPhiKappaAtGimbalLock) {
  for (double phi : {90 * kDeg, -90 * kDeg}) {
    for (double omega : {0.0, 30 * kDeg, -120 * kDeg}) {
      const Eigen::Matrix3d m = MFromOmegaPhiKappa({omega, phi, 25 * kDeg});
      const Eigen::Vector3d opk = OmegaPhiKappaFromM(m);
      EXPECT_NEAR((MFromOmegaPhiKappa(opk) - m).norm(), 0, 1e-12) << omega << " " << phi;
    }
  }
  Eigen::Matrix3d m;  // looking along an axis, built from exact values
  m << 0, 1, 0, 0, 0, 1, 1, 0, 0;
  EXPECT_NEAR((MFromOmegaPhiKappa(OmegaPhiKappaFromM(m)) - m).norm(), 0, 1e-12);
}

TEST(Rotation, PoseFormsRoundTrip) {
  // R = diag(1,-1,-1) M, t = -R X0; back again.
  std::mt19937 rng(2);
  std::uniform_real_distribution<double> a(-80 * kDeg, 80 * kDeg), c(-3000, 3000);
  for (int n = 0; n < 200; ++n) {
    const Eigen::Vector3d opk(a(rng), a(rng), 2 * a(rng));
    const Eigen::Vector3d center(c(rng), c(rng), c(rng));
    const Eigen::Matrix3d m = MFromOmegaPhiKappa(opk);
    Rigid3 cam_from_world{CamFromWorldRotationFromM(m), Eigen::Vector3d::Zero()};
    cam_from_world.translation = -(cam_from_world.rotation * center);
    EXPECT_NEAR((cam_from_world.Center() - center).norm(), 0, 1e-9);
    const Eigen::Vector3d back =
        OmegaPhiKappaFromM(MFromCamFromWorldRotation(cam_from_world.rotation));
    EXPECT_NEAR((back - opk).norm(), 0, 1e-12);
    // The two image-space frames agree: X_image = diag(1,-1,-1) X_cam.
    const Eigen::Vector3d x(c(rng), c(rng), c(rng));
    const Eigen::Vector3d image = m * (x - center);
    const Eigen::Vector3d cam = cam_from_world * x;
    EXPECT_NEAR((image - Eigen::Vector3d(cam.x(), -cam.y(), -cam.z())).norm(), 0, 1e-9);
  }
}

TEST(Rigid, TransformCamFromWorldKeepsImages) {
  const Rigid3 cam{RotationFromVector({0.1, 0.2, -0.3}), {10, 20, 3000}};
  const Similarity3 s{1.7, RotationFromVector({-0.5, 0.1, 0.8}), {100, -40, 7}};
  const Rigid3 moved = TransformCamFromWorld(cam, s);
  for (const Eigen::Vector3d& x : {Eigen::Vector3d(1, 2, 3), Eigen::Vector3d(-300, 200, 50)}) {
    const Eigen::Vector3d a = cam * x, b = moved * (s * x);
    EXPECT_NEAR((a.hnormalized() - b.hnormalized()).norm(), 0, 1e-12);
  }
}

TEST(Helmert, RecoversAKnownSimilarity) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-500, 500);
  std::normal_distribution<double> noise(0, 1e-3);
  const Similarity3 truth{0.998, RotationFromVector({0.2, -0.1, 0.7}), {12.5, -3.0, 400}};
  std::vector<Eigen::Vector3d> a, b;
  for (int n = 0; n < 50; ++n) {
    a.emplace_back(u(rng), u(rng), u(rng));
    b.push_back(truth * a.back() + Eigen::Vector3d(noise(rng), noise(rng), noise(rng)));
  }
  const auto fit = FitHelmert(a, b);
  ASSERT_TRUE(fit.ok());
  EXPECT_NEAR(fit->scale, truth.scale, 1e-6);
  EXPECT_NEAR((fit->rotation - truth.rotation).norm(), 0, 1e-5);
  EXPECT_NEAR((fit->translation - truth.translation).norm(), 0, 1e-3);
  // Exact data: exact fit.
  for (size_t n = 0; n < a.size(); ++n) b[n] = truth * a[n];
  const auto exact = FitHelmert(a, b);
  ASSERT_TRUE(exact.ok());
  EXPECT_NEAR(exact->scale, truth.scale, 1e-12);
  EXPECT_NEAR((exact->translation - truth.translation).norm(), 0, 1e-9);
}

TEST(Helmert, WeightsDecide) {
  // Four points; the fourth is displaced. With weight 0 it does not count.
  std::vector<Eigen::Vector3d> a = {{0, 0, 0}, {100, 0, 0}, {0, 100, 0}, {0, 0, 100}};
  std::vector<Eigen::Vector3d> b = a;
  b[3] += Eigen::Vector3d(5, 0, 0);
  const std::vector<double> w = {1, 1, 1, 0};
  const auto fit = FitHelmert(a, b, w);
  ASSERT_TRUE(fit.ok());
  EXPECT_NEAR(fit->scale, 1.0, 1e-12);
  EXPECT_NEAR(fit->translation.norm(), 0, 1e-9);
}

TEST(Helmert, CollinearPointsAreAnError) {
  std::vector<Eigen::Vector3d> a = {{0, 0, 0}, {1, 1, 1}, {2, 2, 2}};
  const auto fit = FitHelmert(a, a);
  ASSERT_FALSE(fit.ok());
  EXPECT_NE(fit.error().message.find("collinear"), std::string::npos);
}

}  // namespace
}  // namespace sepadj
