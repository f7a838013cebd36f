// Tests of the reference bundle adjustment on small synthetic networks built
// here (cameras on a convergent cap around a box of targets, both camera
// models), against the truth, a dense reference and Monte Carlo scatter.
#include "core/adjust/bundle_adjustment.h"

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/Geometry>
#include <Eigen/LU>
#include <Eigen/SVD>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <ostream>
#include <random>
#include <string>
#include <vector>

#include "core/adjust/adjustment.h"
#include "core/geometry/helmert.h"
#include "core/geometry/rotation.h"
#include "tests/support/draws.h"

namespace sepadj {

// So that parameterised test names read "opencv", not bytes.
void PrintTo(CameraModel model, std::ostream* os) { *os << ModelName(model); }

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

struct Spec {
  int cameras = 4;
  int points = 100;
  CameraModel model = CameraModel::kOpenCv;
  double noise_px = 0.05;
  double sigma_px = 0.05;
  // Start errors (Wang & Clarke's Table 4-1 is of this size): std dev per
  // coordinate of points and camera centres (mm), rotation angle (deg).
  double point_error = 20;
  double position_error = 30;
  double angle_error_deg = 1.5;
  bool shared_intrinsics = false;
  uint64_t seed = 1;
};

struct TestNetwork {
  Network start;  // perturbed values, noisy observations
  Network truth;  // true values, exact observations
};

Intrinsics TrueIntrinsics(CameraModel model, int j) {
  Intrinsics k;
  k.model = model;
  const double d = 1.0 + 0.002 * j;  // cameras differ slightly
  if (model == CameraModel::kOpenCv) {
    using namespace opencv_index;
    k[kFx] = 2400 * d;
    k[kFy] = 2401 * d;
    k[kCx] = 1023.5 + 3 * j;
    k[kCy] = 1023.5 - 2 * j;
    k[kK1] = -0.08 * d;
    k[kK2] = 0.03;
    k[kP1] = 2e-4;
    k[kP2] = -1e-4;
  } else {
    using namespace photogrammetric_index;
    k.pixel_size_mm = Eigen::Vector2d(0.0055, 0.0055);
    k[kC] = 13.2 * d;
    k[kXp] = 1023.5 * 0.0055 + 0.02 + 0.003 * j;
    k[kYp] = 1023.5 * 0.0055 - 0.015;
    k[kK1] = 1e-4 * d;
    k[kK2] = -2e-7;
    k[kP1] = 1e-5;
    k[kP2] = -1e-5;
    k[kB1] = 1e-5;
  }
  return k;
}

// cam_from_world of a camera at `center` looking at `target`, world Z up
// (OpenCV frame: x right, y down, z forward).
Rigid3 LookAt(const Eigen::Vector3d& center, const Eigen::Vector3d& target) {
  const Eigen::Vector3d z = (target - center).normalized();
  const Eigen::Vector3d up(0, 0, 1);
  const Eigen::Vector3d y = -(up - up.dot(z) * z).normalized();
  const Eigen::Vector3d x = y.cross(z);
  Rigid3 pose;
  pose.rotation.row(0) = x.transpose();
  pose.rotation.row(1) = y.transpose();
  pose.rotation.row(2) = z.transpose();
  pose.translation = -pose.rotation * center;
  return pose;
}

TestNetwork MakeNetwork(const Spec& spec) {
  std::mt19937_64 rng(spec.seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  Network truth;
  for (int j = 0; j < spec.cameras; ++j) {
    const double elevation = (spec.cameras <= 4 ? 45.0 : (j % 2 == 0 ? 35.0 : 55.0)) * kDeg;
    const double azimuth = (10.0 + 360.0 * j / spec.cameras) * kDeg;
    const Eigen::Vector3d center =
        3000.0 * Eigen::Vector3d(std::cos(elevation) * std::cos(azimuth),
                                 std::cos(elevation) * std::sin(azimuth), std::sin(elevation));
    Camera cam;
    cam.id = "cam" + std::to_string(j);
    cam.width = cam.height = 2048;
    cam.intrinsics = TrueIntrinsics(spec.model, spec.shared_intrinsics ? 0 : j);
    cam.cam_from_world = LookAt(center, Eigen::Vector3d::Zero());
    if (j % 2 == 1) {  // rolled 90 deg about the optical axis
      cam.cam_from_world.rotation =
          RotationFromVector(Eigen::Vector3d(0, 0, 90 * kDeg)) * cam.cam_from_world.rotation;
      cam.cam_from_world.translation = -cam.cam_from_world.rotation * center;
    }
    if (spec.shared_intrinsics) cam.intrinsics_group = "g0";
    truth.cameras.push_back(cam);
  }
  for (int i = 0; i < spec.points; ++i) {
    Point p;
    p.id = 1000 + i;
    // One draw per declarator, z first (core/sim/rng.h).
    const double z = 150 * uniform(rng), y = 500 * uniform(rng), x = 500 * uniform(rng);
    p.xyz = Eigen::Vector3d(x, y, z);
    truth.points.push_back(p);
  }
  for (int i = 0; i < spec.points; ++i) {
    for (int j = 0; j < spec.cameras; ++j) {
      const Camera& cam = truth.cameras[j];
      const auto uv = Project(cam.intrinsics, cam.cam_from_world * truth.points[i].xyz);
      if (!uv || (*uv)[0] < 0 || (*uv)[1] < 0 || (*uv)[0] > 2047 || (*uv)[1] > 2047) continue;
      Observation o;
      o.camera = j;
      o.point = i;
      o.uv = *uv;
      o.sigma_px = Eigen::Vector2d::Constant(spec.sigma_px);
      truth.observations.push_back(o);
    }
  }
  Network start = truth;
  for (Observation& o : start.observations) {
    o.uv += spec.noise_px * test::Draws<2>([&] { return normal(rng); });
  }
  for (Point& p : start.points)
    p.xyz += spec.point_error * test::Draws<3>([&] { return normal(rng); });
  for (Camera& c : start.cameras) {
    const Eigen::Vector3d center =
        c.cam_from_world.Center() +
        spec.position_error * test::Draws<3>([&] { return normal(rng); });
    const Eigen::Vector3d axis = test::Draws<3>([&] { return normal(rng); }).normalized();
    c.cam_from_world.rotation =
        RotationFromVector(spec.angle_error_deg * kDeg * axis) * c.cam_from_world.rotation;
    c.cam_from_world.translation = -c.cam_from_world.rotation * center;
  }
  return {start, truth};
}

Solution SolveOrDie(Network* network, const AdjustmentOptions& options = {}) {
  Solution solution;
  const Status status = BundleAdjust(network, options, &solution);
  EXPECT_TRUE(status.ok()) << status.message();
  return solution;
}

bool AllFinite(const Network& n) {
  for (const Point& p : n.points) {
    if (!p.xyz.allFinite()) return false;
  }
  for (const Camera& c : n.cameras) {
    if (!c.cam_from_world.rotation.allFinite() || !c.cam_from_world.translation.allFinite()) {
      return false;
    }
    for (double v : c.intrinsics.values) {
      if (!std::isfinite(v)) return false;
    }
  }
  return true;
}

// Point errors against the truth, normalised by the predicted standard
// deviations, after an optional Helmert fit of the solution onto the truth
// (the covariance is carried through the fit).
struct NormalisedErrors {
  double max = 0;
  double rms = 0;
  int count = 0;
};

NormalisedErrors PointErrors(const Network& solved, const Network& truth, const Solution& solution,
                             bool helmert, const std::vector<bool>& skip = {}) {
  std::vector<Eigen::Vector3d> a, b;
  for (size_t i = 0; i < solved.points.size(); ++i) {
    a.push_back(solved.points[i].xyz);
    b.push_back(truth.points[i].xyz);
  }
  Similarity3 s;
  if (helmert) {
    auto fit = FitHelmert(a, b);
    EXPECT_TRUE(fit.ok());
    s = *fit;
  }
  NormalisedErrors e;
  double sum = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    if (!skip.empty() && skip[i]) continue;
    const Eigen::Vector3d d = b[i] - s * a[i];
    const Eigen::Matrix3d cov =
        s.scale * s.scale * s.rotation * solution.points[i].covariance * s.rotation.transpose();
    for (int k = 0; k < 3; ++k) {
      if (!(cov(k, k) > 0)) continue;
      const double z = d[k] / std::sqrt(cov(k, k));
      e.max = std::max(e.max, std::abs(z));
      sum += z * z;
      ++e.count;
    }
  }
  e.rms = e.count > 0 ? std::sqrt(sum / e.count) : 0.0;
  return e;
}

// --- Numerical derivatives of phi and of the residuals, independent of the
// solver's analytic Jacobians (same perturbation convention).

struct Param {
  enum Kind { kPoint, kRotation, kTranslation, kIntrinsic } kind;
  int index;      // point or camera
  int component;  // axis or intrinsic index
};

std::vector<Param> Unknowns(const Network& n) {
  std::vector<Param> params;
  for (int j = 0; j < static_cast<int>(n.cameras.size()); ++j) {
    const Camera& c = n.cameras[j];
    if (!c.fixed) {
      for (int a = 0; a < 3; ++a) params.push_back({Param::kRotation, j, a});
      for (int a = 0; a < 3; ++a) params.push_back({Param::kTranslation, j, a});
    }
    for (int idx : c.adjust_intrinsics) params.push_back({Param::kIntrinsic, j, idx});
  }
  for (int i = 0; i < static_cast<int>(n.points.size()); ++i) {
    for (int a = 0; a < 3; ++a) {
      if (n.points[i].IsAdjusted(a)) params.push_back({Param::kPoint, i, a});
    }
  }
  return params;
}

double StepFor(const Network& n, const Param& p) {
  switch (p.kind) {
    case Param::kPoint:
      return 1e-4;
    case Param::kRotation:
      return 1e-7;
    case Param::kTranslation:
      return 1e-4;
    case Param::kIntrinsic:
      return 1e-6 * std::max(1e-3, std::abs(n.cameras[p.index].intrinsics[p.component]));
  }
  return 0;
}

void Perturb(Network* n, const Param& p, double h) {
  if (p.kind == Param::kPoint) {
    n->points[p.index].xyz[p.component] += h;
    return;
  }
  Camera& c = n->cameras[p.index];
  if (p.kind == Param::kIntrinsic) {
    c.intrinsics[p.component] += h;
  } else if (p.kind == Param::kTranslation) {
    c.cam_from_world.translation[p.component] += h;
  } else {
    Eigen::Vector3d w = Eigen::Vector3d::Zero();
    w[p.component] = h;
    const Eigen::Matrix3d e = RotationFromVector(w);
    c.cam_from_world.rotation = e * c.cam_from_world.rotation;
    c.cam_from_world.translation = e * c.cam_from_world.translation;
  }
}

Eigen::VectorXd NumericalGradient(const Network& n, const std::vector<Param>& params) {
  Eigen::VectorXd g(params.size());
  for (size_t q = 0; q < params.size(); ++q) {
    const double h = StepFor(n, params[q]);
    Network plus = n, minus = n;
    Perturb(&plus, params[q], h);
    Perturb(&minus, params[q], -h);
    g[q] = (ComputePhi(plus, nullptr) - ComputePhi(minus, nullptr)) / (2 * h);
  }
  return g;
}

// Whitened residuals r / sigma of all observations.
Eigen::VectorXd WhitenedResiduals(const Network& n) {
  Eigen::VectorXd r(2 * n.observations.size());
  for (size_t k = 0; k < n.observations.size(); ++k) {
    const Observation& o = n.observations[k];
    const Camera& c = n.cameras[o.camera];
    Eigen::Vector2d res;
    EXPECT_TRUE(ObservationResidual(c.intrinsics, c.cam_from_world * n.points[o.point].xyz, o.uv,
                                    &res, nullptr, nullptr));
    r.segment<2>(2 * k) = res.cwiseQuotient(o.sigma_px);
  }
  return r;
}

Eigen::MatrixXd NumericalJacobian(const Network& n, const std::vector<Param>& params) {
  Eigen::MatrixXd j(2 * n.observations.size(), params.size());
  for (size_t q = 0; q < params.size(); ++q) {
    const double h = StepFor(n, params[q]);
    Network plus = n, minus = n;
    Perturb(&plus, params[q], h);
    Perturb(&minus, params[q], -h);
    j.col(q) = (WhitenedResiduals(plus) - WhitenedResiduals(minus)) / (2 * h);
  }
  return j;
}

// The 7 similarity directions (translation, rotation, scale about the
// centroid) over the stacked points and camera centres of `n`.
Eigen::MatrixXd SimilarityBasis(const Network& n) {
  std::vector<Eigen::Vector3d> x;
  for (const Point& p : n.points) x.push_back(p.xyz);
  for (const Camera& c : n.cameras) x.push_back(c.cam_from_world.Center());
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& v : x) mean += v;
  mean /= static_cast<double>(x.size());
  Eigen::MatrixXd g(3 * x.size(), 7);
  for (size_t i = 0; i < x.size(); ++i) {
    const Eigen::Vector3d d = x[i] - mean;
    g.block<3, 3>(3 * i, 0).setIdentity();
    g.block<3, 3>(3 * i, 3) = -Skew(d);
    g.block<3, 1>(3 * i, 6) = d;
  }
  return g;
}

