// Behaviour of the separate adjustment's real-time API: budgets, warm
// starts without allocation, flags for singular points, outliers.
#include "core/adjust/separate_adjustment.h"

#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <vector>

#include "core/adjust/adjustment.h"
#include "core/sim/network_sim.h"
#include "tests/support/allocation_counter.h"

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
  for (Method method : {Method::kSeparate, Method::kAccelerated}) {
    const SimulatedNetwork sim = Make(4, 100, SimDatum::kFixedControl, "warm");
    AdjustmentOptions options;
    options.method = method;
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
      EXPECT_EQ(allocations.count(), 0) << MethodName(method) << " frame " << frame;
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

}  // namespace
}  // namespace sepadj
