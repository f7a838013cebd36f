// Benchmarks of the separate adjustment.
//
// BM_CostPerObservationIteration: the paper's cost C, the time of a sweep of
// the plain alternation divided by the number of image observations, for
// cameras x points in {2, 4, 8, 16} x {10 .. 10000}, single thread:
//   ns_per_obs_iter      from Summary::time_us (the iteration loop, wall
//                        clock: what a frame's budget sees)
//   cpu_ns_per_obs_iter  thread CPU time of the whole Solve() (also loading
//                        the observations and writing the residuals), a
//                        figure less disturbed by other load on a shared
//                        machine
//
// BM_WarmSolve: one real-time frame, 4 cameras x 100 targets from a warm
// start (frame-to-frame motion), accelerated method, default tolerance:
//   solve_us  wall time of Solve() (manual time, also reported as Time)
//   loop_us   Summary::time_us, the iteration loop alone
//   sweeps    iterations used
//   phi_gap   (phi - phi_opt) / phi_opt, phi_opt from a long run
// with and without the covariances (argument 1 / 0).
//
//   build/perf/bench/separate_adjustment_benchmark --benchmark_filter=Cost
#include <benchmark/benchmark.h>

#include <chrono>
#include <ctime>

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

double ThreadCpuSeconds() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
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
  double total_us = 0, cpu_s = 0;
  long sweeps = 0;
  for (auto _ : state) {
    state.PauseTiming();
    net = sim.network;
    state.ResumeTiming();
    const double c0 = ThreadCpuSeconds();
    const Solution& s = adjuster.Solve(&net);
    cpu_s += ThreadCpuSeconds() - c0;
    total_us += s.summary.time_us;
    sweeps += s.summary.iterations;
  }
  const double obs = static_cast<double>(sim.network.observations.size());
  const double obs_iters = static_cast<double>(sweeps) * obs;
  state.counters["observations"] = obs;
  state.counters["ns_per_obs_iter"] = total_us * 1e3 / obs_iters;
  state.counters["cpu_ns_per_obs_iter"] = cpu_s * 1e9 / obs_iters;
}
BENCHMARK(BM_CostPerObservationIteration)
    ->ArgsProduct({{2, 4, 8, 16}, {10, 100, 1000, 10000}})
    ->Unit(benchmark::kMicrosecond);

void BM_WarmSolve(benchmark::State& state) {
  const bool covariance = state.range(0) != 0;
  const SimulatedNetwork sim = MakeNetwork(4, 100, SimDatum::kFree, "warm");
  double phi_opt = 0;
  {
    AdjustmentOptions o;
    o.method = Method::kAccelerated;
    o.max_iterations = 2000;
    o.phi_tolerance = 0;
    o.compute_covariance = false;
    Network net = sim.network;
    Solution sol;
    if (!SeparateAdjust(&net, o, &sol).ok()) std::abort();
    phi_opt = sol.summary.phi;
  }
  AdjustmentOptions options;
  options.method = Method::kAccelerated;
  options.compute_covariance = covariance;
  SeparateAdjuster adjuster(options);
  Network net = sim.network;
  if (!adjuster.Prepare(net).ok()) std::abort();
  double loop_us = 0, phi = 0;
  long sweeps = 0, solves = 0;
  for (auto _ : state) {
    net = sim.network;  // not timed: manual time below
    const auto t0 = std::chrono::steady_clock::now();
    const Solution& s = adjuster.Solve(&net);
    const auto t1 = std::chrono::steady_clock::now();
    state.SetIterationTime(std::chrono::duration<double>(t1 - t0).count());
    loop_us += s.summary.time_us;
    sweeps += s.summary.iterations;
    phi = s.summary.phi;
    ++solves;
  }
  state.counters["loop_us"] = loop_us / static_cast<double>(solves);
  state.counters["sweeps"] = static_cast<double>(sweeps) / static_cast<double>(solves);
  state.counters["phi_gap"] = (phi - phi_opt) / phi_opt;
}
BENCHMARK(BM_WarmSolve)->Arg(0)->Arg(1)->UseManualTime()->Unit(benchmark::kMicrosecond);

}  // namespace
}  // namespace sepadj

BENCHMARK_MAIN();