Eigen::VectorXd StackedCoordinates(const Network& n) {
  Eigen::VectorXd v(3 * (n.points.size() + n.cameras.size()));
  int q = 0;
  for (const Point& p : n.points) v.segment<3>(3 * q++) = p.xyz;
  for (const Camera& c : n.cameras) v.segment<3>(3 * q++) = c.cam_from_world.Center();
  return v;
}

// ---------------------------------------------------------------------------

class BundleAdjustmentModels : public ::testing::TestWithParam<CameraModel> {};

TEST_P(BundleAdjustmentModels, ConvergesFromColdStartInFewIterations) {
  Spec spec;
  spec.model = GetParam();
  TestNetwork t = MakeNetwork(spec);
  Network net = t.start;
  const Solution s = SolveOrDie(&net);
  const Summary& sum = s.summary;
  EXPECT_EQ(sum.method, Method::kBundle);
  EXPECT_TRUE(sum.converged) << TerminationName(sum.termination);
  EXPECT_LE(sum.iterations, 6);
  EXPECT_EQ(static_cast<int>(sum.history.size()), sum.iterations);
  for (size_t i = 0; i < sum.history.size(); ++i) {
    EXPECT_EQ(sum.history[i].iteration, static_cast<int>(i) + 1);
    if (i > 0) {
      EXPECT_LE(sum.history[i].phi, sum.history[i - 1].phi);
    }
  }
  EXPECT_GT(sum.history.front().max_correction, 10.0);  // the start was tens of mm off
  EXPECT_LT(sum.history.back().max_correction, 1e-3);
  EXPECT_DOUBLE_EQ(sum.phi, ComputePhi(net, nullptr));
  EXPECT_EQ(sum.redundancy, Redundancy(net, s.observations));
  EXPECT_EQ(sum.redundancy, 2 * static_cast<int>(net.observations.size()) -
                                (3 * spec.points + 6 * spec.cameras) + 7);
  EXPECT_NEAR(sum.sigma0, 1.0, 0.1);  // noise == sigma_px
  EXPECT_NEAR(sum.sigma0, std::sqrt(sum.phi / sum.redundancy), 1e-12);
  EXPECT_GT(sum.initial_phi, 1e4 * sum.phi);
  EXPECT_EQ(sum.points_flagged, 0);
  EXPECT_EQ(sum.cameras_flagged, 0);
  EXPECT_EQ(sum.outliers, 0);
  EXPECT_GT(sum.time_us, 0);
  ASSERT_EQ(s.points.size(), net.points.size());
  ASSERT_EQ(s.cameras.size(), net.cameras.size());
  ASSERT_EQ(s.observations.size(), net.observations.size());
  for (const PointSolution& p : s.points) EXPECT_EQ(p.rays, spec.cameras);
  std::printf("[ figures  ] %s: %d iterations, phi %.6g -> %.6g, redundancy %d, sigma0 %.4f\n",
              std::string(ModelName(spec.model)).c_str(), sum.iterations, sum.initial_phi, sum.phi,
              sum.redundancy, sum.sigma0);
}

