// Honest precision: with image noise equal to sigma_px, sigma0 is 1 within
// its statistical spread for every method; the separate adjustment's block
// covariance never exceeds the full-network covariance of the bundle
// adjustment (N_ii^-1 <= (N^-1)_ii for a positive definite N), and the
// ratio is reported.
#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <cmath>
#include <cstdio>

#include "core/adjust/adjustment.h"
#include "core/sim/network_sim.h"

namespace sepadj {
namespace {

TEST(Precision, Sigma0IsOneWithinItsSpreadForEveryMethod) {
  // sigma0^2 * r ~ chi^2(r): mean 1, std dev sqrt(2 / r) per network.
  constexpr int kNetworks = 24;
  for (Method method : {Method::kSeparate, Method::kAccelerated, Method::kBundle}) {
    double sum_s2 = 0, sum_r = 0;
    for (int n = 0; n < kNetworks; ++n) {
      SimOptions o;
      o.cameras = 4 + n % 5;
      o.points = 60;
      o.datum = n % 2 ? SimDatum::kFixedControl : SimDatum::kFree;
      o.model = n % 3 ? CameraModel::kOpenCv : CameraModel::kPhotogrammetric;
      o.image_noise_px = o.sigma_px = 0.05;
      o.seed = 100 + n;
      ASSERT_TRUE(ApplyStartPreset("warm", &o).ok());
      auto sim = SimulateNetwork(o);
      ASSERT_TRUE(sim.ok()) << sim.error().message;
      Network net = sim->network;
      AdjustmentOptions options;
      options.method = method;
      options.max_iterations = 3000;
      options.phi_tolerance = 1e-12;
      auto s = Adjust(&net, options);
      ASSERT_TRUE(s.ok());
      const double r = s->summary.redundancy;
      const double s2 = s->summary.sigma0 * s->summary.sigma0;
      EXPECT_NEAR(s2, 1.0, 4.5 * std::sqrt(2.0 / r)) << "network " << n;
      sum_s2 += s2 * r;
      sum_r += r;
    }
    const double pooled = sum_s2 / sum_r;  // chi^2(sum r) / sum r
    std::printf("%-11s pooled sigma0^2 = %.4f over %d networks (spread %.4f)\n",
                std::string(MethodName(method)).c_str(), pooled, kNetworks, std::sqrt(2.0 / sum_r));
    EXPECT_NEAR(pooled, 1.0, 4.0 * std::sqrt(2.0 / sum_r));
  }
}

TEST(Precision, BlockCovarianceIsBelowTheFullCovariance) {
  SimOptions o;
  o.cameras = 6;
  o.points = 120;
  o.datum = SimDatum::kFixedControl;
  o.visibility = 0.7;
  o.seed = 7;
  ASSERT_TRUE(ApplyStartPreset("warm", &o).ok());
  auto sim = SimulateNetwork(o);
  ASSERT_TRUE(sim.ok());
  Network a = sim->network, b = sim->network;
  AdjustmentOptions options;
  options.phi_tolerance = 1e-13;
  options.method = Method::kAccelerated;
  auto block = Adjust(&a, options);
  options.method = Method::kBundle;
  auto full = Adjust(&b, options);
  ASSERT_TRUE(block.ok() && full.ok());
  double min_ratio = 1e9, max_ratio = 0, sum_ratio = 0;
  int n = 0;
  for (size_t i = 0; i < a.points.size(); ++i) {
    const Eigen::Matrix3d& qb = block->points[i].covariance;
    const Eigen::Matrix3d& qf = full->points[i].covariance;
    if (qf.trace() == 0) continue;  // fixed control point
    // Same sigma0 (same phi), so the Loewner order of Q carries over:
    // qf - qb must be positive semi-definite.
    const Eigen::Vector3d ev =
        Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(qf - qb).eigenvalues();
    EXPECT_GE(ev.minCoeff(), -1e-9 * qf.trace()) << "point " << sim->network.points[i].id;
    const double ratio = std::sqrt(qb.trace() / qf.trace());
    min_ratio = std::min(min_ratio, ratio);
    max_ratio = std::max(max_ratio, ratio);
    sum_ratio += ratio;
    ++n;
  }
  ASSERT_GT(n, 0);
  std::printf("block / full point std dev: mean %.3f, min %.3f, max %.3f over %d points\n",
              sum_ratio / n, min_ratio, max_ratio, n);
  EXPECT_LE(max_ratio, 1.0 + 1e-9);
}

}  // namespace
}  // namespace sepadj
