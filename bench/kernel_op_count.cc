// The vector operations of the separate adjustment's kernels per
// observation-iteration: the same solve as BM_CostPerObservationIteration
// (separate_adjustment_benchmark: 10 plain sweeps from the warm preset, free
// network, SimulateNetwork defaults), run with the kernels built over a
// counting vector type of 8 lanes (SEPADJ_COUNT_OPS, sweep_kernel.h), so
// that each count is one instruction of the AVX-512 build. Operation
// counts, not times: they do not depend on the machine or its load. With a
// machine's rate of FMA-pipe operations (BM_FmaPeak in
// separate_adjustment_benchmark, same build flags) they give the floor of C
// that the formulation sets on that machine: (fma + mul) / rate.
//
//   build/release/bench/kernel_op_count
#include <cstdio>
#include <cstdlib>

#include "core/adjust/separate_adjustment.h"
#include "core/adjust/sweep_kernel.h"
#include "core/sim/network_sim.h"

int main() {
  using namespace sepadj;
  std::printf(
      "Vector operations (8 lanes) per observation-iteration, 10 plain sweeps, free network\n");
  std::printf(
      "| cameras x points | obs | fma | mul | fma + mul | add | div | sqrt | load | "
      "broadcast | store | other |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n");
  for (const int cameras : {2, 4, 8, 16}) {
    for (const int points : {10, 100, 1000, 10000}) {
      SimOptions o;
      o.cameras = cameras;
      o.points = points;
      o.layout = cameras <= 4 ? SimLayout::kConvergent : SimLayout::kRing;
      ApplyStartPreset("warm", &o);
      auto sim = SimulateNetwork(o);
      if (!sim.ok()) {
        std::fprintf(stderr, "kernel_op_count: %s\n", sim.error().message.c_str());
        return 1;
      }
      AdjustmentOptions options;
      options.method = Method::kSeparate;
      options.max_iterations = 10;
      options.phi_tolerance = 0;
      options.compute_covariance = false;
      SeparateAdjuster adjuster(options);
      Network net = sim->network;
      if (!adjuster.Prepare(net).ok()) return 1;
      sweep::Ops() = {};
      const Solution& s = adjuster.Solve(&net);
      const sweep::OpCounts c = sweep::Ops();
      const double n = static_cast<double>(s.summary.iterations) *
                       static_cast<double>(sim->network.observations.size());
      std::printf(
          "| %dx%d | %zu | %.2f | %.2f | **%.2f** | %.2f | %.3f | %.3f | %.2f | %.2f | "
          "%.2f | %.2f |\n",
          cameras, points, sim->network.observations.size(), c.fma / n, c.mul / n,
          (c.fma + c.mul) / n, c.add / n, c.div / n, c.sqrt / n, c.load / n, c.broadcast / n,
          c.store / n, c.other / n);
    }
  }
  return 0;
}