TEST_P(BundleAdjustmentModels, RecoversTrueShapeWithinPredictedPrecision) {
  Spec spec;
  spec.model = GetParam();
  spec.seed = 7;
  TestNetwork t = MakeNetwork(spec);
  Network net = t.start;
  const Solution s = SolveOrDie(&net);
  ASSERT_TRUE(s.summary.converged);
  const NormalisedErrors e = PointErrors(net, t.truth, s, /*helmert=*/true);
  EXPECT_EQ(e.count, 3 * spec.points);
  EXPECT_LT(e.max, 4.5);
  EXPECT_GT(e.rms, 0.7);
  EXPECT_LT(e.rms, 1.3);
  for (const CameraSolution& c : s.cameras) {
    EXPECT_GT(c.sigma_center.minCoeff(), 0);
    EXPECT_GT(c.sigma_omega_phi_kappa_rad.minCoeff(), 0);
    EXPECT_LT(c.sigma_omega_phi_kappa_rad.maxCoeff(), 1e-3);
  }
}

TEST_P(BundleAdjustmentModels, GradientVanishesAtSolution) {
  Spec spec;
  spec.model = GetParam();
  spec.points = 40;
  TestNetwork t = MakeNetwork(spec);
  Network net = t.start;
  const std::vector<Param> params = Unknowns(net);
  const Eigen::VectorXd g0 = NumericalGradient(net, params);
  const Solution s = SolveOrDie(&net);
  ASSERT_TRUE(s.summary.converged);
  const Eigen::VectorXd g = NumericalGradient(net, params);
  EXPECT_LT(g.norm(), 1e-7 * g0.norm()) << "start " << g0.norm() << " solution " << g.norm();
  std::printf("[ figures  ] |gradient| start %.3g, solution %.3g (ratio %.1e)\n", g0.norm(),
              g.norm(), g.norm() / g0.norm());
}

TEST_P(BundleAdjustmentModels, SelfCalibrationRecoversIntrinsics) {
  Spec spec;
  spec.model = GetParam();
  spec.cameras = 6;
  spec.points = 150;
  spec.seed = 3;
  TestNetwork t = MakeNetwork(spec);
  Network net = t.start;
  std::vector<int> adjust;
  if (spec.model == CameraModel::kOpenCv) {
    using namespace opencv_index;
    adjust = {kFx, kFy, kK1, kK2};
  } else {
    using namespace photogrammetric_index;
    adjust = {kC, kK1, kK2};
  }
  for (Camera& c : net.cameras) {
    c.adjust_intrinsics = adjust;
    for (int idx : adjust) c.intrinsics[idx] *= 1.005;  // start 0.5 % off
  }
  const Solution s = SolveOrDie(&net);
  ASSERT_TRUE(s.summary.converged) << TerminationName(s.summary.termination);
  EXPECT_LE(s.summary.iterations, 8);
  EXPECT_NEAR(s.summary.sigma0, 1.0, 0.1);
  EXPECT_EQ(s.summary.redundancy,
            2 * static_cast<int>(net.observations.size()) -
                (3 * spec.points + (6 + static_cast<int>(adjust.size())) * spec.cameras) + 7);
  for (size_t j = 0; j < net.cameras.size(); ++j) {
    for (int idx : adjust) {
      const double sigma = s.cameras[j].sigma_intrinsics[idx];
      ASSERT_GT(sigma, 0);
      const double err = net.cameras[j].intrinsics[idx] - t.truth.cameras[j].intrinsics[idx];
      EXPECT_LT(std::abs(err), 4.5 * sigma)
          << "camera " << j << " " << IntrinsicNames(spec.model)[idx];
    }
    for (int idx = 0; idx < IntrinsicCount(spec.model); ++idx) {
      if (std::find(adjust.begin(), adjust.end(), idx) == adjust.end()) {
        EXPECT_EQ(s.cameras[j].sigma_intrinsics[idx], 0);
        EXPECT_EQ(net.cameras[j].intrinsics[idx], t.start.cameras[j].intrinsics[idx]);
      }
    }
  }
  const NormalisedErrors e = PointErrors(net, t.truth, s, true);
  EXPECT_LT(e.max, 4.5);
}

