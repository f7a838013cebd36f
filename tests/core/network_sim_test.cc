#include "core/sim/network_sim.h"

#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <set>
#include <string>
#include <vector>

#include "core/geometry/rotation.h"
#include "core/network/validate.h"

namespace sepadj {
namespace {

constexpr CameraModel kModels[] = {CameraModel::kOpenCv, CameraModel::kPhotogrammetric};
constexpr SimLayout kLayouts[] = {SimLayout::kRing, SimLayout::kConvergent, SimLayout::kOverhead};

SimulatedNetwork Simulate(const SimOptions& options) {
  Result<SimulatedNetwork> sim = SimulateNetwork(options);
  EXPECT_TRUE(sim.ok()) << (sim.ok() ? "" : sim.error().message);
  return sim.ok() ? std::move(sim).value() : SimulatedNetwork{};
}

// Residual of observation i of `observations_from`, evaluated with the
// cameras and points of `at`.
Eigen::Vector2d ResidualAt(const Network& at, const Network& observations_from, size_t i) {
  const Observation& obs = observations_from.observations[i];
  const Camera& camera = at.cameras[obs.camera];
  Eigen::Vector2d r = Eigen::Vector2d::Constant(NAN);
  EXPECT_TRUE(ObservationResidual(camera.intrinsics,
                                  camera.cam_from_world * at.points[obs.point].xyz, obs.uv, &r,
                                  nullptr, nullptr));
  return r;
}

// Relative tolerance on a sample standard deviation (or RMS) of n normal
// variates: its own standard deviation is ~ 1 / sqrt(2 n); 4 of them.
double StdTolerance(size_t n) { return 4.0 / std::sqrt(2.0 * static_cast<double>(n)); }

void ExpectSameNetwork(const Network& a, const Network& b) {
  ASSERT_EQ(a.cameras.size(), b.cameras.size());
  ASSERT_EQ(a.points.size(), b.points.size());
  ASSERT_EQ(a.observations.size(), b.observations.size());
  for (size_t c = 0; c < a.cameras.size(); ++c) {
    EXPECT_EQ(a.cameras[c].cam_from_world.rotation, b.cameras[c].cam_from_world.rotation);
    EXPECT_EQ(a.cameras[c].cam_from_world.translation, b.cameras[c].cam_from_world.translation);
    EXPECT_EQ(a.cameras[c].intrinsics.values, b.cameras[c].intrinsics.values);
  }
  for (size_t j = 0; j < a.points.size(); ++j) EXPECT_EQ(a.points[j].xyz, b.points[j].xyz);
  for (size_t i = 0; i < a.observations.size(); ++i) {
    EXPECT_EQ(a.observations[i].camera, b.observations[i].camera);
    EXPECT_EQ(a.observations[i].point, b.observations[i].point);
    EXPECT_EQ(a.observations[i].uv, b.observations[i].uv);
  }
}

TEST(NetworkSim, SameSeedSameNetworkOtherSeedOther) {
  SimOptions options;
  options.visibility = 0.7;
  options.gross_error_fraction = 0.02;
  ApplyStartPreset("cold", &options);
  const SimulatedNetwork a = Simulate(options);
  const SimulatedNetwork b = Simulate(options);
  ExpectSameNetwork(a.network, b.network);
  ExpectSameNetwork(a.truth, b.truth);
  EXPECT_EQ(a.gross_error, b.gross_error);

  options.seed = 2;
  const SimulatedNetwork c = Simulate(options);
  ASSERT_FALSE(c.network.points.empty());
  EXPECT_NE(a.truth.points[0].xyz, c.truth.points[0].xyz);
  EXPECT_NE(a.network.cameras[0].cam_from_world.translation,
            c.network.cameras[0].cam_from_world.translation);
}

TEST(NetworkSim, TruthObservationsHaveZeroResidual) {
  for (CameraModel model : kModels) {
    for (SimLayout layout : kLayouts) {
      SimOptions options;
      options.model = model;
      options.layout = layout;
      options.cameras = 6;
      options.points = 300;
      const SimulatedNetwork sim = Simulate(options);
      ASSERT_FALSE(sim.truth.observations.empty());
      double max_residual = 0;
      for (size_t i = 0; i < sim.truth.observations.size(); ++i) {
        max_residual = std::max(max_residual, ResidualAt(sim.truth, sim.truth, i).norm());
      }
      EXPECT_LT(max_residual, 1e-9) << ModelName(model) << " " << LayoutName(layout);
    }
  }
}

TEST(NetworkSim, NoisyResidualsAtTruthHaveTheImageNoise) {
  for (CameraModel model : kModels) {
    SimOptions options;
    options.model = model;
    options.cameras = 6;
    options.points = 1000;
    options.image_noise_px = 0.1;
    options.sigma_px = 0.07;
    const SimulatedNetwork sim = Simulate(options);
    double sum2 = 0, sum = 0;
    const size_t n = sim.network.observations.size();
    for (size_t i = 0; i < n; ++i) {
      const Eigen::Vector2d r = ResidualAt(sim.truth, sim.network, i);
      sum2 += r.squaredNorm();
      sum += r.sum();
      EXPECT_EQ(sim.network.observations[i].sigma_px, Eigen::Vector2d(0.07, 0.07));
    }
    const double rms = std::sqrt(sum2 / (2.0 * n));
    // The photogrammetric residual is the misclosure in corrected image
    // space: it differs from the pixel error by the distortion's derivative
    // (well under 1% here).
    const double model_tolerance = model == CameraModel::kOpenCv ? 0.0 : 0.01;
    EXPECT_NEAR(rms / options.image_noise_px, 1.0, StdTolerance(2 * n) + model_tolerance)
        << ModelName(model);
    // Unbiased: the mean is within 4 standard errors of zero.
    EXPECT_LT(std::abs(sum / (2.0 * n)), 4.0 * options.image_noise_px / std::sqrt(2.0 * n));
  }
}

// Each point seen by >= 2 distinct cameras, in front of them at the start
// and at the truth, observed inside the image.
void ExpectValidNetwork(const SimulatedNetwork& sim) {
  const Network& net = sim.network;
  for (const Network* n : {&sim.network, &sim.truth}) {
    const Status status = ValidateNetwork(*n, n == &sim.truth ? "truth" : "network");
    EXPECT_TRUE(status.ok()) << status.message();
  }
  std::vector<std::set<int>> cameras_of_point(net.points.size());
  std::set<std::pair<int, int>> pairs;
  for (size_t i = 0; i < net.observations.size(); ++i) {
    const Observation& obs = net.observations[i];
    ASSERT_GE(obs.camera, 0);
    ASSERT_LT(obs.camera, static_cast<int>(net.cameras.size()));
    ASSERT_GE(obs.point, 0);
    ASSERT_LT(obs.point, static_cast<int>(net.points.size()));
    EXPECT_TRUE(pairs.emplace(obs.camera, obs.point).second) << "duplicate observation";
    cameras_of_point[obs.point].insert(obs.camera);
    for (const Network* n : {&sim.network, &sim.truth}) {
      EXPECT_GT((n->cameras[obs.camera].cam_from_world * n->points[obs.point].xyz).z(), 0);
    }
    const Eigen::Vector2d uv = sim.truth.observations[i].uv;
    const Camera& camera = net.cameras[obs.camera];
    EXPECT_TRUE(uv.x() >= 0 && uv.x() <= camera.width - 1 && uv.y() >= 0 &&
                uv.y() <= camera.height - 1);
  }
  for (size_t j = 0; j < net.points.size(); ++j) {
    EXPECT_GE(cameras_of_point[j].size(), 2u) << "point " << net.points[j].id;
  }
  // Cameras look at the object: its centre images near the image centre.
  for (const Camera& camera : sim.truth.cameras) {
    const auto uv = Project(camera.intrinsics, camera.cam_from_world * Eigen::Vector3d::Zero());
    ASSERT_TRUE(uv.has_value());
    EXPECT_NEAR(uv->x(), (camera.width - 1) / 2.0, 0.05 * camera.width);
    EXPECT_NEAR(uv->y(), (camera.height - 1) / 2.0, 0.05 * camera.height);
  }
}

TEST(NetworkSim, EveryLayoutAndModelGivesAValidNetwork) {
  for (CameraModel model : kModels) {
    for (SimLayout layout : kLayouts) {
      for (int cameras : {2, 4, 9, 16}) {
        SimOptions options;
        options.model = model;
        options.layout = layout;
        options.cameras = cameras;
        options.points = 200;
        ApplyStartPreset("cold", &options);
        const SimulatedNetwork sim = Simulate(options);
        SCOPED_TRACE(std::string(ModelName(model)) + " " + std::string(LayoutName(layout)) + " " +
                     std::to_string(cameras));
        ExpectValidNetwork(sim);
        // Full visibility: every point is seen by every camera.
        EXPECT_EQ(sim.network.observations.size(), static_cast<size_t>(cameras * 200));
      }
    }
  }
}

TEST(NetworkSim, PartialVisibilityKeepsTwoRaysPerPoint) {
  SimOptions options;
  options.cameras = 8;
  options.points = 1000;
  const size_t full = Simulate(options).network.observations.size();
  for (double visibility : {0.5, 0.2, 0.01}) {
    options.visibility = visibility;
    const SimulatedNetwork sim = Simulate(options);
    SCOPED_TRACE(visibility);
    ExpectValidNetwork(sim);
    const size_t n = sim.network.observations.size();
    EXPECT_LT(n, full);
    // At least the Bernoulli share, at most that plus the top-ups to 2 rays.
    const double expected = visibility * full;
    EXPECT_GT(n, expected - 4 * std::sqrt(expected));
    EXPECT_LE(n, std::max(expected + 4 * std::sqrt(expected), 0.0) + 2.0 * options.points);
    std::vector<int> per_camera(options.cameras, 0);
    for (const Observation& obs : sim.network.observations) ++per_camera[obs.camera];
    for (int count : per_camera) EXPECT_GE(count, 8);
  }
}

TEST(NetworkSim, ControlDatumsHaveTheRequestedControl) {
  for (SimDatum datum : {SimDatum::kFixedControl, SimDatum::kWeightedControl}) {
    SimOptions options;
    options.datum = datum;
    options.control_points = 7;
    options.control_sigma = 0.02;
    ApplyStartPreset("cold", &options);
    const SimulatedNetwork sim = Simulate(options);
    ExpectValidNetwork(sim);
    const double sigma = datum == SimDatum::kFixedControl ? 0.0 : 0.02;
    int control = 0;
    std::vector<Eigen::Vector3d> control_xyz;
    for (size_t j = 0; j < sim.network.points.size(); ++j) {
      const Point& point = sim.network.points[j];
      const Point& truth = sim.truth.points[j];
      EXPECT_EQ(point.is_control, truth.is_control);
      if (!point.is_control) continue;
      ++control;
      control_xyz.push_back(truth.xyz);
      EXPECT_EQ(point.control.sigma, Eigen::Vector3d::Constant(sigma));
      EXPECT_EQ(truth.control.sigma, Eigen::Vector3d::Constant(sigma));
      EXPECT_EQ(truth.control.xyz, truth.xyz);
      // The start value of a control point is its control value.
      EXPECT_EQ(point.xyz, point.control.xyz);
      const Eigen::Vector3d error = point.control.xyz - truth.xyz;
      if (datum == SimDatum::kFixedControl) {
        EXPECT_EQ(error, Eigen::Vector3d::Zero());
      } else {
        EXPECT_GT(error.norm(), 0.0);
        EXPECT_LT(error.cwiseAbs().maxCoeff(), 5 * sigma);
      }
    }
    EXPECT_EQ(control, 7) << DatumName(datum);
    // Well spread: the control spans most of the object in two directions.
    Eigen::Vector3d mean = Eigen::Vector3d::Zero();
    for (const auto& p : control_xyz) mean += p / control_xyz.size();
    Eigen::Matrix3d scatter = Eigen::Matrix3d::Zero();
    for (const auto& p : control_xyz)
      scatter += (p - mean) * (p - mean).transpose() / control_xyz.size();
    const Eigen::Vector3d ev =
        Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(scatter).eigenvalues();
    EXPECT_GT(std::sqrt(ev[1]), 0.25 * options.object_size);
    for (const Camera& camera : sim.network.cameras) EXPECT_FALSE(camera.fixed);
  }
}

TEST(NetworkSim, FreeAndFixedCameraDatums) {
  SimOptions options;
  ApplyStartPreset("cold", &options);
  const SimulatedNetwork free = Simulate(options);
  for (const Point& point : free.network.points) EXPECT_FALSE(point.is_control);
  for (const Camera& camera : free.network.cameras) EXPECT_FALSE(camera.fixed);

  options.datum = SimDatum::kFixedCameras;
  options.cameras = 6;
  options.fixed_cameras = 3;
  const SimulatedNetwork fixed = Simulate(options);
  ExpectValidNetwork(fixed);
  for (const Point& point : fixed.network.points) EXPECT_FALSE(point.is_control);
  for (int c = 0; c < 6; ++c) {
    const Camera& camera = fixed.network.cameras[c];
    const Camera& truth = fixed.truth.cameras[c];
    EXPECT_EQ(camera.fixed, c < 3);
    EXPECT_EQ(truth.fixed, c < 3);
    const bool at_truth = camera.cam_from_world.rotation == truth.cam_from_world.rotation &&
                          camera.cam_from_world.translation == truth.cam_from_world.translation;
    EXPECT_EQ(at_truth, c < 3) << camera.id;
  }
}

TEST(NetworkSim, StartPerturbationsHaveTheRequestedSize) {
  SimOptions options;
  options.cameras = 16;
  options.points = 2000;
  options.start_point_error = 7;
  options.start_position_error = 30;
  options.start_angle_error_deg = 1.5;
  // Cameras: pool 20 networks for enough samples.
  double point_sum2 = 0, position_sum2 = 0, angle_sum2 = 0;
  size_t point_n = 0, camera_n = 0;
  for (uint64_t seed = 1; seed <= 20; ++seed) {
    options.seed = seed;
    options.points = seed == 1 ? 2000 : 10;
    const SimulatedNetwork sim = Simulate(options);
    for (size_t j = 0; j < sim.network.points.size(); ++j) {
      point_sum2 += (sim.network.points[j].xyz - sim.truth.points[j].xyz).squaredNorm();
      point_n += 3;
    }
    for (size_t c = 0; c < sim.network.cameras.size(); ++c) {
      const Rigid3& start = sim.network.cameras[c].cam_from_world;
      const Rigid3& truth = sim.truth.cameras[c].cam_from_world;
      position_sum2 += (start.Center() - truth.Center()).squaredNorm();
      angle_sum2 += VectorFromRotation(start.rotation * truth.rotation.transpose()).squaredNorm();
      camera_n += 3;
    }
  }
  const double point_std = std::sqrt(point_sum2 / point_n);
  const double position_std = std::sqrt(position_sum2 / camera_n);
  const double angle_std_deg = std::sqrt(angle_sum2 / camera_n) * 180.0 / std::numbers::pi;
  EXPECT_NEAR(point_std / 7, 1.0, StdTolerance(point_n));
  EXPECT_NEAR(position_std / 30, 1.0, StdTolerance(camera_n));
  EXPECT_NEAR(angle_std_deg / 1.5, 1.0, StdTolerance(camera_n));

  // Exact start: the network holds the truth.
  options.start_point_error = options.start_position_error = options.start_angle_error_deg = 0;
  options.image_noise_px = 0;
  const SimulatedNetwork exact = Simulate(options);
  ExpectSameNetwork(exact.network, exact.truth);
}

TEST(NetworkSim, StartPresets) {
  SimOptions options;
  ASSERT_TRUE(ApplyStartPreset("warm", &options).ok());
  EXPECT_EQ(options.start_point_error, 0.05);
  EXPECT_EQ(options.start_position_error, 0.05);
  EXPECT_EQ(options.start_angle_error_deg, 0.002);
  ASSERT_TRUE(ApplyStartPreset("cold", &options).ok());
  EXPECT_GE(options.start_point_error, 10);
  EXPECT_GE(options.start_position_error, 10);
  EXPECT_GE(options.start_angle_error_deg, 1);
  ASSERT_TRUE(ApplyStartPreset("exact", &options).ok());
  EXPECT_EQ(options.start_point_error, 0);
  const Status bad = ApplyStartPreset("tepid", &options);
  EXPECT_FALSE(bad.ok());
  EXPECT_NE(bad.message().find("tepid"), std::string::npos);
}

TEST(NetworkSim, GrossErrorFractionIsRespected) {
  SimOptions options;
  options.points = 500;
  options.image_noise_px = 0;
  options.gross_error_fraction = 0.03;
  options.gross_error_px = 7;
  const SimulatedNetwork sim = Simulate(options);
  const size_t n = sim.network.observations.size();
  ASSERT_EQ(sim.gross_error.size(), n);
  const size_t expected = static_cast<size_t>(std::llround(0.03 * n));
  size_t count = 0;
  std::vector<size_t> indices;
  for (size_t i = 0; i < n; ++i) {
    const double error = (sim.network.observations[i].uv - sim.truth.observations[i].uv).norm();
    if (sim.gross_error[i]) {
      ++count;
      indices.push_back(i);
      EXPECT_NEAR(error, 7.0, 1e-9);
    } else {
      EXPECT_EQ(error, 0.0);
    }
  }
  EXPECT_EQ(count, expected);
  EXPECT_EQ(sim.truth.meta.at("kind"), "truth");
  EXPECT_EQ(sim.truth.meta.at("seed"), 1);
  EXPECT_EQ(sim.truth.meta.at("gross_error_observations").get<std::vector<size_t>>(), indices);
  EXPECT_EQ(sim.network.meta.at("kind"), "simulated");

  options.gross_error_fraction = 0;
  for (bool gross : Simulate(options).gross_error) EXPECT_FALSE(gross);
}

TEST(NetworkSim, IntrinsicsAreRealistic) {
  SimOptions options;
  options.cameras = 8;
  for (const Camera& camera : Simulate(options).truth.cameras) {
    using namespace opencv_index;
    const Intrinsics& k = camera.intrinsics;
    EXPECT_EQ(k.model, CameraModel::kOpenCv);
    EXPECT_NEAR(k[kFx], 2400, 50);
    EXPECT_EQ(k[kFx], k[kFy]);
    EXPECT_NEAR(k[kCx], 1023.5, 10);
    EXPECT_NEAR(k[kCy], 1023.5, 10);
    EXPECT_NEAR(k[kK1], -0.1, 0.03);
    EXPECT_NEAR(k[kK2], 0.05, 0.015);
    EXPECT_GT(std::abs(k[kP1]), 0);
    EXPECT_LE(std::abs(k[kP1]), 1e-3);
    EXPECT_TRUE(camera.intrinsics_group.empty());
  }
  options.model = CameraModel::kPhotogrammetric;
  const SimulatedNetwork photo = Simulate(options);
  EXPECT_NE(photo.truth.cameras[0].intrinsics.values, photo.truth.cameras[1].intrinsics.values);
  for (const Camera& camera : photo.truth.cameras) {
    using namespace photogrammetric_index;
    const Intrinsics& k = camera.intrinsics;
    EXPECT_EQ(k.model, CameraModel::kPhotogrammetric);
    EXPECT_EQ(k.pixel_size_mm, Eigen::Vector2d(0.0055, 0.0055));
    EXPECT_GE(k[kC], 12);
    EXPECT_LE(k[kC], 16);
    EXPECT_NEAR(k[kXp], 1023.5 * 0.0055, 0.05);
    EXPECT_NEAR(k[kYp], 1023.5 * 0.0055, 0.05);
    EXPECT_GT(k[kK1], 0.5e-4);
    EXPECT_LT(k[kK1], 5e-4);
    EXPECT_GT(std::abs(k[kB1]), 0);
    EXPECT_LT(std::abs(k[kB1]), 1e-4);
  }

  options.distortion = false;
  for (CameraModel model : kModels) {
    options.model = model;
    for (const Camera& camera : Simulate(options).truth.cameras) {
      // Everything after the focal length and principal point is distortion.
      for (int i = model == CameraModel::kOpenCv ? 4 : 3; i < kMaxIntrinsics; ++i) {
        EXPECT_EQ(camera.intrinsics[i], 0.0) << IntrinsicNames(model)[i];
      }
    }
  }
}

TEST(NetworkSim, SharedIntrinsicsAndSelfCalibration) {
  for (CameraModel model : kModels) {
    SimOptions options;
    options.model = model;
    options.cameras = 5;
    options.shared_intrinsics = true;
    options.adjust_intrinsics = model == CameraModel::kOpenCv
                                    ? std::vector<std::string>{"fx", "fy", "k1", "k2"}
                                    : std::vector<std::string>{"c_mm", "xp_mm", "k1", "b2"};
    const SimulatedNetwork sim = Simulate(options);
    ExpectValidNetwork(sim);
    std::vector<int> indices;
    for (const std::string& name : options.adjust_intrinsics) {
      indices.push_back(*IntrinsicIndex(model, name));
    }
    for (const Network* n : {&sim.network, &sim.truth}) {
      for (const Camera& camera : n->cameras) {
        EXPECT_EQ(camera.intrinsics_group, "g0");
        EXPECT_EQ(camera.intrinsics.values, n->cameras[0].intrinsics.values);
        EXPECT_EQ(camera.intrinsics.pixel_size_mm, n->cameras[0].intrinsics.pixel_size_mm);
        EXPECT_EQ(camera.adjust_intrinsics, indices);
      }
    }
  }
}

TEST(NetworkSim, ValidateSaysWhatIsOutOfRange) {
  auto message_of = [](const SimOptions& options) {
    const Status status = options.Validate();
    EXPECT_FALSE(status.ok());
    // SimulateNetwork refuses with the same message.
    const Result<SimulatedNetwork> sim = SimulateNetwork(options);
    EXPECT_FALSE(sim.ok());
    if (!sim.ok()) {
      EXPECT_EQ(sim.error().message, status.message());
    }
    return status.message();
  };
  EXPECT_TRUE(SimOptions{}.Validate().ok());
  auto expect_mentions = [&](const SimOptions& options, std::vector<std::string> words) {
    const std::string message = message_of(options);
    for (const std::string& word : words) {
      EXPECT_NE(message.find(word), std::string::npos) << message << " lacks " << word;
    }
  };
  SimOptions o;
  o.cameras = 1;
  expect_mentions(o, {"cameras", "2..16", "got 1"});
  o = {};
  o.cameras = 17;
  expect_mentions(o, {"cameras", "got 17"});
  o = {};
  o.points = 5;
  expect_mentions(o, {"points", "10..10000"});
  o = {};
  o.visibility = 0;
  expect_mentions(o, {"visibility"});
  o = {};
  o.distance = 500;
  expect_mentions(o, {"distance", "object_size"});
  o = {};
  o.sigma_px = 0;
  expect_mentions(o, {"sigma_px", "positive"});
  o = {};
  o.image_noise_px = -1;
  expect_mentions(o, {"image_noise_px"});
  o = {};
  o.datum = SimDatum::kFixedControl;
  o.control_points = 2;
  expect_mentions(o, {"control_points", "3..points"});
  o = {};
  o.datum = SimDatum::kWeightedControl;
  o.control_sigma = 0;
  expect_mentions(o, {"control_sigma"});
  o = {};
  o.datum = SimDatum::kFixedCameras;
  o.fixed_cameras = 1;
  expect_mentions(o, {"fixed_cameras", "scale"});
  o = {};
  o.start_angle_error_deg = 45;
  expect_mentions(o, {"start_angle_error_deg"});
  o = {};
  o.gross_error_fraction = 0.9;
  expect_mentions(o, {"gross_error_fraction"});
  o = {};
  o.model = CameraModel::kPhotogrammetric;
  o.adjust_intrinsics = {"fx"};
  expect_mentions(o, {"\"fx\"", "photogrammetric", "c_mm"});
  o = {};
  o.adjust_intrinsics = {"k1", "k1"};
  expect_mentions(o, {"k1", "twice"});
  o = {};
  o.width = 10;
  expect_mentions(o, {"width"});

  // Options that only matter for another datum are not checked.
  o = {};
  o.control_points = 0;
  o.fixed_cameras = 0;
  EXPECT_TRUE(o.Validate().ok());
}

// --- Weakly linked camera groups ---------------------------------------------

SimOptions Groups(int cameras, int points, int groups, int link, double visibility = 1.0) {
  SimOptions o;
  o.cameras = cameras;
  o.points = points;
  o.layout = SimLayout::kRing;
  o.camera_groups = groups;
  o.group_link_points = link;
  o.visibility = visibility;
  ApplyStartPreset("cold", &o);
  return o;
}

int GroupOf(const SimOptions& o, int camera) { return camera * o.camera_groups / o.cameras; }

// Distinct points per camera pair, and per point the set of groups that see it.
struct Sharing {
  std::vector<std::vector<int>> pair;  // [a][b]: points seen by both
  std::vector<std::set<int>> point_groups;
  std::vector<std::vector<int>> rays_per_group;  // [point][group]
};
Sharing Share(const SimOptions& o, const Network& net) {
  Sharing s;
  std::vector<std::set<int>> cameras(net.points.size());
  for (const Observation& obs : net.observations) cameras[obs.point].insert(obs.camera);
  s.pair.assign(o.cameras, std::vector<int>(o.cameras, 0));
  s.point_groups.resize(net.points.size());
  s.rays_per_group.assign(net.points.size(), std::vector<int>(o.camera_groups, 0));
  for (size_t p = 0; p < net.points.size(); ++p) {
    for (int a : cameras[p]) {
      s.point_groups[p].insert(GroupOf(o, a));
      ++s.rays_per_group[p][GroupOf(o, a)];
      for (int b : cameras[p]) {
        if (a != b) ++s.pair[a][b];
      }
    }
  }
  return s;
}

TEST(NetworkSim, CameraGroupsAreWeaklyLinked) {
  for (const SimOptions& o :
       {Groups(8, 400, 2, 5), Groups(16, 1000, 4, 3, 0.5), Groups(12, 600, 3, 10)}) {
    SCOPED_TRACE(std::to_string(o.cameras) + " cameras, " + std::to_string(o.camera_groups) +
                 " groups, visibility " + std::to_string(o.visibility));
    const SimulatedNetwork sim = Simulate(o);
    EXPECT_TRUE(ValidateNetwork(sim.network, "sim").ok());
    const Sharing s = Share(o, sim.network);
    // Only link points are seen by two groups, exactly group_link_points per
    // pair of consecutive groups, each with >= 2 rays in both; none by
    // three groups or by groups that are not consecutive.
    std::vector<int> links(o.camera_groups, 0);
    for (size_t p = 0; p < s.point_groups.size(); ++p) {
      const std::set<int>& g = s.point_groups[p];
      ASSERT_LE(g.size(), 2u) << "point " << p;
      if (g.size() < 2) continue;
      ASSERT_EQ(*g.rbegin() - *g.begin(), 1) << "point " << p << " links groups that are not next";
      ++links[*g.begin()];
      for (int k : g) EXPECT_GE(s.rays_per_group[p][k], 2) << "point " << p << " group " << k;
    }
    for (int k = 0; k + 1 < o.camera_groups; ++k) EXPECT_EQ(links[k], o.group_link_points);
    // Camera pairs: within a group they share many points, across groups at
    // most the link points.
    int min_within = o.points, max_across = 0;
    for (int a = 0; a < o.cameras; ++a) {
      for (int b = a + 1; b < o.cameras; ++b) {
        if (GroupOf(o, a) == GroupOf(o, b)) {
          min_within = std::min(min_within, s.pair[a][b]);
        } else {
          max_across = std::max(max_across, s.pair[a][b]);
        }
      }
    }
    std::printf("camera pairs share >= %d points within a group, <= %d across groups\n", min_within,
                max_across);
    EXPECT_LE(max_across, o.group_link_points);
    EXPECT_GE(min_within, 5 * o.group_link_points);
    EXPECT_EQ(SimOptionsToJson(o).at("camera_groups"), o.camera_groups);
    EXPECT_EQ(sim.network.meta.at("options").at("group_link_points"), o.group_link_points);
  }
}

TEST(NetworkSim, ControlCanBeInOneGroupOnly) {
  SimOptions o = Groups(8, 400, 2, 5);
  o.datum = SimDatum::kFixedControl;
  o.control_group = 1;
  const SimulatedNetwork sim = Simulate(o);
  const Sharing s = Share(o, sim.network);
  int control = 0;
  for (size_t p = 0; p < sim.network.points.size(); ++p) {
    if (!sim.network.points[p].is_control) continue;
    ++control;
    EXPECT_EQ(s.point_groups[p], std::set<int>{1}) << "control point " << p;
  }
  EXPECT_EQ(control, o.control_points);
  EXPECT_TRUE(ValidateNetwork(sim.network, "sim").ok());
}

TEST(NetworkSim, CameraGroupOptionsAreValidated) {
  const auto message_of = [](const SimOptions& o) {
    const Status status = o.Validate();
    EXPECT_FALSE(status.ok());
    return status.ok() ? std::string() : status.message();
  };
  SimOptions o = Groups(8, 400, 5, 5);
  EXPECT_NE(message_of(o).find("camera_groups must be in 1..cameras / 2 (4) (got 5)"),
            std::string::npos)
      << message_of(o);
  o = Groups(8, 400, 2, 2);
  EXPECT_NE(message_of(o).find("group_link_points must be at least 3 with camera_groups > 1 "
                               "(got 2): fewer targets seen by two groups leave the relative "
                               "position, orientation and scale of the groups free"),
            std::string::npos)
      << message_of(o);
  o = Groups(8, 100, 2, 30);
  EXPECT_NE(message_of(o).find("at most points / 4 (25)"), std::string::npos) << message_of(o);
  o = Groups(8, 400, 2, 5);
  o.control_group = 2;
  EXPECT_NE(message_of(o).find("control_group must be -1 (the whole field) or a group in 0..1"),
            std::string::npos)
      << message_of(o);
  o.camera_groups = 1;  // link points ignored, control_group 0..0
  o.control_group = 0;
  o.group_link_points = 0;
  EXPECT_TRUE(o.Validate().ok());
}

// The validator refuses a network whose groups share fewer than 3 points
// (what the simulator does not generate): one of the 3 link points dropped
// from the second group's view leaves the rotation about the line through
// the other two free.
TEST(NetworkSim, UnderLinkedGroupsAreRefusedByTheValidator) {
  for (SimDatum datum : {SimDatum::kFree, SimDatum::kFixedControl, SimDatum::kFixedCameras}) {
    SimOptions o = Groups(8, 400, 2, 3);
    o.datum = datum;
    o.control_group = datum == SimDatum::kFixedControl ? 0 : -1;
    const SimulatedNetwork sim = Simulate(o);
    ASSERT_TRUE(ValidateNetwork(sim.network, "sim").ok());
    const Sharing s = Share(o, sim.network);
    for (int keep : {2, 1}) {
      SCOPED_TRACE(std::string(DatumName(datum)) + ", " + std::to_string(keep) + " link points");
      Network net = sim.network;
      int dropped = 0;
      std::vector<int> drop;
      for (size_t p = 0; p < s.point_groups.size(); ++p) {
        if (s.point_groups[p].size() == 2 && static_cast<int>(drop.size()) < 3 - keep) {
          drop.push_back(static_cast<int>(p));
        }
      }
      std::vector<Observation> kept;
      for (const Observation& obs : net.observations) {
        const bool gone = std::find(drop.begin(), drop.end(), obs.point) != drop.end() &&
                          GroupOf(o, obs.camera) == 1;
        dropped += gone ? 1 : 0;
        if (!gone) kept.push_back(obs);
      }
      ASSERT_GT(dropped, 0);
      net.observations = kept;
      const Status status = ValidateNetwork(net, "groups.json");
      ASSERT_FALSE(status.ok());
      const std::string& m = status.message();
      std::printf("%s\n", m.c_str());
      EXPECT_NE(m.find("groups.json: datum: under-defined: cameras "), std::string::npos) << m;
      EXPECT_NE(m.find("are tied to the other cameras by " + std::to_string(keep) + " point"),
                std::string::npos)
          << m;
      EXPECT_NE(m.find(keep == 2 ? "rotation about the axis" : "rotation about any axis through"),
                std::string::npos)
          << m;
      if (keep == 1) {
        EXPECT_NE(m.find("the scale is free"), std::string::npos) << m;
      }
      EXPECT_NE(m.find("add points seen from cameras of both sides (at least 3, not on one line)"),
                std::string::npos)
          << m;
    }
  }
}

TEST(NetworkSim, NamesRoundTrip) {
  for (SimLayout layout : kLayouts) EXPECT_EQ(LayoutFromName(LayoutName(layout)), layout);
  for (SimDatum datum : {SimDatum::kFree, SimDatum::kFixedControl, SimDatum::kWeightedControl,
                         SimDatum::kFixedCameras}) {
    EXPECT_EQ(DatumFromName(DatumName(datum)), datum);
  }
  EXPECT_FALSE(LayoutFromName("spiral").has_value());
  EXPECT_FALSE(DatumFromName("fixed").has_value());
  const nlohmann::json j = SimOptionsToJson(SimOptions{});
  EXPECT_EQ(j.at("layout"), "convergent");
  EXPECT_EQ(j.at("datum"), "free");
  EXPECT_EQ(j.at("model"), "opencv");
}

}  // namespace
}  // namespace sepadj
