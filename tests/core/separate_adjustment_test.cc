// Behaviour of the separate adjustment's real-time API: budgets, warm
// starts without allocation, flags for singular points, outliers.
#include "core/adjust/separate_adjustment.h"

#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <string>
#include <vector>

#include "core/adjust/adjustment.h"
#include "core/camera/camera_model.h"
#include "core/geometry/rotation.h"
#include "core/sim/network_sim.h"
#include "tests/support/allocation_counter.h"
#include "tests/support/draws.h"

namespace sepadj {
namespace {

SimulatedNetwork Make(int cameras, int points, SimDatum datum, const char* start,
                      uint64_t seed = 1) {
  SimOptions o;
  o.cameras = cameras;
  o.points = points;
  o.datum = datum;
  o.seed = seed;
  EXPECT_TRUE(ApplyStartPreset(start, &o).ok());
  auto sim = SimulateNetwork(o);
  EXPECT_TRUE(sim.ok()) << (sim.ok() ? "" : sim.error().message);
  return std::move(sim).value();
}

// The counter the allocation tests rely on sees operator new and Eigen's
// allocator (in the ASan build through the sanitizer's hook).
TEST(AllocationCounter, SeesNewAndEigenAllocations) {
  long counted = 0;
  {
    test_support::AllocationScope allocations;
    auto* v = new std::vector<double>(1000, 1.0);
    Eigen::MatrixXd m = Eigen::MatrixXd::Constant(40, 40, 2.0);
    counted = allocations.count();
    EXPECT_EQ((*v)[999] + m(39, 39), 3.0);
    delete v;
  }
  EXPECT_GE(counted, 3);
}

TEST(SeparateAdjuster, WarmSolvesAllocateNothing) {
  for (const auto& [method, carry] :
       {std::pair{Method::kSeparate, false}, std::pair{Method::kAccelerated, false},
        std::pair{Method::kAccelerated, true}}) {
    const SimulatedNetwork sim = Make(4, 100, SimDatum::kFixedControl, "warm");
    AdjustmentOptions options;
    options.method = method;
    options.anderson_carry_history = carry;
    SeparateAdjuster adjuster(options);
    Network net = sim.network;
    ASSERT_TRUE(adjuster.Prepare(net).ok());
    adjuster.Solve(&net);  // first solve may settle lazily sized state
    for (int frame = 0; frame < 5; ++frame) {
      // The next "frame": the targets moved a little; same structure.
      for (size_t o = 0; o < net.observations.size(); ++o) {
        net.observations[o].uv =
            sim.network.observations[o].uv + Eigen::Vector2d(0.01 * frame, -0.02 * frame);
      }
      test_support::AllocationScope allocations;
      const Solution& s = adjuster.Solve(&net);
      EXPECT_EQ(allocations.count(), 0)
          << MethodName(method) << " carry " << carry << " frame " << frame;
      EXPECT_TRUE(s.summary.converged);
    }
  }
}

// The similarity correction per weakly linked camera group, with and
// without control (its step halving included) allocates nothing either.
TEST(SeparateAdjuster, WarmSolvesWithCameraGroupsAllocateNothing) {
  for (SimDatum datum : {SimDatum::kFree, SimDatum::kWeightedControl}) {
    SimOptions o;
    o.cameras = 8;
    o.points = 200;
    o.layout = SimLayout::kRing;
    o.datum = datum;
    o.camera_groups = 2;
    o.group_link_points = 4;
    o.control_group = 0;
    ApplyStartPreset("warm", &o);
    const SimulatedNetwork sim = SimulateNetwork(o).value();
    AdjustmentOptions options;
    options.method = Method::kAccelerated;
    options.similarity_holds_control = false;  // the control priors enter too
    SeparateAdjuster adjuster(options);
    Network net = sim.network;
    ASSERT_TRUE(adjuster.Prepare(net).ok());
    ASSERT_EQ(adjuster.camera_link_groups(), 2);
    adjuster.Solve(&net);
    for (int frame = 0; frame < 5; ++frame) {
      for (size_t k = 0; k < net.observations.size(); ++k) {
        net.observations[k].uv =
            sim.network.observations[k].uv + Eigen::Vector2d(0.01 * frame, -0.02 * frame);
      }
      test_support::AllocationScope allocations;
      const Solution& s = adjuster.Solve(&net);
      EXPECT_EQ(allocations.count(), 0) << DatumName(datum) << " frame " << frame;
      EXPECT_TRUE(s.summary.converged);
    }
  }
}

TEST(SeparateAdjuster, IterationBudgetEndsUnconverged) {
  const SimulatedNetwork sim = Make(4, 100, SimDatum::kFixedControl, "cold");
  Network net = sim.network;
  AdjustmentOptions options;
  options.method = Method::kSeparate;
  options.max_iterations = 3;
  Solution s;
  ASSERT_TRUE(SeparateAdjust(&net, options, &s).ok());
  EXPECT_EQ(s.summary.iterations, 3);
  EXPECT_FALSE(s.summary.converged);
  EXPECT_EQ(s.summary.termination, Termination::kIterationBudget);
  ASSERT_EQ(s.summary.history.size(), 3u);
  EXPECT_LT(s.summary.history[2].phi, s.summary.initial_phi);
}

TEST(SeparateAdjuster, TimeBudgetEndsBeforeConvergence) {
  // A cold 8 x 1000 network needs far more than 200 us.
  const SimulatedNetwork sim = Make(8, 1000, SimDatum::kFixedControl, "cold");
  Network net = sim.network;
  AdjustmentOptions options;
  options.method = Method::kSeparate;
  options.max_iterations = 100000;
  options.time_budget_us = 200;
  Solution s;
  ASSERT_TRUE(SeparateAdjust(&net, options, &s).ok());
  EXPECT_EQ(s.summary.termination, Termination::kTimeBudget);
  EXPECT_FALSE(s.summary.converged);
  EXPECT_LT(s.summary.iterations, 100000);
  for (const Point& p : net.points) EXPECT_TRUE(p.xyz.allFinite());
}

TEST(SeparateAdjuster, DefaultToleranceReachesTheMinimum) {
  // The phi test (not a correction threshold) stops close to the minimum.
  for (SimDatum datum : {SimDatum::kFree, SimDatum::kFixedControl, SimDatum::kWeightedControl,
                         SimDatum::kFixedCameras}) {
    const SimulatedNetwork sim = Make(6, 150, datum, "cold", 3);
    Network reference = sim.network, net = sim.network;
    AdjustmentOptions options;
    options.method = Method::kBundle;
    options.phi_tolerance = 0;
    auto best = Adjust(&reference, options);
    ASSERT_TRUE(best.ok());
    options = AdjustmentOptions{};  // accelerated, default tolerance
    auto s = Adjust(&net, options);
    ASSERT_TRUE(s.ok());
    EXPECT_TRUE(s->summary.converged) << DatumName(datum);
    EXPECT_LE((s->summary.phi - best->summary.phi) / best->summary.phi, 1e-8) << DatumName(datum);
  }
}

TEST(SeparateAdjuster, PointWithParallelRaysIsFlaggedNotSolved) {
  SimulatedNetwork sim = Make(4, 60, SimDatum::kFixedControl, "warm");
  Network net = sim.network;
  // Point 0 is seen only by camera 0, twice: camera 1's observation of it is
  // replaced by a second camera-0 observation. One viewpoint, no depth.
  int kept = 0;
  std::vector<Observation> observations;
  for (const Observation& o : net.observations) {
    if (o.point != 0) {
      observations.push_back(o);
    } else if (o.camera == 0) {
      observations.push_back(o);
      observations.push_back(o);
      kept += 2;
    }
  }
  ASSERT_EQ(kept, 2);
  net.observations = observations;
  Solution s;
  ASSERT_TRUE(SeparateAdjust(&net, AdjustmentOptions{}, &s).ok());
  EXPECT_TRUE(s.points[0].flagged);
  EXPECT_EQ(s.summary.points_flagged, 1);
  EXPECT_EQ(s.points[0].rays, 2);
  EXPECT_TRUE(s.points[0].covariance.isZero());
  for (const Point& p : net.points) EXPECT_TRUE(p.xyz.allFinite());
}

TEST(SeparateAdjuster, GrossErrorsAreFlaggedAndDropped) {
  SimOptions o;
  o.cameras = 6;
  o.points = 200;
  o.datum = SimDatum::kFixedControl;
  o.gross_error_fraction = 0.01;
  o.gross_error_px = 2.0;  // 40 sigma
  o.seed = 9;
  ASSERT_TRUE(ApplyStartPreset("warm", &o).ok());
  auto sim = SimulateNetwork(o);
  ASSERT_TRUE(sim.ok());
  Network net = sim->network;
  AdjustmentOptions options;
  options.drop_outliers = true;
  Solution s;
  ASSERT_TRUE(SeparateAdjust(&net, options, &s).ok());
  int caught = 0, false_alarms = 0, gross = 0;
  for (size_t i = 0; i < net.observations.size(); ++i) {
    gross += sim->gross_error[i] ? 1 : 0;
    if (s.observations[i].outlier || !s.observations[i].used) {
      (sim->gross_error[i] ? caught : false_alarms)++;
    }
  }
  EXPECT_EQ(caught, gross);
  EXPECT_LE(false_alarms, 2);
  // The summary counts every flagged observation, dropped in any round.
  EXPECT_EQ(s.summary.outliers, caught + false_alarms);
  EXPECT_NEAR(s.summary.sigma0, 1.0, 0.1) << "after dropping the gross errors";
}

// The network without the observations where keep[o] is false, and
// without the points and cameras left with none (indices remapped).
struct Reduced {
  Network network;
  std::vector<int> point_of;   // reduced point index -> original
  std::vector<int> camera_of;  // reduced camera index -> original
};

Reduced Reduce(const Network& net, const std::vector<uint8_t>& keep) {
  std::vector<int> rays(net.points.size(), 0), seen(net.cameras.size(), 0);
  for (size_t o = 0; o < net.observations.size(); ++o) {
    if (!keep[o]) continue;
    ++rays[net.observations[o].point];
    ++seen[net.observations[o].camera];
  }
  Reduced r;
  r.network.meta = net.meta;
  std::vector<int> new_point(net.points.size(), -1), new_camera(net.cameras.size(), -1);
  for (size_t i = 0; i < net.points.size(); ++i) {
    if (rays[i] == 0) continue;
    new_point[i] = static_cast<int>(r.network.points.size());
    r.network.points.push_back(net.points[i]);
    r.point_of.push_back(static_cast<int>(i));
  }
  for (size_t j = 0; j < net.cameras.size(); ++j) {
    if (seen[j] == 0) continue;
    new_camera[j] = static_cast<int>(r.network.cameras.size());
    r.network.cameras.push_back(net.cameras[j]);
    r.camera_of.push_back(static_cast<int>(j));
  }
  for (size_t o = 0; o < net.observations.size(); ++o) {
    if (!keep[o]) continue;
    Observation ob = net.observations[o];
    ob.point = new_point[ob.point];
    ob.camera = new_camera[ob.camera];
    r.network.observations.push_back(ob);
  }
  return r;
}

TEST(SeparateAdjuster, ActiveObservationsSolveAsTheReducedNetwork) {
  // A live network holds every camera-target pair; a frame set sees some.
  // Solving with an activity mask must give what preparing the network
  // without the inactive observations (and without the points and cameras
  // they leave unobserved) gives, to rounding.
  for (SimDatum datum : {SimDatum::kFixedControl, SimDatum::kWeightedControl, SimDatum::kFree}) {
    for (Method method : {Method::kSeparate, Method::kAccelerated}) {
      SCOPED_TRACE(std::string(MethodName(method)) + " datum " +
                   std::to_string(static_cast<int>(datum)));
      const SimulatedNetwork sim = Make(5, 80, datum, "warm", 21);
      const Network& net = sim.network;
      std::vector<uint8_t> active(net.observations.size(), 1);
      std::mt19937_64 rng(5);
      std::bernoulli_distribution drop(0.15);
      for (size_t o = 0; o < active.size(); ++o) active[o] = drop(rng) ? 0 : 1;
      // Camera 4 is missing from this frame set, and so are all rays of
      // two non-control points.
      std::vector<int> hidden;
      for (size_t i = 0; i < net.points.size() && hidden.size() < 2; ++i) {
        if (!net.points[i].is_control) hidden.push_back(static_cast<int>(i));
      }
      for (size_t o = 0; o < active.size(); ++o) {
        const Observation& ob = net.observations[o];
        if (ob.camera == 4 || ob.point == hidden[0] || ob.point == hidden[1]) active[o] = 0;
      }
      AdjustmentOptions options;
      options.method = method;
      options.max_iterations = 500;
      options.phi_tolerance = 1e-12;
      const Reduced reduced = Reduce(net, active);
      ASSERT_EQ(reduced.network.cameras.size(), 4u);
      Network small = reduced.network;
      SeparateAdjuster reference(options);
      ASSERT_TRUE(reference.Prepare(small).ok());
      const Solution& want = reference.Solve(&small);

      Network live = net;
      SeparateAdjuster adjuster(options);
      ASSERT_TRUE(adjuster.Prepare(live).ok());
      const Solution& got = adjuster.Solve(&live, active);
      EXPECT_EQ(got.summary.redundancy, want.summary.redundancy);
      EXPECT_NEAR(got.summary.phi, want.summary.phi, 1e-8 * want.summary.phi);
      EXPECT_NEAR(got.summary.sigma0, want.summary.sigma0, 1e-8 * want.summary.sigma0);
      EXPECT_EQ(got.summary.converged, want.summary.converged);
      for (size_t k = 0; k < reduced.point_of.size(); ++k) {
        const int i = reduced.point_of[k];
        EXPECT_LT((live.points[i].xyz - small.points[k].xyz).norm(), 1e-6) << "point " << i;
        EXPECT_EQ(got.points[i].rays, want.points[k].rays) << "point " << i;
        EXPECT_EQ(got.points[i].flagged, want.points[k].flagged) << "point " << i;
      }
      for (size_t k = 0; k < reduced.camera_of.size(); ++k) {
        const int j = reduced.camera_of[k];
        EXPECT_LT((live.cameras[j].cam_from_world.translation -
                   small.cameras[k].cam_from_world.translation)
                      .norm(),
                  1e-6)
            << "camera " << j;
      }
      // What no active observation sees is flagged and not solved: the
      // plain method leaves it where it was; the accelerated one carries it
      // along with the whole network's similarity correction and Anderson
      // combination, which stay small near the solution.
      const double carried = method == Method::kSeparate ? 0.0 : 0.5;
      for (int i : hidden) {
        EXPECT_EQ(got.points[i].rays, 0);
        EXPECT_TRUE(got.points[i].flagged);
        EXPECT_LE((live.points[i].xyz - net.points[i].xyz).norm(), carried) << i;
      }
      EXPECT_TRUE(got.cameras[4].flagged);
      EXPECT_LE(
          (live.cameras[4].cam_from_world.translation - net.cameras[4].cam_from_world.translation)
              .norm(),
          carried);
      for (size_t o = 0; o < active.size(); ++o) {
        if (!active[o]) {
          EXPECT_FALSE(got.observations[o].used) << o;
        }
      }
    }
  }
}

TEST(SeparateAdjuster, SigmaPxIsAValueBetweenSolves) {
  // Centroiding gives each frame's observations their own sigma_px: a
  // solve after changing them equals a fresh Prepare with the new ones.
  const SimulatedNetwork sim = Make(4, 60, SimDatum::kFixedControl, "warm", 22);
  Network a = sim.network;
  AdjustmentOptions options;
  options.phi_tolerance = 1e-12;
  options.max_iterations = 200;
  SeparateAdjuster live(options);
  ASSERT_TRUE(live.Prepare(a).ok());
  const double phi_before = live.Solve(&a).summary.phi;
  a = sim.network;
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> sigma(0.02, 0.2);
  for (Observation& o : a.observations) o.sigma_px = Eigen::Vector2d(sigma(rng), sigma(rng));
  Network b = a;
  const Solution& got = live.Solve(&a);
  SeparateAdjuster fresh(options);
  ASSERT_TRUE(fresh.Prepare(b).ok());
  const Solution& want = fresh.Solve(&b);
  EXPECT_NEAR(got.summary.phi, want.summary.phi, 1e-9 * want.summary.phi);
  // The new weights changed phi: the check above is not of equal weights.
  EXPECT_GT(std::abs(got.summary.phi - phi_before), 0.1 * phi_before);
  for (size_t i = 0; i < a.points.size(); ++i) {
    EXPECT_LT((a.points[i].xyz - b.points[i].xyz).norm(), 1e-9) << i;
  }
}

// The next frame of a cell: the true targets (not the control) moved by
// up to 0.05 mm, re-imaged with fresh noise of sigma_px, started from
// `previous` (the last frame's solution).
Network NextFrame(const SimulatedNetwork& sim, const Network& previous, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  Network moved = sim.truth;
  for (Point& p : moved.points) {
    if (!p.is_control) p.xyz += 0.05 * test::Draws<3>([&] { return normal(rng); });
  }
  Network frame = previous;
  for (Observation& o : frame.observations) {
    const Camera& c = moved.cameras[o.camera];
    const auto uv = Project(c.intrinsics, c.cam_from_world * moved.points[o.point].xyz);
    EXPECT_TRUE(uv.has_value());
    if (uv) o.uv = *uv + o.sigma_px.cwiseProduct(test::Draws<2>([&] { return normal(rng); }));
  }
  return frame;
}

double BundleOptimum(Network network) {
  AdjustmentOptions o;
  o.method = Method::kBundle;
  o.max_iterations = 100;
  o.phi_tolerance = 1e-14;
  o.compute_covariance = false;
  auto solution = Adjust(&network, o);
  EXPECT_TRUE(solution.ok());
  return solution.ok() ? solution->summary.phi : 0.0;
}

// First sweep within 1e-6 of phi_opt (0: none).
int SweepsToGap(const Summary& summary, double phi_opt) {
  for (const IterationRecord& h : summary.history) {
    if ((h.phi - phi_opt) / phi_opt <= 1e-6) return h.iteration;
  }
  return 0;
}

// Frame after frame through one adjuster, the Anderson history carried
// from each solve into the next reaches the bundle adjustment's minimum of
// every frame, in fewer sweeps than a fresh history (bench/README.md,
// BM_WarmSequence: 4x100, 6 -> 4 sweeps a frame to 1e-6).
TEST(SeparateAdjuster, CarriedHistoryReachesEachFramesMinimumInFewerSweeps) {
  for (SimDatum datum : {SimDatum::kFree, SimDatum::kFixedControl, SimDatum::kWeightedControl}) {
    const SimulatedNetwork sim = Make(4, 100, datum, "cold");
    int total[2] = {0, 0};
    for (bool carry : {false, true}) {
      AdjustmentOptions options;
      options.phi_tolerance = 1e-12;
      options.max_iterations = 100;
      options.compute_covariance = false;
      options.anderson_carry_history = carry;
      SeparateAdjuster adjuster(options);
      Network net = sim.network;
      ASSERT_TRUE(adjuster.Prepare(net).ok());
      adjuster.Solve(&net);  // frame A, cold
      for (int f = 0; f < 8; ++f) {
        net = NextFrame(sim, net, 100 + f);
        const double phi_opt = BundleOptimum(net);
        const Solution& s = adjuster.Solve(&net);
        ASSERT_TRUE(s.summary.converged) << DatumName(datum) << " carry " << carry << " " << f;
        EXPECT_NEAR(s.summary.phi, phi_opt, 1e-9 * phi_opt) << DatumName(datum) << " " << f;
        const int k = SweepsToGap(s.summary, phi_opt);
        EXPECT_GT(k, 0) << DatumName(datum) << " carry " << carry << " frame " << f;
        total[carry ? 1 : 0] += k;
      }
    }
    std::printf("%s: sweeps to 1e-6 over 8 frames: %d fresh, %d carried\n",
                std::string(DatumName(datum)).c_str(), total[0], total[1]);
    EXPECT_LT(total[1], total[0]) << DatumName(datum);
  }
}

// The same phi after every sweep, to the bit.
bool SameIterates(const std::vector<IterationRecord>& a, const std::vector<IterationRecord>& b) {
  if (a.size() != b.size()) return false;
  for (size_t k = 0; k < a.size(); ++k) {
    if (a[k].phi != b[k].phi) return false;
  }
  return true;
}

// Where the last solve's history does not describe this one, the solve
// starts with an empty history: exactly the solve of an adjuster that
// never carries. Not carried across an active set changed by a camera
// taken out, nor onto a camera turned by 0.06 rad (re-oriented), nor in a
// network of weakly linked camera groups; carried otherwise (the control
// case: the iterates differ).
TEST(SeparateAdjuster, HistoryIsNotCarriedWhereItNoLongerApplies) {
  const SimulatedNetwork sim = Make(4, 100, SimDatum::kFixedControl, "cold");
  const size_t n = sim.network.observations.size();
  enum Change { kNone, kCameraOut, kCameraTurned };
  for (Change change : {kNone, kCameraOut, kCameraTurned}) {
    std::vector<IterationRecord> history[2];
    for (bool carry : {false, true}) {
      AdjustmentOptions options;
      options.compute_covariance = false;
      options.anderson_carry_history = carry;
      // The turned camera makes a far start: its own reset of the history
      // (the resection first) would hide the rule under test.
      options.resection_first_from_far_start = false;
      SeparateAdjuster adjuster(options);
      Network net = sim.network;
      ASSERT_TRUE(adjuster.Prepare(net).ok());
      adjuster.Solve(&net);  // cold: the cameras turn by degrees
      net = NextFrame(sim, net, 6);
      adjuster.Solve(&net);  // warm, not carried (turned): the history's reference here
      net = NextFrame(sim, net, 7);
      std::vector<uint8_t> active(n, 1);
      if (change == kCameraOut) {
        for (size_t o = 0; o < n; ++o) active[o] = net.observations[o].camera == 3 ? 0 : 1;
      }
      if (change == kCameraTurned) {
        Camera& c = net.cameras[3];
        ASSERT_FALSE(c.fixed);
        c.cam_from_world.rotation =
            RotationFromVector(Eigen::Vector3d(0.0, 0.06, 0.0)) * c.cam_from_world.rotation;
      }
      history[carry ? 1 : 0] = adjuster.Solve(&net, active).summary.history;
    }
    ASSERT_FALSE(history[0].empty());
    EXPECT_EQ(SameIterates(history[0], history[1]), change != kNone) << "change " << change;
  }
  SimOptions o;
  o.cameras = 8;
  o.points = 200;
  o.layout = SimLayout::kRing;
  o.datum = SimDatum::kFixedControl;
  o.camera_groups = 2;
  o.group_link_points = 4;
  ASSERT_TRUE(ApplyStartPreset("cold", &o).ok());
  const SimulatedNetwork groups = SimulateNetwork(o).value();
  std::vector<IterationRecord> history[2];
  for (bool carry : {false, true}) {
    AdjustmentOptions options;
    options.compute_covariance = false;
    options.anderson_carry_history = carry;
    SeparateAdjuster adjuster(options);
    Network net = groups.network;
    ASSERT_TRUE(adjuster.Prepare(net).ok());
    ASSERT_EQ(adjuster.camera_link_groups(), 2);
    for (int f = 0; f < 3; ++f) {
      adjuster.Solve(&net);
      net = NextFrame(groups, net, 20 + f);
    }
    history[carry ? 1 : 0] = adjuster.Solve(&net).summary.history;
  }
  EXPECT_TRUE(SameIterates(history[0], history[1]));
}

// Weakly linked camera groups: the groups' similarities and the link
// points' own corrections are solved together in every sweep (the link
// points eliminated from the groups' system). Sweeps of the accelerated
// method to within 1e-6 of the bundle adjustment's optimum, against the
// goals (<= 12 cold, <= 8 warm): here 10, 6 and 7. With the link points
// moved rigidly with the group of most of their rays (before), they took
// 20, 11 and 12.
TEST(SeparateAdjuster, WeaklyLinkedGroupsReachTheOptimumInFewSweeps) {
  struct Case {
    int cameras, points, groups, link;
    SimDatum datum;
    int control_group;
    const char* start;
    int max_sweeps;
  };
  for (const Case& c : {Case{8, 400, 2, 5, SimDatum::kFree, -1, "cold", 12},
                        Case{8, 400, 2, 5, SimDatum::kFixedControl, 0, "warm", 8},
                        Case{16, 1000, 4, 3, SimDatum::kFixedControl, -1, "warm", 8}}) {
    SimOptions o;
    o.cameras = c.cameras;
    o.points = c.points;
    o.layout = SimLayout::kRing;
    o.datum = c.datum;
    o.camera_groups = c.groups;
    o.group_link_points = c.link;
    o.control_group = c.control_group;
    ASSERT_TRUE(ApplyStartPreset(c.start, &o).ok());
    const SimulatedNetwork sim = SimulateNetwork(o).value();
    const std::string name = std::to_string(c.cameras) + "x" + std::to_string(c.points) + " g" +
                             std::to_string(c.groups) + "link" + std::to_string(c.link) + " " +
                             c.start;
    Network reference = sim.network;
    AdjustmentOptions bundle;
    bundle.method = Method::kBundle;
    bundle.max_iterations = 100;
    bundle.phi_tolerance = 1e-14;
    bundle.compute_covariance = false;
    const auto optimum = Adjust(&reference, bundle);
    ASSERT_TRUE(optimum.ok()) << name;
    const double phi_opt = optimum->summary.phi;

    AdjustmentOptions options;
    options.method = Method::kAccelerated;
    options.max_iterations = 60;
    options.phi_tolerance = 0;
    options.compute_covariance = false;
    SeparateAdjuster adjuster(options);
    Network net = sim.network;
    ASSERT_TRUE(adjuster.Prepare(net).ok()) << name;
    ASSERT_EQ(adjuster.camera_link_groups(), c.groups) << name;
    const Summary& summary = adjuster.Solve(&net).summary;
    int sweeps = -1;
    for (size_t k = 0; k < summary.history.size() && sweeps < 0; ++k) {
      if ((summary.history[k].phi - phi_opt) / phi_opt <= 1e-6) sweeps = static_cast<int>(k) + 1;
    }
    std::printf("%s: %d sweeps to 1e-6 of the optimum (goal <= %d)\n", name.c_str(), sweeps,
                c.max_sweeps);
    EXPECT_GT(sweeps, 0) << name;
    EXPECT_LE(sweeps, c.max_sweeps) << name;
    // The same minimum as the bundle adjustment.
    EXPECT_LE(std::abs(summary.phi - phi_opt), 1e-9 * phi_opt) << name;
  }
}

}  // namespace
}  // namespace sepadj
