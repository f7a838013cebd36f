// Wang & Clarke's experiment: 4 convergent cameras, 100 targets, starting
// errors like their Table 4-1 (tens of mm, a few degrees). Prints the
// table (iteration, largest correction, phi) for the three methods; the
// bundle adjustment needs at most 6 iterations; all reach the same phi.
#include <gtest/gtest.h>

#include <cstdio>

#include "core/adjust/adjustment.h"
#include "core/sim/network_sim.h"

namespace sepadj {
namespace {

TEST(PaperExperiment, FourCamerasHundredPointsTableForAllMethods) {
  SimOptions o;
  o.cameras = 4;
  o.points = 100;
  o.layout = SimLayout::kConvergent;
  o.datum = SimDatum::kFree;  // the paper's network is free
  ASSERT_TRUE(ApplyStartPreset("cold", &o).ok());
  auto sim = SimulateNetwork(o);
  ASSERT_TRUE(sim.ok()) << sim.error().message;

  double phi[3] = {0, 0, 0};
  int iterations[3] = {0, 0, 0};
  const Method methods[3] = {Method::kSeparate, Method::kAccelerated, Method::kBundle};
  for (int m = 0; m < 3; ++m) {
    Network net = sim->network;
    AdjustmentOptions options;
    options.method = methods[m];
    options.max_iterations = 2000;
    options.phi_tolerance = 1e-12;
    auto solution = Adjust(&net, options);
    ASSERT_TRUE(solution.ok()) << solution.error().message;
    const Summary& s = solution->summary;
    std::printf("\nmethod %s\n%9s  %18s  %18s\n", std::string(MethodName(s.method)).c_str(),
                "iteration", "largest correction", "phi");
    for (const IterationRecord& h : s.history) {
      std::printf("%9d  %18.6g  %18.10g\n", h.iteration, h.max_correction, h.phi);
    }
    std::printf("converged %d, sigma0 %.4f, redundancy %d\n", s.converged, s.sigma0, s.redundancy);
    EXPECT_TRUE(s.converged);
    // The table is the history: one row per iteration, phi after it.
    ASSERT_EQ(static_cast<int>(s.history.size()), s.iterations);
    EXPECT_NEAR(s.history.back().phi, s.phi, 1e-12 * s.phi);
    EXPECT_GT(s.history.front().max_correction, 10.0) << "cold start: corrections of tens of mm";
    phi[m] = s.phi;
    iterations[m] = s.iterations;
  }
  EXPECT_LE(iterations[2], 6) << "bundle adjustment iterations";
  EXPECT_LT(iterations[1], iterations[0]) << "accelerated needs fewer sweeps than separate";
  EXPECT_LE(std::abs(phi[0] - phi[2]) / phi[2], 1e-9);
  EXPECT_LE(std::abs(phi[1] - phi[2]) / phi[2], 1e-9);
}

}  // namespace
}  // namespace sepadj
