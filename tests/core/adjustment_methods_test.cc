// The three methods (separate, accelerated, bundle) on generated networks:
// same phi, same residuals, same shape; the paper's experiment; honest
// precision.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <limits>
#include <ostream>
#include <string>
#include <vector>

#include "core/adjust/adjustment.h"
#include "core/adjust/bundle_adjustment.h"
#include "core/adjust/separate_adjustment.h"
#include "core/geometry/helmert.h"
#include "core/sim/network_sim.h"

namespace sepadj {
namespace {

struct Case {
  std::string name;
  SimOptions options;
  // The plain alternation reaches the minimum within its iteration budget
  // (not so with self-calibrated intrinsics groups, see Cases()).
  bool plain_reaches_minimum = true;
};
void PrintTo(const Case& c, std::ostream* os) { *os << c.name; }

SimOptions Base(int cameras, int points, SimLayout layout, CameraModel model, SimDatum datum,
                uint64_t seed) {
  SimOptions o;
  o.cameras = cameras;
  o.points = points;
  o.layout = layout;
  o.model = model;
  o.datum = datum;
  o.seed = seed;
  ApplyStartPreset("cold", &o);
  return o;
}

std::vector<Case> Cases() {
  using L = SimLayout;
  using M = CameraModel;
  using D = SimDatum;
  std::vector<Case> cases;
  cases.push_back(
      {"2cam_opencv_fixedcams", Base(2, 60, L::kConvergent, M::kOpenCv, D::kFixedCameras, 11)});
  cases.push_back(
      {"3cam_photo_free", Base(3, 80, L::kConvergent, M::kPhotogrammetric, D::kFree, 12)});
  cases.push_back(
      {"4cam_opencv_fixedcontrol", Base(4, 100, L::kConvergent, M::kOpenCv, D::kFixedControl, 13)});
  cases.push_back({"4cam_photo_weightedcontrol",
                   Base(4, 100, L::kConvergent, M::kPhotogrammetric, D::kWeightedControl, 14)});
  {
    SimOptions o = Base(8, 150, L::kRing, M::kOpenCv, D::kWeightedControl, 15);
    o.visibility = 0.5;
    cases.push_back({"8cam_ring_partial_weighted", o});
  }
  {
    SimOptions o = Base(16, 200, L::kOverhead, M::kPhotogrammetric, D::kFixedCameras, 16);
    o.fixed_cameras = 2;
    o.visibility = 0.4;
    cases.push_back({"16cam_overhead_partial_fixedcams", o});
  }
  {
    SimOptions o = Base(6, 120, L::kRing, M::kOpenCv, D::kFree, 17);
    o.visibility = 0.6;
    cases.push_back({"6cam_ring_partial_free", o});
  }
  {
    SimOptions o = Base(5, 150, L::kConvergent, M::kOpenCv, D::kFixedControl, 18);
    o.adjust_intrinsics = {"fx", "fy", "cx", "cy", "k1", "k2"};
    cases.push_back({"5cam_opencv_selfcal", o});
  }
  {
    // The first resection takes cx 1024 -> 562 px from points 20 mm off:
    // the plain alternation diverges; the accelerated method undoes such a
    // sweep and takes it again with the interior unknowns held (it
    // diverged too before that).
    SimOptions o = Base(4, 100, L::kConvergent, M::kOpenCv, D::kWeightedControl, 1);
    o.adjust_intrinsics = {"fx", "fy", "cx", "cy", "k1", "k2"};
    cases.push_back({"4cam_opencv_weighted_selfcal", o, false});
  }
  // Intrinsics groups with self-calibration: the plain method's third block
  // (shared intrinsics with poses held) crawls where principal distance and
  // point are coupled with the poses; the accelerated method's joint group
  // step (AdjustmentOptions::joint_group_step) does not.
  {
    SimOptions o = Base(6, 150, L::kConvergent, M::kPhotogrammetric, D::kFixedControl, 19);
    o.shared_intrinsics = true;
    o.adjust_intrinsics = {"c_mm", "xp_mm", "yp_mm", "k1", "k2"};
    cases.push_back({"6cam_photo_group_selfcal", o, false});
  }
  {
    SimOptions o = Base(4, 120, L::kRing, M::kOpenCv, D::kWeightedControl, 20);
    o.shared_intrinsics = true;
    o.adjust_intrinsics = {"fx", "fy", "cx", "cy", "k1"};
    cases.push_back({"4cam_opencv_group_selfcal", o, false});
  }
  // Weakly linked camera groups (SimOptions::camera_groups): the groups see
  // their own regions, a few link points tie them. The plain alternation
  // crawls there (the groups' relative similarity is its slowest mode: not
  // within 5000 sweeps in convergence_benchmark), so it is skipped.
  {
    SimOptions o = Base(8, 200, L::kRing, M::kOpenCv, D::kFree, 21);
    o.camera_groups = 2;
    o.group_link_points = 3;
    cases.push_back({"8cam_2groups_link3_free", o, false});
  }
  {
    SimOptions o = Base(8, 200, L::kRing, M::kOpenCv, D::kFixedControl, 22);
    o.camera_groups = 2;
    o.group_link_points = 5;
    o.control_group = 0;
    cases.push_back({"8cam_2groups_link5_control_in_one", o, false});
  }
  {
    SimOptions o = Base(12, 300, L::kRing, M::kPhotogrammetric, D::kWeightedControl, 23);
    o.camera_groups = 3;
    o.group_link_points = 4;
    o.control_group = 2;
    cases.push_back({"12cam_3groups_weighted_in_one", o, false});
  }
  {
    SimOptions o = Base(16, 400, L::kRing, M::kOpenCv, D::kFixedCameras, 24);
    o.camera_groups = 4;
    o.group_link_points = 3;
    cases.push_back({"16cam_4groups_fixedcams", o, false});
  }
  return cases;
}

struct Solved {
  Network network;
  Solution solution;
};

Solved SolveWith(const Network& start, Method method) {
  Solved s{start, {}};
  AdjustmentOptions options;
  options.method = method;
  options.max_iterations = method == Method::kSeparate ? 20000 : 1000;
  options.phi_tolerance = 0;  // until phi stops decreasing: the exact minimum
  auto result = Adjust(&s.network, options);
  EXPECT_TRUE(result.ok()) << (result.ok() ? "" : result.error().message);
  if (result.ok()) s.solution = std::move(result).value();
  return s;
}

class MethodsAgree : public ::testing::TestWithParam<Case> {};

TEST_P(MethodsAgree, SamePhiResidualsAndShape) {
  const Case& c = GetParam();
  auto sim = SimulateNetwork(c.options);
  ASSERT_TRUE(sim.ok()) << sim.error().message;
  const Solved bundle = SolveWith(sim->network, Method::kBundle);
  ASSERT_TRUE(bundle.solution.summary.converged);
  for (Method method : {Method::kSeparate, Method::kAccelerated}) {
    if (method == Method::kSeparate && !c.plain_reaches_minimum) continue;
    SCOPED_TRACE(std::string(MethodName(method)));
    const Solved s = SolveWith(sim->network, method);
    const Summary& a = s.solution.summary;
    const Summary& b = bundle.solution.summary;
    std::printf("%-34s %-11s iterations %5d phi %.12g (bundle %d: %.12g)\n", c.name.c_str(),
                std::string(MethodName(method)).c_str(), a.iterations, a.phi, b.iterations, b.phi);
    EXPECT_LE(std::abs(a.phi - b.phi) / b.phi, 1e-9);
    EXPECT_EQ(a.redundancy, b.redundancy);
    double worst_residual = 0;
    for (size_t o = 0; o < s.network.observations.size(); ++o) {
      worst_residual = std::max(worst_residual, (s.solution.observations[o].residual_px -
                                                 bundle.solution.observations[o].residual_px)
                                                    .cwiseAbs()
                                                    .maxCoeff());
    }
    EXPECT_LT(worst_residual, 1e-5) << "px";
    // Shape: fit this solution's points onto the bundle's (a free network's
    // datum may differ), then compare in units of the bundle's std dev.
    std::vector<Eigen::Vector3d> from, to;
    for (size_t i = 0; i < s.network.points.size(); ++i) {
      from.push_back(s.network.points[i].xyz);
      to.push_back(bundle.network.points[i].xyz);
    }
    auto fit = FitHelmert(from, to);
    ASSERT_TRUE(fit.ok());
    double worst_sigma = 0;
    for (size_t i = 0; i < from.size(); ++i) {
      const Eigen::Vector3d d = (*fit) * from[i] - to[i];
      const Eigen::Matrix3d& cov = bundle.solution.points[i].covariance;
      for (int axis = 0; axis < 3; ++axis) {
        if (!(cov(axis, axis) > 0)) continue;
        worst_sigma = std::max(worst_sigma, std::abs(d[axis]) / std::sqrt(cov(axis, axis)));
      }
    }
    std::printf("%-34s %-11s worst residual difference %.2e px, shape %.2e sigma\n", c.name.c_str(),
                std::string(MethodName(method)).c_str(), worst_residual, worst_sigma);
    // What phi can resolve: a point error d_i (with the datum fitted out)
    // raises phi by at least (d_i / sigma_i)^2 sigma0^2 (Cauchy-Schwarz on
    // dx^T N dx), so phi known to round-off (n terms, each to eps) knows the
    // shape only to sqrt(excess + n eps phi) / sigma0, ~1e-5 sigma here:
    // "to the minimum" (tolerance 0) therefore also needs the corrections
    // at round-off (separate, accelerated) and the bundle's last step taken
    // (AdjustmentOptions::phi_tolerance). Before that, which build stopped
    // where was chance: 12cam_3groups_weighted_in_one at 1.02e-6 sigma
    // (GCC, -march=native), 4cam_opencv_weighted_selfcal at 3.1e-6 (Clang).
    const double excess = std::abs(a.phi - b.phi);
    const double round_off = static_cast<double>(s.network.observations.size()) * 2 *
                             std::numeric_limits<double>::epsilon() * b.phi;
    const double resolution = 2 * std::sqrt(excess + round_off) / b.sigma0;
    EXPECT_LT(worst_sigma, 1e-6) << "phi resolves shape to " << resolution << " sigma";
  }
}

INSTANTIATE_TEST_SUITE_P(Networks, MethodsAgree, ::testing::ValuesIn(Cases()),
                         [](const auto& info) { return info.param.name; });

// Weakly linked camera groups: Prepare finds them (and none in the networks
// above without them), and one similarity correction per group reaches
// 1e-6 of the bundle's phi in fewer sweeps than the one global correction
// (AdjustmentOptions::similarity_per_camera_group), both ending at it.
TEST(SeparateAdjusterCameraGroups, FoundAndFasterThanOneSimilarity) {
  for (const Case& c : Cases()) {
    SeparateAdjuster adjuster;
    Network net = SimulateNetwork(c.options).value().network;
    ASSERT_TRUE(adjuster.Prepare(net).ok());
    EXPECT_EQ(adjuster.camera_link_groups(), c.options.camera_groups) << c.name;
  }
  for (SimDatum datum : {SimDatum::kFree, SimDatum::kFixedControl}) {
    SimOptions o;
    o.cameras = 8;
    o.points = 400;
    o.layout = SimLayout::kRing;
    o.datum = datum;
    o.camera_groups = 2;
    o.group_link_points = 5;
    o.control_group = 0;
    ApplyStartPreset("warm", &o);
    auto sim = SimulateNetwork(o);
    ASSERT_TRUE(sim.ok());
    const double phi_opt = SolveWith(sim->network, Method::kBundle).solution.summary.phi;
    int sweeps[2] = {-1, -1};
    for (int per_group = 0; per_group < 2; ++per_group) {
      Network net = sim->network;
      AdjustmentOptions options;
      options.method = Method::kAccelerated;
      options.max_iterations = 1000;
      options.phi_tolerance = 0;
      options.similarity_per_camera_group = per_group == 1;
      auto solution = Adjust(&net, options);
      ASSERT_TRUE(solution.ok());
      // The one global similarity still crawls at the cap (gap ~4e-8 after
      // 1000 sweeps here): only the per-group correction must end at it.
      if (per_group == 1) {
        EXPECT_LE(std::abs(solution->summary.phi - phi_opt) / phi_opt, 1e-9);
      }
      const auto& h = solution->summary.history;
      for (size_t k = 0; k < h.size() && sweeps[per_group] < 0; ++k) {
        if ((h[k].phi - phi_opt) / phi_opt <= 1e-6) sweeps[per_group] = static_cast<int>(k) + 1;
      }
    }
    std::printf("%s: sweeps to 1e-6 per group %d, one similarity %d\n",
                std::string(DatumName(datum)).c_str(), sweeps[1], sweeps[0]);
    EXPECT_GT(sweeps[1], 0);
    EXPECT_TRUE(sweeps[0] < 0 || sweeps[1] < sweeps[0]);
  }
}

// AdjustmentOptions::resection_first_from_far_start: the accelerated method
// starts with a resection only far from the solution and only when the
// block models say the cameras are the worse start; either way it ends at
// the bundle's phi. Which block went first shows in the history: with the
// intersection first it is that of the option off, bit for bit.
struct FirstBlock {
  bool resected_first = false;
  int sweeps_to_1e6 = -1;  // first k within 1e-6 of the bundle's phi
  int sweeps_to_1e6_off = -1;
};

FirstBlock CompareFirstBlock(const SimOptions& sim_options) {
  auto sim = SimulateNetwork(sim_options);
  EXPECT_TRUE(sim.ok());
  const Solved bundle = SolveWith(sim->network, Method::kBundle);
  const double phi_opt = bundle.solution.summary.phi;
  FirstBlock result;
  std::vector<IterationRecord> histories[2];
  for (int on = 0; on < 2; ++on) {
    Network network = sim->network;
    AdjustmentOptions options;
    options.method = Method::kAccelerated;
    options.max_iterations = 200;
    options.phi_tolerance = 0;
    options.resection_first_from_far_start = on == 1;
    auto solution = Adjust(&network, options);
    EXPECT_TRUE(solution.ok());
    if (!solution.ok()) return result;
    EXPECT_LE(std::abs(solution->summary.phi - phi_opt) / phi_opt, 1e-9) << "option " << on;
    histories[on] = solution->summary.history;
    int first = -1;
    for (size_t k = 0; k < histories[on].size() && first < 0; ++k) {
      if ((histories[on][k].phi - phi_opt) / phi_opt <= 1e-6) first = static_cast<int>(k) + 1;
    }
    (on == 1 ? result.sweeps_to_1e6 : result.sweeps_to_1e6_off) = first;
  }
  result.resected_first = histories[0].empty() || histories[1].empty() ||
                          histories[0].front().phi != histories[1].front().phi;
  std::printf("first block %s, sweeps to 1e-6: %d (intersection first: %d)\n",
              result.resected_first ? "resection" : "intersection", result.sweeps_to_1e6,
              result.sweeps_to_1e6_off);
  return result;
}

// convergence_benchmark's fixed-control/8x1000/vis0.5 network (issue 2:
// 14 sweeps cold before the option, 12 with it). Not every network gains:
// 8 x 400 points, seed 21, takes 12 either way.
SimOptions PartialRing(const char* start) {
  SimOptions o;
  o.cameras = 8;
  o.points = 1000;
  o.layout = SimLayout::kRing;
  o.datum = SimDatum::kFixedControl;
  o.visibility = 0.5;
  ApplyStartPreset(start, &o);
  return o;
}

TEST(SeparateAdjusterFirstBlock, TakenWhenTheCamerasAreTheWorseStart) {
  const FirstBlock r = CompareFirstBlock(PartialRing("cold"));  // cameras 2 deg off
  EXPECT_TRUE(r.resected_first);
  EXPECT_GT(r.sweeps_to_1e6, 0);
  EXPECT_LT(r.sweeps_to_1e6, r.sweeps_to_1e6_off);
}

TEST(SeparateAdjusterFirstBlock, NotTakenWhenThePointsAreTheWorseStart) {
  SimOptions o = PartialRing("cold");
  o.start_position_error = 0;  // cameras at their true poses, points 50 mm off
  o.start_angle_error_deg = 0;
  o.start_point_error = 50;
  const FirstBlock r = CompareFirstBlock(o);
  EXPECT_FALSE(r.resected_first);
}

TEST(SeparateAdjusterFirstBlock, NotTakenNearTheSolution) {
  const FirstBlock r = CompareFirstBlock(PartialRing("warm"));
  EXPECT_FALSE(r.resected_first);
}

}  // namespace
}  // namespace sepadj
