// The network-file bridge: frames are solved warm-started, their targets
// agree with the simulation's truth within the reported precision, flags
// say what is and is not a measurement, and a frame allocates nothing.
#include "daemon/service/network_frame_pipeline.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>

#include "core/network/network_io.h"
#include "core/sim/network_sim.h"
#include "tests/support/allocation_counter.h"

namespace sepadj::service {
namespace {
namespace fs = std::filesystem;

class NetworkFramePipelineTest : public ::testing::Test {
 protected:
  void SetUp() override {
    path_ = fs::temp_directory_path() / ("sepadj-bridge-" + std::to_string(::getpid()) + ".json");
    SimOptions sim;
    sim.cameras = 4;
    sim.points = 80;
    sim.datum = SimDatum::kFixedControl;
    sim.start_point_error = 5;
    sim.start_position_error = 5;
    sim.start_angle_error_deg = 0.2;
    sim.seed = 7;
    Result<SimulatedNetwork> simulated = SimulateNetwork(sim);
    ASSERT_TRUE(simulated.ok()) << simulated.error().message;
    truth_ = simulated->truth;
    ASSERT_TRUE(WriteNetworkFile(path_.string(), simulated->network).ok());
  }
  void TearDown() override { fs::remove(path_); }

  fs::path path_;
  Network truth_;
};

TEST_F(NetworkFramePipelineTest, WarmFramesAgreeWithTruthAndAllocateNothing) {
  config::SolverConfig solver;
  solver.max_iterations = 200;
  solver.time_budget_us = 0;
  solver.tolerance = 1e-10;
  Result<std::unique_ptr<NetworkFramePipeline>> p =
      NetworkFramePipeline::Create(path_.string(), solver, NetworkPipelineOptions{});
  ASSERT_TRUE(p.ok()) << p.error().message;
  const output::FrameOutput& first = (*p)->SolveFrame(1, 1000);
  const uint32_t cold_iterations = first.solver.iterations;
  EXPECT_TRUE(first.solver.converged);
  EXPECT_TRUE(first.poses_changed);
  ASSERT_EQ(first.targets.size(), 80u);
  int measured = 0, control = 0;
  for (size_t i = 0; i < first.targets.size(); ++i) {
    const output::TargetOutput& t = first.targets[i];
    EXPECT_EQ(t.id, truth_.points[i].id);
    if (t.flags & output::kTargetControl) {
      // Fixed control: the datum, reported with its control value, held.
      ++control;
      EXPECT_EQ(t.flags & output::kTargetMeasured, 0u);
      EXPECT_EQ(t.xyz, truth_.points[i].xyz);
      EXPECT_EQ(t.rays, 4);
      continue;
    }
    ASSERT_EQ(t.flags, output::kTargetMeasured) << "target " << t.id;
    ++measured;
    for (int axis = 0; axis < 3; ++axis) {
      const double sigma = std::sqrt(t.covariance(axis, axis));
      ASSERT_GT(sigma, 0);
      // 4 sigma over 74 x 3 coordinates: a real bug (datum, units, a wrong
      // point) misses by orders of magnitude.
      EXPECT_LT(std::abs(t.xyz[axis] - truth_.points[i].xyz[axis]), 4 * sigma)
          << "target " << t.id << " axis " << axis;
    }
    EXPECT_GT(t.rms_px, 0);
  }
  EXPECT_EQ(measured, 74);
  EXPECT_EQ(control, 6);

  long allocations = 0;
  uint32_t warm_iterations = 0;
  {
    test_support::AllocationScope scope;
    const output::FrameOutput& warm = (*p)->SolveFrame(2, 2000);
    allocations = scope.count();
    warm_iterations = warm.solver.iterations;
  }
  EXPECT_EQ(allocations, 0);
  EXPECT_LT(warm_iterations, cold_iterations);
  const output::FrameOutput& third = (*p)->SolveFrame(3, 3000);
  EXPECT_EQ(third.sequence, 3u);
  EXPECT_EQ(third.capture_time_ns, 3000);
}

TEST_F(NetworkFramePipelineTest, BudgetEndsTheSolveAndFlagsTheFrame) {
  config::SolverConfig solver;
  solver.max_iterations = 1;
  // The iteration budget alone: the default 2 ms could end this cold solve
  // before its first iteration on a loaded host under ASan (seen in CI).
  solver.time_budget_us = 0;
  solver.method = Method::kSeparate;
  Result<std::unique_ptr<NetworkFramePipeline>> p =
      NetworkFramePipeline::Create(path_.string(), solver, NetworkPipelineOptions{});
  ASSERT_TRUE(p.ok()) << p.error().message;
  const output::FrameOutput& f = (*p)->SolveFrame(1, 0);
  EXPECT_FALSE(f.solver.converged);
  EXPECT_EQ(f.solver.iterations, 1u);
  EXPECT_EQ(f.flags & output::kFrameNotConverged, output::kFrameNotConverged);
  EXPECT_GT(f.solver.max_correction, 0);
  for (const output::TargetOutput& t : f.targets) {
    if (!(t.flags & output::kTargetControl)) {
      EXPECT_TRUE(t.flags & output::kTargetMeasured) << t.id;
    }
  }
  // A budget gone before the first iteration (1 ns): the starting values
  // only, so no target is reported measured.
  solver.max_iterations = 50;
  solver.time_budget_us = 1e-3;
  ASSERT_TRUE((*p)->SetSolver(solver).ok());
  const output::FrameOutput& cut = (*p)->SolveFrame(2, 0);
  EXPECT_EQ(cut.solver.iterations, 0u);
  EXPECT_EQ(cut.flags & output::kFrameNotConverged, output::kFrameNotConverged);
  ASSERT_EQ(cut.targets.size(), 80u);
  for (const output::TargetOutput& t : cut.targets) {
    EXPECT_EQ(t.flags & output::kTargetMeasured, 0u) << t.id;
    if (!(t.flags & output::kTargetControl)) {
      EXPECT_TRUE(t.xyz.isZero()) << t.id;
    }
  }
}

TEST(SolverOptions, BundleIsNotRealTime) {
  config::SolverConfig solver;
  solver.method = Method::kBundle;
  Result<AdjustmentOptions> o = SolverOptions(solver);
  ASSERT_FALSE(o.ok());
  EXPECT_EQ(o.error().message,
            "solver.method 'bundle' is not available in the real-time pipeline (use separate or "
            "accelerated)");
}

}  // namespace
}  // namespace sepadj::service