TEST_P(BundleAdjustmentModels, IntrinsicsGroupSharesOneSet) {
  Spec spec;
  spec.model = GetParam();
  spec.cameras = 5;
  spec.shared_intrinsics = true;
  spec.seed = 11;
  TestNetwork t = MakeNetwork(spec);
  Network net = t.start;
  std::vector<int> adjust;
  if (spec.model == CameraModel::kOpenCv) {
    using namespace opencv_index;
    adjust = {kFx, kFy, kK1, kK2};
  } else {
    using namespace photogrammetric_index;
    adjust = {kC, kK1, kK2};
  }
  for (Camera& c : net.cameras) {
    c.adjust_intrinsics = adjust;
    for (int idx : adjust) c.intrinsics[idx] *= 0.996;
  }
  const Solution s = SolveOrDie(&net);
  ASSERT_TRUE(s.summary.converged);
  EXPECT_EQ(s.summary.redundancy,
            2 * static_cast<int>(net.observations.size()) -
                (3 * spec.points + 6 * spec.cameras + static_cast<int>(adjust.size())) + 7);
  EXPECT_EQ(s.summary.redundancy, Redundancy(net, s.observations));
  EXPECT_NEAR(s.summary.sigma0, 1.0, 0.1);
  for (size_t j = 0; j < net.cameras.size(); ++j) {
    EXPECT_EQ(net.cameras[j].intrinsics.values, net.cameras[0].intrinsics.values);
    EXPECT_EQ(s.cameras[j].sigma_intrinsics, s.cameras[0].sigma_intrinsics);
  }
  for (int idx : adjust) {
    const double sigma = s.cameras[0].sigma_intrinsics[idx];
    ASSERT_GT(sigma, 0);
    EXPECT_LT(std::abs(net.cameras[0].intrinsics[idx] - t.truth.cameras[0].intrinsics[idx]),
              4.5 * sigma)
        << IntrinsicNames(spec.model)[idx];
  }
}

INSTANTIATE_TEST_SUITE_P(BothModels, BundleAdjustmentModels,
                         ::testing::Values(CameraModel::kOpenCv, CameraModel::kPhotogrammetric),
                         [](const auto& info) { return std::string(ModelName(info.param)); });

TEST(BundleAdjustment, FreeNetworkCorrectionHasNoSimilarityComponent) {
  TestNetwork t = MakeNetwork({});
  Network net = t.start;
  const Eigen::MatrixXd g = SimilarityBasis(t.start);
  const Eigen::VectorXd x0 = StackedCoordinates(t.start);
  const Solution s = SolveOrDie(&net);
  ASSERT_TRUE(s.summary.converged);
  const Eigen::VectorXd dx = StackedCoordinates(net) - x0;
  ASSERT_GT(dx.norm(), 100.0);
  double worst = 0;
  for (int k = 0; k < 7; ++k) {
    const double cosine = g.col(k).dot(dx) / (g.col(k).norm() * dx.norm());
    EXPECT_LT(std::abs(cosine), 1e-9) << "similarity component " << k;
    worst = std::max(worst, std::abs(cosine));
  }
  std::printf("[ figures  ] |correction| %.1f mm, largest similarity cosine %.1e\n", dx.norm(),
              worst);
}

TEST(BundleAdjustment, PhiAndShapeDoNotDependOnTheDatum) {
  TestNetwork t = MakeNetwork({.seed = 5});
  // (a) free network from the start values.
  Network free_a = t.start;
  const Solution sa = SolveOrDie(&free_a);
  ASSERT_TRUE(sa.summary.converged);

  // (b) free network from a start moved by a similarity (30 deg, 1.2, 500 mm).
  Similarity3 sim;
  sim.scale = 1.2;
  sim.rotation = RotationFromVector(Eigen::Vector3d(0.1, -0.3, 0.5).normalized() * 30 * kDeg);
  sim.translation = Eigen::Vector3d(500, -200, 100);
  Network free_b = t.start;
  for (Point& p : free_b.points) p.xyz = sim * p.xyz;
  for (Camera& c : free_b.cameras) c.cam_from_world = TransformCamFromWorld(c.cam_from_world, sim);
  const Solution sb = SolveOrDie(&free_b);
  ASSERT_TRUE(sb.summary.converged);

  // (c) minimal constraints: points 0 and 1 fixed, point 2 fixed in z
  // (x and y as control with a negligible weight).
  Network minimal = t.start;
  for (int i = 0; i < 3; ++i) {
    Point& p = minimal.points[i];
    p.is_control = true;
    p.control.xyz = p.xyz;
    p.control.sigma = i < 2 ? Eigen::Vector3d::Zero() : Eigen::Vector3d(1e6, 1e6, 0);
  }
  const Solution sc = SolveOrDie(&minimal);
  ASSERT_TRUE(sc.summary.converged);

  EXPECT_NEAR(sb.summary.phi, sa.summary.phi, 1e-8 * sa.summary.phi);
  EXPECT_NEAR(sc.summary.phi, sa.summary.phi, 1e-8 * sa.summary.phi);
  for (const Network* other : {&free_b, &minimal}) {
    std::vector<Eigen::Vector3d> a, b;
    for (size_t i = 0; i < free_a.points.size(); ++i) {
      a.push_back(free_a.points[i].xyz);
      b.push_back(other->points[i].xyz);
    }
    auto fit = FitHelmert(a, b);
    ASSERT_TRUE(fit.ok());
    double worst = 0;
    for (size_t i = 0; i < a.size(); ++i) worst = std::max(worst, (b[i] - *fit * a[i]).norm());
    EXPECT_LT(worst, 1e-6);
  }
}

