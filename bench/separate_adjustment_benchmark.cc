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
// BM_FmaPeak: the machine's FMA rate, the reference for C (see there).
//
//   build/release/bench/separate_adjustment_benchmark --benchmark_filter='Cost|FmaPeak'

#include <benchmark/benchmark.h>
#include <immintrin.h>

#include <chrono>
#include <ctime>

#include "core/adjust/separate_adjustment.h"
#include "core/sim/network_sim.h"

#define SEPADJ_BENCH_INLINE inline __attribute__((always_inline))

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

// The machine's reference for C: the rate of fused multiply-adds in this
// build's vectors, counted in 8-lane operations (two ymm FMAs of the
// portable build count as one), from 10 independent chains, enough to fill
// two FMA pipes of latency 4. With the kernels' operation count per observation-
// iteration (bench/kernel_op_count: fma + mul) it gives the floor of C on
// this machine, in the same run as C:
//   fma8_per_ns  8-lane FMAs per ns of thread CPU time
#if defined(__AVX512F__)
using Vec = __m512d;  // one 8-lane operation
constexpr double kPerVec = 1.0;
SEPADJ_BENCH_INLINE Vec Splat(double x) { return _mm512_set1_pd(x); }
SEPADJ_BENCH_INLINE Vec Fma(Vec a, Vec b, Vec c) { return _mm512_fmadd_pd(a, b, c); }
#else
using Vec = __m256d;  // half of one
constexpr double kPerVec = 0.5;
SEPADJ_BENCH_INLINE Vec Splat(double x) { return _mm256_set1_pd(x); }
SEPADJ_BENCH_INLINE Vec Fma(Vec a, Vec b, Vec c) { return _mm256_fmadd_pd(a, b, c); }
#endif
void BM_FmaPeak(benchmark::State& state) {
  const Vec b = Splat(0.999999999), c = Splat(1e-9);
  Vec a0 = Splat(1.0), a1 = Splat(1.1), a2 = Splat(1.2), a3 = Splat(1.3), a4 = Splat(1.4),
      a5 = Splat(1.5), a6 = Splat(1.6), a7 = Splat(1.7), a8 = Splat(1.8), a9 = Splat(1.9);
  constexpr long kRounds = 2'000'000;
  double cpu_s = 0;
  long fmas = 0;
  for (auto _ : state) {
    const double c0 = ThreadCpuSeconds();
    for (long i = 0; i < kRounds; ++i) {
      a0 = Fma(a0, b, c), a1 = Fma(a1, b, c), a2 = Fma(a2, b, c), a3 = Fma(a3, b, c);
      a4 = Fma(a4, b, c), a5 = Fma(a5, b, c), a6 = Fma(a6, b, c), a7 = Fma(a7, b, c);
      a8 = Fma(a8, b, c), a9 = Fma(a9, b, c);
      // In registers, each chain kept (no folding across rounds).
      asm volatile("" : "+v"(a0), "+v"(a1), "+v"(a2), "+v"(a3), "+v"(a4));
      asm volatile("" : "+v"(a5), "+v"(a6), "+v"(a7), "+v"(a8), "+v"(a9));
    }
    cpu_s += ThreadCpuSeconds() - c0;
    fmas += 10 * kRounds;
  }
  benchmark::DoNotOptimize(a0);
  state.counters["fma8_per_ns"] = kPerVec * static_cast<double>(fmas) / (cpu_s * 1e9);
}
BENCHMARK(BM_FmaPeak)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace sepadj

BENCHMARK_MAIN();
