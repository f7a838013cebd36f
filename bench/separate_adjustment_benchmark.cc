// Cost of the separate adjustment per observation-iteration (the paper's C):
// time of a sweep of the plain alternation divided by the number of image
// observations, for cameras x points in {2, 4, 8, 16} x {10 .. 10000}.
// Single thread. Reported as the counter "ns_per_obs_iter".
//
//   build/release/bench/separate_adjustment_benchmark --benchmark_filter=Cost
#include <benchmark/benchmark.h>

#include "core/adjust/separate_adjustment.h"
#include "core/sim/network_sim.h"

namespace sepadj {
namespace {

SimulatedNetwork MakeNetwork(int cameras, int points, SimDatum datum, const char* start) {
  SimOptions o;
  o.cameras = cameras;
  o.points = points;
  o.datum = datum;
  o.layout = cameras <= 4 ? SimLayout::kConvergent : SimLayout::kRing;
  ApplyStartPreset(start, &o);
  auto sim = SimulateNetwork(o);
  if (!sim.ok()) std::abort();
  return std::move(sim).value();
}

// Fixed number of plain sweeps from a warm start; tolerance 0 so that the
// iteration count is exactly the budget.
void BM_CostPerObservationIteration(benchmark::State& state) {
  const int cameras = static_cast<int>(state.range(0));
  const int points = static_cast<int>(state.range(1));
  const SimulatedNetwork sim = MakeNetwork(cameras, points, SimDatum::kFree, "warm");
  AdjustmentOptions options;
  options.method = Method::kSeparate;
  options.max_iterations = 10;
  options.phi_tolerance = 0;
  options.compute_covariance = false;
  SeparateAdjuster adjuster(options);
  Network net = sim.network;
  if (!adjuster.Prepare(net).ok()) std::abort();
  double total_us = 0;
  long sweeps = 0;
  for (auto _ : state) {
    state.PauseTiming();
    net = sim.network;
    state.ResumeTiming();
    const Solution& s = adjuster.Solve(&net);
    total_us += s.summary.time_us;
    sweeps += s.summary.iterations;
  }
  const double obs = static_cast<double>(sim.network.observations.size());
  state.counters["observations"] = obs;
  state.counters["ns_per_obs_iter"] = total_us * 1e3 / (static_cast<double>(sweeps) * obs);
}
BENCHMARK(BM_CostPerObservationIteration)
    ->ArgsProduct({{2, 4, 8, 16}, {10, 100, 1000, 10000}})
    ->Unit(benchmark::kMicrosecond);

}  // namespace
}  // namespace sepadj

BENCHMARK_MAIN();