TEST(BundleAdjustment, FixedControlPointDatum) {
  TestNetwork t = MakeNetwork({.seed = 21});
  Network net = t.start;
  std::vector<bool> control(net.points.size(), false);
  for (int i = 0; i < 6; ++i) {
    Point& p = net.points[i];
    p.is_control = true;
    p.xyz = p.control.xyz = t.truth.points[i].xyz;
    control[i] = true;
  }
  const Solution s = SolveOrDie(&net);
  ASSERT_TRUE(s.summary.converged);
  EXPECT_LE(s.summary.iterations, 6);
  EXPECT_NEAR(s.summary.sigma0, 1.0, 0.1);
  EXPECT_EQ(s.summary.redundancy, 2 * static_cast<int>(net.observations.size()) - (3 * 94 + 6 * 4));
  for (int i = 0; i < 6; ++i) {
    EXPECT_EQ(net.points[i].xyz, t.truth.points[i].xyz);  // untouched
    EXPECT_TRUE(s.points[i].covariance.isZero());
  }
  // No Helmert fit: the control defines the datum.
  const NormalisedErrors e = PointErrors(net, t.truth, s, /*helmert=*/false, control);
  EXPECT_EQ(e.count, 3 * 94);
  EXPECT_LT(e.max, 4.5);
  EXPECT_GT(e.rms, 0.7);
  EXPECT_LT(e.rms, 1.3);
}

TEST(BundleAdjustment, WeightedControlPointDatum) {
  TestNetwork t = MakeNetwork({.model = CameraModel::kPhotogrammetric, .seed = 22});
  Network net = t.start;
  std::mt19937_64 rng(99);
  std::normal_distribution<double> normal(0.0, 0.02);
  for (int i = 0; i < 8; ++i) {
    Point& p = net.points[i];
    p.is_control = true;
    p.control.sigma = Eigen::Vector3d::Constant(0.02);
    p.control.xyz = t.truth.points[i].xyz + test::Draws<3>([&] { return normal(rng); });
  }
  const Solution s = SolveOrDie(&net);
  ASSERT_TRUE(s.summary.converged);
  EXPECT_LE(s.summary.iterations, 6);
  EXPECT_DOUBLE_EQ(s.summary.phi, ComputePhi(net, nullptr));
  EXPECT_EQ(s.summary.redundancy,
            2 * static_cast<int>(net.observations.size()) + 24 - (3 * 100 + 6 * 4));
  EXPECT_NEAR(s.summary.sigma0, 1.0, 0.1);
  for (int i = 0; i < 8; ++i) EXPECT_GT(s.points[i].covariance.diagonal().minCoeff(), 0);
  const NormalisedErrors e = PointErrors(net, t.truth, s, false);
  EXPECT_LT(e.max, 4.5);
  EXPECT_GT(e.rms, 0.7);
  EXPECT_LT(e.rms, 1.3);
}

TEST(BundleAdjustment, FixedCameraDatum) {
  TestNetwork t = MakeNetwork({.cameras = 5, .seed = 23});
  Network net = t.start;
  for (int j = 0; j < 2; ++j) {
    net.cameras[j].fixed = true;
    net.cameras[j].cam_from_world = t.truth.cameras[j].cam_from_world;
  }
  const Solution s = SolveOrDie(&net);
  ASSERT_TRUE(s.summary.converged);
  EXPECT_LE(s.summary.iterations, 6);
  EXPECT_NEAR(s.summary.sigma0, 1.0, 0.1);
  for (int j = 0; j < 2; ++j) {
    EXPECT_EQ(net.cameras[j].cam_from_world.rotation, t.truth.cameras[j].cam_from_world.rotation);
    EXPECT_EQ(net.cameras[j].cam_from_world.translation,
              t.truth.cameras[j].cam_from_world.translation);
    EXPECT_TRUE(s.cameras[j].sigma_center.isZero());
    EXPECT_TRUE(s.cameras[j].sigma_omega_phi_kappa_rad.isZero());
  }
  for (int j = 2; j < 5; ++j) {
    const Eigen::Vector3d d =
        net.cameras[j].cam_from_world.Center() - t.truth.cameras[j].cam_from_world.Center();
    for (int a = 0; a < 3; ++a) EXPECT_LT(std::abs(d[a]), 4.5 * s.cameras[j].sigma_center[a]);
  }
  const NormalisedErrors e = PointErrors(net, t.truth, s, false);
  EXPECT_LT(e.max, 4.5);
  EXPECT_GT(e.rms, 0.7);
  EXPECT_LT(e.rms, 1.3);
}

TEST(BundleAdjustment, Sigma0FollowsTheActualNoise) {
  TestNetwork t = MakeNetwork({.noise_px = 0.1, .sigma_px = 0.05, .seed = 31});
  Network net = t.start;
  const Solution s = SolveOrDie(&net);
  ASSERT_TRUE(s.summary.converged);
  EXPECT_NEAR(s.summary.sigma0, 2.0, 0.2);
}

