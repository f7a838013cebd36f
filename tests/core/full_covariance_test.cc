// ComputeFullCovariance (bundle_adjustment.h): the full-network covariance of
// an already solved network. It must reproduce BundleAdjust's own covariance
// (same code), give the same covariance at a solution of the accelerated
// separate adjustment as the bundle adjustment of that network, and predict
// the Monte Carlo scatter of the accelerated solutions.
#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <random>
#include <string>
#include <vector>

#include "core/adjust/adjustment.h"
#include "core/adjust/bundle_adjustment.h"
#include "core/sim/network_sim.h"
#include "tests/support/draws.h"

namespace sepadj {
namespace {

struct Spec {
  int cameras = 6;
  int points = 100;
  SimDatum datum = SimDatum::kFixedControl;
  double visibility = 0.8;
  const char* start = "warm";
  std::vector<std::string> adjust_intrinsics = {};
  uint64_t seed = 1;
};

SimulatedNetwork Make(const Spec& spec) {
  SimOptions o;
  o.cameras = spec.cameras;
  o.points = spec.points;
  o.datum = spec.datum;
  o.visibility = spec.visibility;
  o.adjust_intrinsics = spec.adjust_intrinsics;
  o.seed = spec.seed;
  EXPECT_TRUE(ApplyStartPreset(spec.start, &o).ok());
  auto sim = SimulateNetwork(o);
  EXPECT_TRUE(sim.ok()) << sim.error().message;
  return *sim;
}

Solution Bundle(Network* net) {
  AdjustmentOptions options;
  options.method = Method::kBundle;
  options.phi_tolerance = 1e-14;
  Solution s;
  const Status status = BundleAdjust(net, options, &s);
  EXPECT_TRUE(status.ok()) << status.message();
  EXPECT_TRUE(s.summary.converged);
  return s;
}

Solution Accelerated(Network* net, int max_iterations = 3000) {
  AdjustmentOptions options;
  options.method = Method::kAccelerated;
  options.phi_tolerance = 0;  // to the end: phi stops decreasing
  options.max_iterations = max_iterations;
  auto s = Adjust(net, options);
  EXPECT_TRUE(s.ok()) << (s.ok() ? "" : s.error().message);
  return s.ok() ? *s : Solution{};
}

// Largest relative difference of the covariances in `a` against `b`: per
// point max |Ca - Cb| / max |Cb|, per camera the same over its sigmas.
struct Difference {
  double point = 0, camera = 0;
  int points = 0, cameras = 0;  // compared (nonzero reference)
};

Difference Compare(const Solution& a, const Solution& b) {
  Difference d;
  EXPECT_EQ(a.points.size(), b.points.size());
  EXPECT_EQ(a.cameras.size(), b.cameras.size());
  for (size_t i = 0; i < std::min(a.points.size(), b.points.size()); ++i) {
    EXPECT_EQ(a.points[i].flagged, b.points[i].flagged) << "point " << i;
    const double ref = b.points[i].covariance.cwiseAbs().maxCoeff();
    const double diff = (a.points[i].covariance - b.points[i].covariance).cwiseAbs().maxCoeff();
    if (ref == 0) {
      EXPECT_EQ(diff, 0) << "point " << i;
      continue;
    }
    d.point = std::max(d.point, diff / ref);
    ++d.points;
  }
  for (size_t j = 0; j < std::min(a.cameras.size(), b.cameras.size()); ++j) {
    const CameraSolution& ca = a.cameras[j];
    const CameraSolution& cb = b.cameras[j];
    EXPECT_EQ(ca.flagged, cb.flagged) << "camera " << j;
    auto rel = [&](double x, double y, double scale) {
      if (scale == 0) {
        EXPECT_EQ(x, y) << "camera " << j;
        return;
      }
      d.camera = std::max(d.camera, std::abs(x - y) / scale);
    };
    const double sc = cb.sigma_center.cwiseAbs().maxCoeff();
    const double sa = cb.sigma_omega_phi_kappa_rad.cwiseAbs().maxCoeff();
    for (int k = 0; k < 3; ++k) {
      rel(ca.sigma_center[k], cb.sigma_center[k], sc);
      rel(ca.sigma_omega_phi_kappa_rad[k], cb.sigma_omega_phi_kappa_rad[k], sa);
    }
    for (int k = 0; k < kMaxIntrinsics; ++k) {
      rel(ca.sigma_intrinsics[k], cb.sigma_intrinsics[k], std::abs(cb.sigma_intrinsics[k]));
    }
    d.cameras += sc > 0 ? 1 : 0;
  }
  return d;
}

// The solution with its covariances wiped, as input to ComputeFullCovariance.
Solution Wiped(const Solution& s) {
  Solution w = s;
  for (PointSolution& p : w.points) p.covariance.setConstant(12345.0);
  for (CameraSolution& c : w.cameras) {
    c.sigma_center.setConstant(12345.0);
    c.sigma_omega_phi_kappa_rad.setConstant(12345.0);
    c.sigma_intrinsics.fill(12345.0);
  }
  return w;
}

Solution FullCovarianceOrDie(const Network& net, const Solution& from) {
  Solution s = Wiped(from);
  const Status status = ComputeFullCovariance(net, &s);
  EXPECT_TRUE(status.ok()) << status.message();
  return s;
}

bool SameValues(const Network& a, const Network& b) {
  for (size_t i = 0; i < a.points.size(); ++i) {
    if (a.points[i].xyz != b.points[i].xyz) return false;
  }
  for (size_t j = 0; j < a.cameras.size(); ++j) {
    if (a.cameras[j].cam_from_world.rotation != b.cameras[j].cam_from_world.rotation ||
        a.cameras[j].cam_from_world.translation != b.cameras[j].cam_from_world.translation ||
        a.cameras[j].intrinsics.values != b.cameras[j].intrinsics.values) {
      return false;
    }
  }
  return true;
}

// --- (1) BundleAdjust's own covariance, reproduced --------------------------

void ExpectReproducesBundleAdjust(const Spec& spec, const char* name) {
  const SimulatedNetwork sim = Make(spec);
  Network net = sim.network;
  const Solution bundle = Bundle(&net);
  const Network solved = net;
  const Solution full = FullCovarianceOrDie(net, bundle);
  EXPECT_TRUE(SameValues(net, solved));
  EXPECT_EQ(full.summary.sigma0, bundle.summary.sigma0);
  const Difference d = Compare(full, bundle);
  std::printf(
      "[ figures  ] %s: ComputeFullCovariance vs BundleAdjust: points %.2e, cameras %.2e"
      " (%d points, %d cameras)\n",
      name, d.point, d.camera, d.points, d.cameras);
  EXPECT_GT(d.points, 0);
  EXPECT_LE(d.point, 1e-9);
  EXPECT_LE(d.camera, 1e-9);
}

TEST(FullCovariance, ReproducesBundleAdjustFixedControl) {
  ExpectReproducesBundleAdjust({.datum = SimDatum::kFixedControl, .seed = 3}, "fixed control");
}

TEST(FullCovariance, ReproducesBundleAdjustWeightedControlSelfCalibrating) {
  ExpectReproducesBundleAdjust(
      {.datum = SimDatum::kWeightedControl, .adjust_intrinsics = {"fx", "fy", "k1"}, .seed = 4},
      "weighted control, self-calibrating");
}

TEST(FullCovariance, ReproducesBundleAdjustFixedCameras) {
  ExpectReproducesBundleAdjust({.datum = SimDatum::kFixedCameras, .seed = 5}, "fixed cameras");
}

TEST(FullCovariance, ReproducesBundleAdjustFreeNetwork) {
  const SimulatedNetwork sim = Make({.datum = SimDatum::kFree, .seed = 6});
  // From the warm start: BundleAdjust's inner constraints refer to the
  // start x0, ComputeFullCovariance's to the solution; they differ to the
  // first order in |x - x0| / spread (~0.05 mm of a 1000 mm part: 5e-5).
  Network net = sim.network;
  const Solution first = Bundle(&net);
  const Difference d1 = Compare(FullCovarianceOrDie(net, first), first);
  // Started at the solution, BundleAdjust's x0 coincides with it.
  const Solution second = Bundle(&net);
  const Solution full = FullCovarianceOrDie(net, second);
  const Difference d2 = Compare(full, second);
  std::printf(
      "[ figures  ] free network: ComputeFullCovariance vs BundleAdjust from the warm start:"
      " points %.2e, cameras %.2e; from the solution: points %.2e, cameras %.2e\n",
      d1.point, d1.camera, d2.point, d2.camera);
  EXPECT_LE(d1.point, 1e-4);   // measured 5e-6
  EXPECT_LE(d1.camera, 1e-4);  // measured 1.4e-5
  EXPECT_GT(d2.points, 0);
  EXPECT_LE(d2.point, 1e-9);
  EXPECT_LE(d2.camera, 1e-9);
}

TEST(FullCovariance, ComputedWithoutBundleCovarianceEqualsItsOwn) {
  // BundleAdjust with compute_covariance = false, then ComputeFullCovariance.
  const SimulatedNetwork sim = Make({.datum = SimDatum::kFixedControl, .seed = 7});
  Network a = sim.network, b = sim.network;
  const Solution with = Bundle(&a);
  AdjustmentOptions options;
  options.method = Method::kBundle;
  options.phi_tolerance = 1e-14;
  options.compute_covariance = false;
  Solution without;
  ASSERT_TRUE(BundleAdjust(&b, options, &without).ok());
  ASSERT_TRUE(SameValues(a, b));
  ASSERT_TRUE(ComputeFullCovariance(b, &without).ok());
  const Difference d = Compare(without, with);
  EXPECT_LE(d.point, 1e-12);
  EXPECT_LE(d.camera, 1e-12);
}

// --- (2) At the accelerated solution ----------------------------------------

struct AcceleratedFigures {
  Difference full;         // ComputeFullCovariance at accelerated vs bundle
  double block_ratio = 0;  // mean block/full point std dev (the separate covariance)
  double sigma0_diff = 0;
};

AcceleratedFigures CompareAtAcceleratedSolution(const Spec& spec) {
  const SimulatedNetwork sim = Make(spec);
  Network acc = sim.network;
  const Solution separate = Accelerated(&acc);
  // Free network: the accelerated solution keeps the datum of its start, so
  // the bundle adjustment must start there for its inner constraints to
  // refer to the same x0; with a defined datum the covariance does not
  // depend on where the bundle adjustment started.
  Network bun = spec.datum == SimDatum::kFree ? acc : sim.network;
  const Solution bundle = Bundle(&bun);
  const Network before = acc;
  const Solution full = FullCovarianceOrDie(acc, separate);
  EXPECT_TRUE(SameValues(acc, before));
  AcceleratedFigures f;
  f.full = Compare(full, bundle);
  f.sigma0_diff = std::abs(separate.summary.sigma0 - bundle.summary.sigma0) / bundle.summary.sigma0;
  double sum = 0;
  int n = 0;
  for (size_t i = 0; i < acc.points.size(); ++i) {
    const double t = full.points[i].covariance.trace();
    if (t == 0) continue;
    sum += std::sqrt(separate.points[i].covariance.trace() / t);
    ++n;
  }
  f.block_ratio = n > 0 ? sum / n : 0;
  std::printf(
      "[ figures  ] %s: accelerated (%d sweeps, %s) + ComputeFullCovariance vs bundle:"
      " points %.2e, cameras %.2e, sigma0 %.2e; block/full std dev %.3f\n",
      std::string(DatumName(spec.datum)).c_str(), separate.summary.iterations,
      std::string(TerminationName(separate.summary.termination)).c_str(), f.full.point,
      f.full.camera, f.sigma0_diff, f.block_ratio);
  EXPECT_GT(f.full.points, 0);
  EXPECT_LE(f.full.point, 1e-6);
  EXPECT_LE(f.full.camera, 1e-6);
  EXPECT_LE(f.sigma0_diff, 1e-8);
  EXPECT_LT(f.block_ratio, 1.0);  // the block covariance underestimates
  return f;
}

TEST(FullCovariance, AtAcceleratedSolutionFixedControl) {
  CompareAtAcceleratedSolution({.datum = SimDatum::kFixedControl, .seed = 11});
}

TEST(FullCovariance, AtAcceleratedSolutionFixedCameras) {
  CompareAtAcceleratedSolution({.datum = SimDatum::kFixedCameras, .seed = 12});
}

TEST(FullCovariance, AtAcceleratedSolutionWeightedControlSelfCalibrating) {
  CompareAtAcceleratedSolution(
      {.datum = SimDatum::kWeightedControl, .adjust_intrinsics = {"fx", "fy", "k1"}, .seed = 13});
}

TEST(FullCovariance, AtAcceleratedSolutionFreeNetwork) {
  CompareAtAcceleratedSolution({.datum = SimDatum::kFree, .seed = 14});
}

// --- Flags, errors ----------------------------------------------------------

TEST(FullCovariance, KeepsTheSolutionsFlags) {
  const SimulatedNetwork sim = Make({.datum = SimDatum::kFixedControl, .seed = 21});
  Network net = sim.network;
  const Solution separate = Accelerated(&net, 500);
  ASSERT_EQ(separate.summary.points_flagged, 0);
  Solution s = separate;
  int victim = -1;
  for (size_t i = 0; i < net.points.size() && victim < 0; ++i) {
    if (!net.points[i].is_control) victim = static_cast<int>(i);
  }
  ASSERT_GE(victim, 0);
  s.points[victim].flagged = true;
  ASSERT_TRUE(ComputeFullCovariance(net, &s).ok());
  EXPECT_TRUE(s.points[victim].flagged);
  EXPECT_TRUE(s.points[victim].covariance.isZero(0));
  EXPECT_EQ(s.summary.points_flagged, 1);
  for (size_t i = 0; i < net.points.size(); ++i) {
    if (static_cast<int>(i) == victim || net.points[i].is_control) continue;
    EXPECT_FALSE(s.points[i].flagged);
    EXPECT_GT(s.points[i].covariance.trace(), 0);
  }
}

TEST(FullCovariance, FlagsAPointSeenByOneCameraAsBundleAdjustDoes) {
  const SimulatedNetwork sim = Make({.datum = SimDatum::kFixedControl, .seed = 22});
  Network net = sim.network;
  // Keep only the first observation of a non-control point.
  int victim = -1;
  for (size_t i = 0; i < net.points.size() && victim < 0; ++i) {
    if (!net.points[i].is_control) victim = static_cast<int>(i);
  }
  bool seen = false;
  std::vector<Observation> kept;
  for (const Observation& o : net.observations) {
    if (o.point == victim) {
      if (seen) continue;
      seen = true;
    }
    kept.push_back(o);
  }
  net.observations = kept;
  Network a = net;
  const Solution bundle = Bundle(&a);
  ASSERT_TRUE(bundle.points[victim].flagged);
  Solution s = bundle;
  s.points[victim].flagged = false;  // not kept: found again
  ASSERT_TRUE(ComputeFullCovariance(a, &s).ok());
  EXPECT_TRUE(s.points[victim].flagged);
  const Difference d = Compare(s, bundle);
  EXPECT_LE(d.point, 1e-9);
  EXPECT_EQ(s.summary.points_flagged, bundle.summary.points_flagged);
}

TEST(FullCovariance, Errors) {
  const SimulatedNetwork sim = Make({.datum = SimDatum::kFixedControl, .seed = 23});
  Network net = sim.network;
  const Solution solved = Bundle(&net);
  EXPECT_FALSE(ComputeFullCovariance(net, nullptr).ok());
  Solution s = solved;
  s.observations.pop_back();
  EXPECT_FALSE(ComputeFullCovariance(net, &s).ok());
  s = solved;
  s.summary.sigma0 = std::nan("");
  EXPECT_FALSE(ComputeFullCovariance(net, &s).ok());
  // Undefined datum: one fixed camera, no control, leaves the scale free.
  Network weak = net;
  for (Point& p : weak.points) p.is_control = false;
  for (Camera& c : weak.cameras) c.fixed = false;
  weak.cameras[0].fixed = true;
  s = solved;
  const Status status = ComputeFullCovariance(weak, &s);
  ASSERT_FALSE(status.ok());
  EXPECT_NE(status.message().find("scale"), std::string::npos) << status.message();
  EXPECT_EQ(s.points[5].covariance, solved.points[5].covariance);  // unchanged
  // Solution vectors not sized to the network are sized.
  s = solved;
  s.points.clear();
  s.cameras.clear();
  ASSERT_TRUE(ComputeFullCovariance(net, &s).ok());
  EXPECT_LE(Compare(s, solved).point, 1e-12);
}

// --- (3) Monte Carlo --------------------------------------------------------

TEST(FullCovariance, MonteCarloScatterAtAcceleratedSolutionMatchesPrediction) {
  const auto t0 = std::chrono::steady_clock::now();
  constexpr int kRuns = 150;
  constexpr double kNoise = 0.05;  // px, = sigma_px
  // One geometry (SimulateNetwork draws geometry and noise from one seed, so
  // the seed is fixed), exact start values; each run draws fresh noise.
  SimOptions o;
  o.cameras = 4;
  o.points = 60;
  o.datum = SimDatum::kFixedControl;
  o.image_noise_px = 0;
  o.sigma_px = kNoise;
  o.seed = 51;
  auto sim = SimulateNetwork(o);
  ASSERT_TRUE(sim.ok()) << sim.error().message;
  const Network& truth = sim->truth;
  const int np = static_cast<int>(truth.points.size());
  std::vector<double> err2(np, 0), pred_full(np, 0), pred_block(np, 0);
  std::vector<double> err2_c(truth.cameras.size(), 0), pred_c(truth.cameras.size(), 0);
  double chi2 = 0;
  int chi2_count = 0, sweeps = 0;
  for (int run = 0; run < kRuns; ++run) {
    std::mt19937_64 rng(1000 + run);
    std::normal_distribution<double> normal(0.0, kNoise);
    Network net = sim->network;
    for (Observation& obs : net.observations) {
      obs.uv += test::Draws<2>([&] { return normal(rng); });
    }
    Solution s = Accelerated(&net, 1000);
    ASSERT_EQ(s.summary.method, Method::kAccelerated);
    sweeps += s.summary.iterations;
    std::vector<Eigen::Matrix3d> block(np);
    for (int i = 0; i < np; ++i) block[i] = s.points[i].covariance;
    ASSERT_TRUE(ComputeFullCovariance(net, &s).ok());
    for (int i = 0; i < np; ++i) {
      const Eigen::Matrix3d& c = s.points[i].covariance;
      if (c.trace() == 0) continue;  // fixed control point
      const Eigen::Vector3d e = net.points[i].xyz - truth.points[i].xyz;
      err2[i] += e.squaredNorm();
      pred_full[i] += c.trace();
      pred_block[i] += block[i].trace();
      chi2 += e.dot(c.ldlt().solve(e));
      ++chi2_count;
    }
    for (size_t j = 0; j < truth.cameras.size(); ++j) {
      const Eigen::Vector3d e =
          net.cameras[j].cam_from_world.Center() - truth.cameras[j].cam_from_world.Center();
      err2_c[j] += e.squaredNorm();
      pred_c[j] += s.cameras[j].sigma_center.squaredNorm();
    }
  }
  double ratio_full = 0, ratio_block = 0, worst = 0;
  int n = 0;
  for (int i = 0; i < np; ++i) {
    if (pred_full[i] == 0) continue;
    const double r = std::sqrt(err2[i] / pred_full[i]);  // scatter / predicted std dev
    ratio_full += r;
    ratio_block += std::sqrt(err2[i] / pred_block[i]);
    worst = std::max(worst, std::abs(r - 1));
    ++n;
  }
  ratio_full /= n;
  ratio_block /= n;
  double sc = 0, pc = 0;
  for (size_t j = 0; j < truth.cameras.size(); ++j) {
    sc += err2_c[j];
    pc += pred_c[j];
  }
  const double ratio_c = std::sqrt(sc / pc);
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf(
      "[ figures  ] Monte Carlo, %d runs of %d cameras x %d points (fixed control),"
      " accelerated (mean %.0f sweeps): scatter / predicted point std dev, mean over"
      " %d points: full %.3f (worst point %.3f off), block %.3f; centres %.3f;"
      " mean chi2 per point %.3f (3); %.1f s\n",
      kRuns, o.cameras, o.points, static_cast<double>(sweeps) / kRuns, n, ratio_full, worst,
      ratio_block, ratio_c, chi2 / chi2_count, seconds);
  EXPECT_NEAR(ratio_full, 1.0, 0.1);
  EXPECT_NEAR(ratio_c, 1.0, 0.15);
  EXPECT_NEAR(chi2 / chi2_count, 3.0, 0.3);
  EXPECT_GT(ratio_block, ratio_full);  // the block covariance is too optimistic
}

}  // namespace
}  // namespace sepadj