// The Schur-complement solution and covariance against a plain dense
// reference: numerical Jacobian, full normal matrix, (pseudo-)inverse.
void CheckAgainstDenseReference(const Network& start, bool free_network) {
  Network net = start;
  const Solution s = SolveOrDie(&net);
  ASSERT_TRUE(s.summary.converged);
  const std::vector<Param> params = Unknowns(net);
  const Eigen::MatrixXd j = NumericalJacobian(net, params);
  Eigen::MatrixXd n = j.transpose() * j;
  const int size = static_cast<int>(params.size());
  for (int q2 = 0; q2 < size; ++q2) {  // weighted control coordinates
    const Param& p = params[q2];
    if (p.kind != Param::kPoint || !net.points[p.index].is_control) continue;
    const double sigma = net.points[p.index].control.sigma[p.component];
    n(q2, q2) += 1.0 / (sigma * sigma);
  }
  Eigen::MatrixXd q;
  if (!free_network) {
    q = n.ldlt().solve(Eigen::MatrixXd::Identity(size, size));
  } else {
    // Inner constraints C^T dx = 0 over points and centres, referred to the
    // start; the null space from an SVD, not from the similarity formulae.
    // Any generalised inverse will do (P removes the difference): the
    // pseudo-inverse of the Jacobi-scaled matrix.
    const Eigen::VectorXd d = n.diagonal().cwiseSqrt().cwiseInverse();
    const Eigen::MatrixXd ns = d.asDiagonal() * n * d.asDiagonal();
    Eigen::JacobiSVD<Eigen::MatrixXd> svd(ns, Eigen::ComputeFullU | Eigen::ComputeFullV);
    const Eigen::VectorXd& sv = svd.singularValues();
    ASSERT_LT(sv[size - 7], 1e-8 * sv[0]);
    ASSERT_GT(sv[size - 8], 1e-8 * sv[0]);
    const Eigen::MatrixXd null = d.asDiagonal() * svd.matrixV().rightCols(7);
    Eigen::VectorXd inv = sv;
    for (int k = 0; k < size; ++k) inv[k] = k < size - 7 ? 1.0 / sv[k] : 0.0;
    const Eigen::MatrixXd pinv = d.asDiagonal() * svd.matrixV() * inv.asDiagonal() *
                                 svd.matrixU().transpose() * d.asDiagonal();
    const Eigen::MatrixXd g = SimilarityBasis(start);
    const int np = static_cast<int>(start.points.size());
    Eigen::MatrixXd c = Eigen::MatrixXd::Zero(size, 7);
    for (int q2 = 0; q2 < size; ++q2) {
      const Param& p = params[q2];
      if (p.kind == Param::kPoint) {
        c.row(q2) = g.row(3 * p.index + p.component);
      } else if (p.kind == Param::kTranslation) {
        // dC = -R^T dt.
        const Eigen::Matrix3d rt = net.cameras[p.index].cam_from_world.rotation.transpose();
        c.row(q2) = -rt.col(p.component).transpose() * g.middleRows<3>(3 * (np + p.index));
      }
    }
    const Eigen::MatrixXd proj = Eigen::MatrixXd::Identity(size, size) -
                                 null * (c.transpose() * null).inverse() * c.transpose();
    q = proj * pinv * proj.transpose();
  }
  const double s2 = s.summary.sigma0 * s.summary.sigma0;
  // Point blocks.
  for (size_t i = 0; i < net.points.size(); ++i) {
    Eigen::Matrix3d ref = Eigen::Matrix3d::Zero();
    std::vector<int> rows(3, -1);
    for (int q2 = 0; q2 < size; ++q2) {
      if (params[q2].kind == Param::kPoint && params[q2].index == static_cast<int>(i)) {
        rows[params[q2].component] = q2;
      }
    }
    for (int a = 0; a < 3; ++a) {
      for (int b = 0; b < 3; ++b) {
        if (rows[a] >= 0 && rows[b] >= 0) ref(a, b) = s2 * q(rows[a], rows[b]);
      }
    }
    const double tol = 1e-5 * std::max(ref.cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_TRUE((s.points[i].covariance - ref).cwiseAbs().maxCoeff() <= tol)
        << "point " << i << "\n"
        << s.points[i].covariance << "\nreference\n"
        << ref;
  }
  // Camera centres and interior parameters.
  for (size_t jc = 0; jc < net.cameras.size(); ++jc) {
    const Camera& cam = net.cameras[jc];
    int t0 = -1;
    for (int q2 = 0; q2 < size; ++q2) {
      const Param& p = params[q2];
      if (p.index != static_cast<int>(jc)) continue;
      if (p.kind == Param::kTranslation && p.component == 0) t0 = q2;
      if (p.kind == Param::kIntrinsic) {
        const double ref = std::sqrt(s2 * q(q2, q2));
        EXPECT_NEAR(s.cameras[jc].sigma_intrinsics[p.component], ref, 1e-5 * ref);
      }
    }
    if (t0 < 0) continue;
    const Eigen::Matrix3d rt = cam.cam_from_world.rotation.transpose();
    const Eigen::Matrix3d cc = s2 * rt * q.block<3, 3>(t0, t0) * rt.transpose();
    const Eigen::Vector3d ref = cc.diagonal().cwiseSqrt();
    for (int a = 0; a < 3; ++a) {
      EXPECT_NEAR(s.cameras[jc].sigma_center[a], ref[a], 1e-5 * ref.maxCoeff()) << jc;
    }
  }
}

TEST(BundleAdjustment, CovarianceMatchesDenseReferenceWithControl) {
  TestNetwork t = MakeNetwork({.cameras = 3, .points = 14, .seed = 41});
  Network net = t.start;
  for (int i = 0; i < 3; ++i) {
    net.points[i].is_control = true;
    net.points[i].xyz = net.points[i].control.xyz = t.truth.points[i].xyz;
  }
  net.points[3].is_control = true;  // one point fixed in z only
  net.points[3].control.xyz = net.points[3].xyz;
  net.points[3].control.sigma = Eigen::Vector3d(0.5, 0.5, 0);
  net.cameras[1].adjust_intrinsics = {opencv_index::kFx, opencv_index::kK1};
  CheckAgainstDenseReference(net, false);
}

TEST(BundleAdjustment, CovarianceMatchesDenseReferenceFreeNetwork) {
  TestNetwork t = MakeNetwork({.cameras = 3, .points = 14, .seed = 42});
  CheckAgainstDenseReference(t.start, true);
}

TEST(BundleAdjustment, CovarianceMatchesDenseReferenceFreeNetworkSelfCalibrating) {
  TestNetwork t =
      MakeNetwork({.cameras = 4, .points = 24, .model = CameraModel::kPhotogrammetric, .seed = 43});
  Network net = t.start;
  for (Camera& c : net.cameras) {
    c.adjust_intrinsics = {photogrammetric_index::kC, photogrammetric_index::kK1,
                           photogrammetric_index::kK2};
  }
  CheckAgainstDenseReference(net, true);
}

// Predicted precision against the scatter of many noisy solves of the same
// network (start at the truth, so that the inner constraints of the free
// network refer to it).
void MonteCarlo(bool free_network) {
  constexpr int kRuns = 200;
  Spec spec;
  spec.points = 30;
  spec.point_error = spec.position_error = spec.angle_error_deg = 0;
  spec.seed = 51;
  const TestNetwork base = MakeNetwork(spec);
  const int np = spec.points;
  std::vector<Eigen::Vector3d> sum_sq(np, Eigen::Vector3d::Zero()),
      sum(np, Eigen::Vector3d::Zero());
  std::vector<Eigen::Vector3d> predicted(np, Eigen::Vector3d::Zero());
  std::vector<Eigen::Vector3d> centre_sq(spec.cameras, Eigen::Vector3d::Zero());
  std::vector<Eigen::Vector3d> centre_predicted(spec.cameras, Eigen::Vector3d::Zero());
  double chi2 = 0;
  int chi2_count = 0;
  std::mt19937_64 rng(1234);
  std::normal_distribution<double> normal(0.0, spec.noise_px);
  for (int run = 0; run < kRuns; ++run) {
    Network net = base.truth;
    if (!free_network) {
      for (int i = 0; i < 5; ++i) {
        net.points[i].is_control = true;
        net.points[i].control.xyz = net.points[i].xyz;
      }
    }
    for (Observation& o : net.observations) o.uv += test::Draws<2>([&] { return normal(rng); });
    Solution s;
    ASSERT_TRUE(BundleAdjust(&net, {}, &s).ok());
    ASSERT_TRUE(s.summary.converged);
    const double s2 = s.summary.sigma0 * s.summary.sigma0;
    for (int i = free_network ? 0 : 5; i < np; ++i) {
      const Eigen::Vector3d e = net.points[i].xyz - base.truth.points[i].xyz;
      sum[i] += e;
      sum_sq[i] += e.cwiseAbs2();
      const Eigen::Matrix3d q = s.points[i].covariance / s2;  // a priori sigma0 = 1
      predicted[i] += q.diagonal();
      chi2 += e.dot(q.ldlt().solve(e));
      ++chi2_count;
    }
    for (int j = 0; j < spec.cameras; ++j) {
      const Eigen::Vector3d e =
          net.cameras[j].cam_from_world.Center() - base.truth.cameras[j].cam_from_world.Center();
      centre_sq[j] += e.cwiseAbs2();
      centre_predicted[j] += s.cameras[j].sigma_center.cwiseAbs2() / s2;
    }
  }
  double scatter = 0, model = 0, worst = 0;
  for (int i = free_network ? 0 : 5; i < np; ++i) {
    for (int a = 0; a < 3; ++a) {
      const double var = sum_sq[i][a] / kRuns;  // about the truth (unbiased estimator)
      const double pred = predicted[i][a] / kRuns;
      scatter += var;
      model += pred;
      worst = std::max(worst, std::abs(std::sqrt(var / pred) - 1));
    }
  }
  double cscatter = 0, cmodel = 0;
  for (int j = 0; j < spec.cameras; ++j) {
    cscatter += centre_sq[j].sum() / kRuns;
    cmodel += centre_predicted[j].sum() / kRuns;
  }
  const double ratio = std::sqrt(scatter / model), cratio = std::sqrt(cscatter / cmodel);
  std::printf(
      "[ figures  ] %s Monte Carlo (%d runs): scatter/predicted std dev: points %.3f "
      "(worst coordinate %.3f), centres %.3f, mean chi2 per point %.3f (3)\n",
      free_network ? "free" : "controlled", kRuns, ratio, worst, cratio, chi2 / chi2_count);
  EXPECT_NEAR(ratio, 1.0, 0.1);
  EXPECT_NEAR(cratio, 1.0, 0.15);
  EXPECT_LT(worst, 0.35);  // a single coordinate's std dev from 200 runs: +-5 % (1 sigma)
  EXPECT_NEAR(chi2 / chi2_count, 3.0, 0.3);
}

TEST(BundleAdjustment, MonteCarloScatterMatchesPredictedPrecisionControlled) { MonteCarlo(false); }
TEST(BundleAdjustment, MonteCarloScatterMatchesPredictedPrecisionFreeNetwork) { MonteCarlo(true); }

TEST(BundleAdjustment, FlagsAndDropsGrossErrors) {
  TestNetwork t = MakeNetwork({.seed = 61});
  const std::vector<int> gross = {17, 123, 201, 250, 301, 377};
  for (size_t q = 0; q < gross.size(); ++q) {
    const double angle = 1.0 + q;
    t.start.observations[gross[q]].uv += 2.0 * Eigen::Vector2d(std::cos(angle), std::sin(angle));
  }
  {
    Network net = t.start;
    const Solution s = SolveOrDie(&net);
    ASSERT_TRUE(s.summary.converged);
    EXPECT_GT(s.summary.sigma0, 1.5);
    int false_alarms = 0;
    for (size_t k = 0; k < s.observations.size(); ++k) {
      const bool is_gross = std::find(gross.begin(), gross.end(), k) != gross.end();
      if (is_gross) {
        EXPECT_TRUE(s.observations[k].outlier) << k;
      }
      if (!is_gross && s.observations[k].outlier) ++false_alarms;
      EXPECT_TRUE(s.observations[k].used);
    }
    EXPECT_LE(false_alarms, 2);
    EXPECT_EQ(s.summary.outliers, static_cast<int>(gross.size()) + false_alarms);
  }
  {
    Network net = t.start;
    AdjustmentOptions options;
    options.drop_outliers = true;
    const Solution s = SolveOrDie(&net, options);
    ASSERT_TRUE(s.summary.converged);
    EXPECT_NEAR(s.summary.sigma0, 1.0, 0.1);
    for (size_t k = 0; k < s.observations.size(); ++k) {
      const bool is_gross = std::find(gross.begin(), gross.end(), k) != gross.end();
      EXPECT_EQ(s.observations[k].outlier, is_gross) << k;
      EXPECT_EQ(s.observations[k].used, !is_gross) << k;
      // The dropped observations keep their (large) residual at the solution.
      if (is_gross) {
        EXPECT_GT(s.observations[k].residual_px.norm(), 1.5);
      }
    }
    EXPECT_EQ(s.summary.outliers, static_cast<int>(gross.size()));
    EXPECT_EQ(s.summary.redundancy,
              2 * static_cast<int>(net.observations.size() - gross.size()) - (300 + 24) + 7);
    int rays = 0;
    for (const PointSolution& p : s.points) rays += p.rays;
    EXPECT_EQ(rays, static_cast<int>(net.observations.size() - gross.size()));
    const NormalisedErrors e = PointErrors(net, t.truth, s, true);
    EXPECT_LT(e.max, 4.5);
  }
}

TEST(BundleAdjustment, FlagsPointSeenByOneCamera) {
  TestNetwork t = MakeNetwork({.seed = 71});
  // Both solved to the optimum (not to a phi tolerance), so that they can
  // be compared tightly: the optimum is found to within phi's round-off,
  // which leaves the coordinates uncertain by ~sqrt(eps) of their standard
  // deviation (2e-11 mm at -O3, 2e-8 mm at -O1, against sigma ~0.02 mm).
  AdjustmentOptions options;
  options.phi_tolerance = 0;
  options.max_iterations = 50;
  Network without = t.start;
  const Solution reference = SolveOrDie(&without, options);
  Network net = t.start;
  Point lone;
  lone.id = 99999;
  lone.xyz = Eigen::Vector3d(10, 20, 30);
  net.points.push_back(lone);
  Observation o;
  o.camera = 2;
  o.point = static_cast<int>(net.points.size()) - 1;
  o.uv = *Project(t.truth.cameras[2].intrinsics, t.truth.cameras[2].cam_from_world * lone.xyz);
  o.sigma_px = Eigen::Vector2d::Constant(0.05);
  net.observations.push_back(o);
  const Solution s = SolveOrDie(&net, options);
  EXPECT_TRUE(s.summary.converged);
  EXPECT_EQ(s.summary.points_flagged, 1);
  EXPECT_TRUE(s.points.back().flagged);
  EXPECT_EQ(s.points.back().rays, 1);
  EXPECT_TRUE(s.points.back().covariance.isZero());
  EXPECT_EQ(net.points.back().xyz, lone.xyz);  // not updated
  EXPECT_TRUE(AllFinite(net));
  // The flagged point does not take part: the rest is solved as without it,
  // and phi differs by its own misclosure.
  for (size_t i = 0; i < without.points.size(); ++i) {
    const double sigma = std::sqrt(reference.points[i].covariance.trace());
    EXPECT_LT((net.points[i].xyz - without.points[i].xyz).norm(), 1e-4 * sigma) << i;
  }
  const Eigen::Vector2d r = s.observations.back().residual_px;
  EXPECT_NEAR(s.summary.phi - reference.summary.phi, r.squaredNorm() / (0.05 * 0.05),
              1e-6 * s.summary.phi);
  EXPECT_EQ(s.summary.redundancy, reference.summary.redundancy + 2 - 3);
}

TEST(BundleAdjustment, FlagsCameraWithTooFewPoints) {
  TestNetwork t = MakeNetwork({.cameras = 5, .seed = 72});
  Network net = t.start;
  // Camera 4 keeps two observations: its pose cannot be resected.
  std::vector<Observation> kept;
  int seen = 0;
  for (const Observation& o : net.observations) {
    if (o.camera == 4 && ++seen > 2) continue;
    kept.push_back(o);
  }
  net.observations = kept;
  const Rigid3 before = net.cameras[4].cam_from_world;
  const Solution s = SolveOrDie(&net);
  EXPECT_TRUE(s.summary.converged);
  EXPECT_EQ(s.summary.cameras_flagged, 1);
  EXPECT_TRUE(s.cameras[4].flagged);
  EXPECT_TRUE(s.cameras[4].sigma_center.isZero());
  EXPECT_EQ(net.cameras[4].cam_from_world.translation, before.translation);
  EXPECT_TRUE(AllFinite(net));
}

TEST(BundleAdjustment, UndefinedDatumIsAnErrorNamingTheFreedom) {
  TestNetwork t = MakeNetwork({.seed = 81});
  {
    Network net = t.start;
    net.cameras[0].fixed = true;
    Solution s;
    const Status status = BundleAdjust(&net, {}, &s);
    ASSERT_FALSE(status.ok());
    EXPECT_NE(status.message().find("scale"), std::string::npos) << status.message();
    std::printf("[ message  ] %s\n", status.message().c_str());
    EXPECT_EQ(net.points[5].xyz, t.start.points[5].xyz);  // unchanged
  }
  {
    Network net = t.start;
    for (int i = 0; i < 2; ++i) {
      net.points[i].is_control = true;
      net.points[i].control.xyz = net.points[i].xyz;
    }
    Solution s;
    const Status status = BundleAdjust(&net, {}, &s);
    ASSERT_FALSE(status.ok());
    EXPECT_NE(status.message().find("rotation"), std::string::npos) << status.message();
    std::printf("[ message  ] %s\n", status.message().c_str());
    // The axis named is the line through the two control points.
    const size_t at = status.message().find("direction (");
    ASSERT_NE(at, std::string::npos);
    Eigen::Vector3d axis;
    ASSERT_EQ(std::sscanf(status.message().c_str() + at, "direction (%lf, %lf, %lf)", &axis[0],
                          &axis[1], &axis[2]),
              3);
    const Eigen::Vector3d line = (net.points[1].xyz - net.points[0].xyz).normalized();
    EXPECT_GT(std::abs(axis.normalized().dot(line)), 0.999);
  }
}

TEST(BundleAdjustment, InvalidObservationsAreNotUsedAndNothingBecomesNaN) {
  TestNetwork t = MakeNetwork({.seed = 91});
  Network net = t.start;
  net.observations[3].uv[0] = std::nan("");
  net.observations[8].sigma_px[1] = 0;
  const Solution s = SolveOrDie(&net);
  EXPECT_TRUE(s.summary.converged);
  EXPECT_FALSE(s.observations[3].used);
  EXPECT_FALSE(s.observations[8].used);
  EXPECT_TRUE(std::isfinite(s.summary.phi));
  EXPECT_TRUE(AllFinite(net));
  EXPECT_EQ(s.summary.redundancy, Redundancy(net, s.observations));
}

TEST(BundleAdjustment, RespectsIterationBudget) {
  TestNetwork t = MakeNetwork({});
  Network net = t.start;
  AdjustmentOptions options;
  options.max_iterations = 2;
  const Solution s = SolveOrDie(&net, options);
  EXPECT_FALSE(s.summary.converged);
  EXPECT_EQ(s.summary.termination, Termination::kIterationBudget);
  EXPECT_EQ(s.summary.iterations, 2);
  EXPECT_LT(s.summary.phi, s.summary.initial_phi);
}

TEST(BundleAdjustment, RespectsTimeBudget) {
  TestNetwork t = MakeNetwork({});
  Network net = t.start;
  AdjustmentOptions options;
  options.time_budget_us = 1;  // spent by the first iteration
  const Solution s = SolveOrDie(&net, options);
  EXPECT_FALSE(s.summary.converged);
  EXPECT_EQ(s.summary.termination, Termination::kTimeBudget);
  EXPECT_EQ(s.summary.iterations, 1);
  EXPECT_LT(s.summary.phi, s.summary.initial_phi);
  EXPECT_TRUE(AllFinite(net));
}

TEST(BundleAdjustment, WarmStartAtTheSolutionConvergesAtOnce) {
  TestNetwork t = MakeNetwork({.seed = 101});
  Network net = t.start;
  const Solution first = SolveOrDie(&net);
  const Solution second = SolveOrDie(&net);
  EXPECT_TRUE(second.summary.converged);
  EXPECT_LE(second.summary.iterations, 1);
  EXPECT_NEAR(second.summary.phi, first.summary.phi, 1e-9 * first.summary.phi);
}

}  // namespace
}  // namespace sepadj
