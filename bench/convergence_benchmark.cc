// Convergence of the accelerated separate adjustment, in sweeps and in time.
//
// BM_Sweeps/<datum>/<cameras>x<points>[/vis<v>]/<start>: how many sweeps of
// the accelerated method (and, for contrast, of the plain alternation) it
// takes to come within 1e-6 of the optimal phi:
//   phi_opt            the bundle adjustment's phi (Method::kBundle,
//                      phi_tolerance 1e-14: Gauss-Newton converges
//                      quadratically, so that is the optimum to round-off)
//   sweeps_to_1e-6     first k with (phi_k - phi_opt) / phi_opt <= 1e-6,
//                      phi_k = Summary::history[k-1].phi of one accelerated
//                      solve with phi_tolerance 0 and max_iterations 500
//                      (-1: not reached within 500)
//   plain_sweeps_to_1e-6  the same for Method::kSeparate, cap 5000 (-1: not
//                      reached). Run in chunks of 250 sweeps: the plain
//                      sweep has no state besides the network, so chunking
//                      gives the same iterates as one long solve.
//   global_similarity_sweeps  weakly linked camera groups (/g<G>link<L>):
//                      sweeps_to_1e-6 with AdjustmentOptions::
//                      similarity_per_camera_group off, i.e. the one global
//                      similarity correction (the method before it)
//   accel_final_gap    (phi_final - phi_opt) / phi_opt of the accelerated
//                      solve after 500 sweeps (or when phi stopped moving):
//                      a negative value means the bundle's phi was not
//                      the optimum
// The benchmark's own time is the time of this analysis, not a figure.
//
// Starts:
//   cold         the "cold" preset (Wang & Clarke's Table 4-1: 20 mm points,
//                50 mm centres, 2 deg)
//   warm         what the real-time pipeline does: frame A (the cold
//                network) is solved to its optimum by the bundle adjustment;
//                frame B is the same cell a moment later: the true targets
//                (except control points: the fixture) move by the "warm"
//                preset's motion (0.05 mm per coordinate), the adjustable
//                cameras drift by it (0.05 mm per centre coordinate, 0.002
//                deg per axis), the observations are re-imaged exactly and
//                get fresh noise (image_noise_px). Start of frame B = frame
//                A's solution.
//   warm-preset  SimulateNetwork with the "warm" preset: the start is the
//                truth plus the warm preset's errors (for comparison; it
//                starts closer to the truth than to the optimum).
// Networks: SimulateNetwork defaults (2048 px, sigma 0.05 px, opencv model
// with distortion, 6 control points, 2 fixed cameras), convergent layout for
// 4 cameras, ring for more; seed 1.
//
// BM_WarmFrame/<datum>/<stop>/cov<0|1>: one warm frame (frame B above) of
// 4 cameras x 100 targets through the real-time API: a SeparateAdjuster
// prepared once, Solve() on a fresh copy of the warm network each
// iteration (the copy is not timed: manual time around Solve() alone).
//   stop = sweepsK    max_iterations = K, the sweeps_to_1e-6 of that network
//                     (phi_tolerance 0)
//   stop = tol1e-7    phi_tolerance 1e-7, max_iterations 200 (the
//                     solver's own stopping rule)
//   median_us         median wall time of Solve() over the iterations
//   loop_median_us    median Summary::time_us (the iteration loop alone,
//                     without residuals, outlier flags, covariances)
//   cpu_median_us     median thread CPU time of Solve() (less disturbed by
//                     other load on a shared machine)
//   phi_gap           (phi - phi_opt) / phi_opt reached
//   sweeps            iterations Solve() used
//
// After the benchmarks a table of the BM_Sweeps rows is printed.
//
//   cmake --build build/bench -j2 --target convergence_benchmark
//   build/bench/bench/convergence_benchmark --benchmark_filter=BM_Sweeps
//   build/bench/bench/convergence_benchmark --benchmark_filter=BM_WarmFrame
//       --benchmark_min_time=0.2          (one command line)
#include <benchmark/benchmark.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "core/adjust/adjustment.h"
#include "core/adjust/separate_adjustment.h"
#include "core/geometry/rotation.h"
#include "core/sim/network_sim.h"

namespace sepadj {
namespace {

constexpr double kGap = 1e-6;
constexpr int kAcceleratedCap = 500;
constexpr int kPlainCap = 5000;
constexpr int kPlainChunk = 250;

[[noreturn]] void Fail(const std::string& what) {
  std::fprintf(stderr, "convergence_benchmark: %s\n", what.c_str());
  std::abort();
}

// --- Networks and frames (the same construction as ceres_comparison) ------

// Self-calibration of the opencv model's fx, fy, cx, cy, k1, k2: in every
// camera on its own, or shared by all cameras as one intrinsics group.
enum class Calibration { kNone, kSelf, kGroup };

struct CaseKey {
  SimDatum datum = SimDatum::kFree;
  int cameras = 4;
  int points = 100;
  double visibility = 1.0;
  Calibration calibration = Calibration::kNone;
  // Weakly linked camera groups (SimOptions camera_groups,
  // group_link_points, control_group); 1: none.
  int camera_groups = 1;
  int link_points = 0;
  int control_group = -1;
  auto operator<=>(const CaseKey&) const = default;
};

std::string CaseName(const CaseKey& key) {
  std::string name = std::string(DatumName(key.datum)) + "/" + std::to_string(key.cameras) + "x" +
                     std::to_string(key.points);
  if (key.visibility < 1.0) {
    char v[32];
    std::snprintf(v, sizeof v, "/vis%g", key.visibility);
    name += v;
  }
  if (key.camera_groups > 1) {
    name += "/g" + std::to_string(key.camera_groups) + "link" + std::to_string(key.link_points);
    if (key.control_group >= 0) name += "/ctl-g" + std::to_string(key.control_group);
  }
  if (key.calibration == Calibration::kSelf) name += "/selfcal";
  if (key.calibration == Calibration::kGroup) name += "/group-selfcal";
  return name;
}

SimOptions MakeSimOptions(const CaseKey& key, const char* preset) {
  SimOptions o;
  o.cameras = key.cameras;
  o.points = key.points;
  o.datum = key.datum;
  o.visibility = key.visibility;
  o.layout = key.cameras <= 4 ? SimLayout::kConvergent : SimLayout::kRing;
  if (key.camera_groups > 1) {
    o.camera_groups = key.camera_groups;
    o.group_link_points = key.link_points;
    o.control_group = key.control_group;
  }
  if (key.calibration != Calibration::kNone) {
    o.adjust_intrinsics = {"fx", "fy", "cx", "cy", "k1", "k2"};
    o.shared_intrinsics = key.calibration == Calibration::kGroup;
  }
  if (!ApplyStartPreset(preset, &o).ok()) Fail("bad preset");
  return o;
}

SimulatedNetwork Simulate(const SimOptions& o) {
  auto sim = SimulateNetwork(o);
  if (!sim.ok()) Fail(sim.error().message);
  return std::move(sim).value();
}

// Solves `network` to the optimum with the bundle adjustment; returns phi.
double SolveToOptimum(Network* network, int* iterations = nullptr) {
  AdjustmentOptions o;
  o.method = Method::kBundle;
  o.max_iterations = 100;
  // Not 0: with 0 the bundle adjustment can end in kNumericalFailure at the
  // optimum (no step can decrease phi any more and none is "tiny").
  o.phi_tolerance = 1e-14;
  o.compute_covariance = false;
  auto solution = Adjust(network, o);
  if (!solution.ok()) Fail("bundle adjustment: " + solution.error().message);
  if (solution->summary.termination == Termination::kNumericalFailure) {
    for (const IterationRecord& h : solution->summary.history) {
      std::fprintf(stderr, "  %d %.3e %.15g\n", h.iteration, h.max_correction, h.phi);
    }
    Fail("bundle adjustment: numerical failure");
  }
  if (iterations != nullptr) *iterations = solution->summary.iterations;
  return solution->summary.phi;
}

// Normal variates from the raw engine output (platform-independent).
class Gaussian {
 public:
  explicit Gaussian(uint64_t seed) : engine_(seed) {}
  double operator()() {
    double a, b, s;
    do {
      a = 2.0 * Uniform() - 1.0;
      b = 2.0 * Uniform() - 1.0;
      s = a * a + b * b;
    } while (s >= 1.0 || s == 0.0);
    return a * std::sqrt(-2.0 * std::log(s) / s);
  }
  Eigen::Vector3d Vector(double sigma) {
    const double x = (*this)(), y = (*this)(), z = (*this)();
    return sigma * Eigen::Vector3d(x, y, z);
  }

 private:
  double Uniform() { return static_cast<double>(engine_() >> 11) * 0x1.0p-53; }
  std::mt19937_64 engine_;
};

// Frame B of the real-time pipeline (see the header comment): the truth of
// `sim` moved by the warm preset's motion, re-imaged with fresh noise, with
// `previous_solution` (frame A's solution, same structure) as the start.
Network NextFrame(const SimulatedNetwork& sim, const SimOptions& sim_options,
                  const Network& previous_solution, uint64_t seed) {
  SimOptions motion;
  if (!ApplyStartPreset("warm", &motion).ok()) Fail("no warm preset");
  constexpr double kDegToRad = 3.14159265358979323846 / 180.0;
  Gaussian normal(seed);
  Network moved = sim.truth;
  for (Point& p : moved.points) {
    if (!p.is_control) p.xyz += normal.Vector(motion.start_point_error);
  }
  for (Camera& c : moved.cameras) {
    if (c.fixed) continue;
    const Eigen::Vector3d center =
        c.cam_from_world.Center() + normal.Vector(motion.start_position_error);
    c.cam_from_world.rotation =
        RotationFromVector(normal.Vector(motion.start_angle_error_deg * kDegToRad)) *
        c.cam_from_world.rotation;
    c.cam_from_world.translation = -(c.cam_from_world.rotation * center);
  }
  Network frame = previous_solution;
  for (Observation& obs : frame.observations) {
    const Camera& c = moved.cameras[obs.camera];
    const auto uv = Project(c.intrinsics, c.cam_from_world * moved.points[obs.point].xyz);
    if (!uv) Fail("moved point not imaged");
    const double du = normal(), dv = normal();
    obs.uv = *uv + sim_options.image_noise_px * Eigen::Vector2d(du, dv);
  }
  return frame;
}

enum class Start { kCold, kWarm, kWarmPreset };
const char* StartName(Start s) {
  return s == Start::kCold ? "cold" : s == Start::kWarm ? "warm" : "warm-preset";
}

struct Problem {
  Network start;
  double phi_opt = 0;
  int bundle_iterations = 0;
};

struct CaseData {
  Problem cold, warm, warm_preset;
  const Problem& Get(Start s) const {
    return s == Start::kCold ? cold : s == Start::kWarm ? warm : warm_preset;
  }
};

const CaseData& GetCase(const CaseKey& key) {
  static std::map<CaseKey, std::unique_ptr<CaseData>> cache;
  auto& slot = cache[key];
  if (slot) return *slot;
  slot = std::make_unique<CaseData>();
  const SimOptions cold_options = MakeSimOptions(key, "cold");
  const SimulatedNetwork sim = Simulate(cold_options);
  slot->cold.start = sim.network;
  Network solved_a = sim.network;
  slot->cold.phi_opt = SolveToOptimum(&solved_a, &slot->cold.bundle_iterations);
  slot->warm.start = NextFrame(sim, cold_options, solved_a, /*seed=*/1001);
  Network solved_b = slot->warm.start;
  slot->warm.phi_opt = SolveToOptimum(&solved_b, &slot->warm.bundle_iterations);
  const SimulatedNetwork sim_warm = Simulate(MakeSimOptions(key, "warm"));
  slot->warm_preset.start = sim_warm.network;
  Network solved_w = sim_warm.network;
  slot->warm_preset.phi_opt = SolveToOptimum(&solved_w, &slot->warm_preset.bundle_iterations);
  return *slot;
}

// --- Sweep counts -------------------------------------------------------------

struct SweepCount {
  int sweeps = -1;       // first k within kGap, -1: not within the cap
  double final_phi = 0;  // after the last sweep run
};

// First k with (phi_k - phi_opt) / phi_opt <= kGap in `history`, offset by
// `done` earlier sweeps; -1 when none.
int FirstWithinGap(const std::vector<IterationRecord>& history, double phi_opt, int done) {
  for (size_t k = 0; k < history.size(); ++k) {
    if ((history[k].phi - phi_opt) / phi_opt <= kGap) return done + static_cast<int>(k) + 1;
  }
  return -1;
}

AdjustmentOptions SweepOptions(Method method, int max_iterations) {
  AdjustmentOptions o;
  o.method = method;
  o.max_iterations = max_iterations;
  o.phi_tolerance = 0;
  o.compute_covariance = false;
  return o;
}

SweepCount CountAccelerated(const Problem& problem, bool per_group = true) {
  Network net = problem.start;
  Solution solution;
  AdjustmentOptions options = SweepOptions(Method::kAccelerated, kAcceleratedCap);
  options.similarity_per_camera_group = per_group;
  if (!SeparateAdjust(&net, options, &solution).ok()) {
    Fail("accelerated: prepare failed");
  }
  return {FirstWithinGap(solution.summary.history, problem.phi_opt, 0), solution.summary.phi};
}

SweepCount CountPlain(const Problem& problem) {
  Network net = problem.start;
  SeparateAdjuster adjuster(SweepOptions(Method::kSeparate, kPlainChunk));
  if (!adjuster.Prepare(net).ok()) Fail("separate: prepare failed");
  SweepCount count;
  for (int done = 0; done < kPlainCap; done += kPlainChunk) {
    const Solution& s = adjuster.Solve(&net);
    count.final_phi = s.summary.phi;
    count.sweeps = FirstWithinGap(s.summary.history, problem.phi_opt, done);
    if (count.sweeps > 0 || s.summary.termination != Termination::kIterationBudget) break;
  }
  return count;
}

struct Row {
  std::string name;
  int observations = 0;
  double phi_opt = 0;
  int bundle_iterations = 0;
  int accelerated = 0, plain = 0;
  double accel_final_gap = 0;
  int global_similarity = 0;  // group rows: per-group similarity off (-2: not a group row)
};
std::vector<Row>& Rows() {
  static std::vector<Row> rows;
  return rows;
}

void BM_Sweeps(benchmark::State& state, CaseKey key, Start start) {
  const Problem& problem = GetCase(key).Get(start);
  SweepCount accelerated, plain, global{-2, 0};
  for (auto _ : state) {
    accelerated = CountAccelerated(problem);
    plain = CountPlain(problem);
    if (key.camera_groups > 1) global = CountAccelerated(problem, /*per_group=*/false);
  }
  if (key.camera_groups > 1) state.counters["global_similarity_sweeps"] = global.sweeps;
  const double gap = (accelerated.final_phi - problem.phi_opt) / problem.phi_opt;
  state.counters["sweeps_to_1e-6"] = accelerated.sweeps;
  state.counters["plain_sweeps_to_1e-6"] = plain.sweeps;
  state.counters["bundle_iterations"] = problem.bundle_iterations;
  state.counters["observations"] = static_cast<double>(problem.start.observations.size());
  state.counters["phi_opt"] = problem.phi_opt;
  state.counters["accel_final_gap"] = gap;
  Rows().push_back({CaseName(key) + "/" + StartName(start),
                    static_cast<int>(problem.start.observations.size()), problem.phi_opt,
                    problem.bundle_iterations, accelerated.sweeps, plain.sweeps, gap,
                    global.sweeps});
}

// --- One warm frame through the real-time API --------------------------------

double ThreadCpuSeconds() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

double Median(std::vector<double> v) {
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

void BM_WarmFrame(benchmark::State& state, SimDatum datum, bool by_sweeps, bool covariance) {
  const Problem& problem = GetCase({datum, 4, 100, 1.0}).warm;
  AdjustmentOptions options;
  options.method = Method::kAccelerated;
  options.compute_covariance = covariance;
  if (by_sweeps) {
    const int k = CountAccelerated(problem).sweeps;
    if (k < 1) Fail("warm 4x100 does not reach 1e-6 within the cap");
    options.max_iterations = k;
    options.phi_tolerance = 0;
  } else {
    options.max_iterations = 200;
    options.phi_tolerance = 1e-7;
  }
  SeparateAdjuster adjuster(options);
  Network net = problem.start;
  if (!adjuster.Prepare(net).ok()) Fail("prepare failed");
  std::vector<double> samples_us, loop_us, cpu_us;
  double phi = 0;
  int sweeps = 0;
  for (auto _ : state) {
    net = problem.start;  // outside the manual time
    const double c0 = ThreadCpuSeconds();
    const auto t0 = std::chrono::steady_clock::now();
    const Solution& s = adjuster.Solve(&net);
    const auto t1 = std::chrono::steady_clock::now();
    cpu_us.push_back((ThreadCpuSeconds() - c0) * 1e6);
    const double seconds = std::chrono::duration<double>(t1 - t0).count();
    state.SetIterationTime(seconds);
    samples_us.push_back(seconds * 1e6);
    loop_us.push_back(s.summary.time_us);
    phi = s.summary.phi;
    sweeps = s.summary.iterations;
  }
  state.counters["median_us"] = Median(samples_us);
  state.counters["loop_median_us"] = Median(loop_us);
  state.counters["cpu_median_us"] = Median(cpu_us);
  state.counters["phi_gap"] = (phi - problem.phi_opt) / problem.phi_opt;
  state.counters["sweeps"] = sweeps;
}

// --- A sequence of warm frames through one adjuster ---------------------------

// BM_WarmSequence/<network>/carry<0|1>/depth<m>: frame A (the cold network)
// solved by the accelerated adjuster, then kSequenceFrames frames, each the
// cell a moment later (NextFrame: fresh motion and noise) started from the
// adjuster's solution of the frame before, as the real-time pipeline does
// (its stopping rule: phi_tolerance 1e-7, the cell's solver default,
// max_iterations 60). Each frame's optimum from the bundle adjustment.
// carry1: AdjustmentOptions::anderson_carry_history; depth: anderson_depth.
//   sweeps_median    median over the frames of the first k with
//                    (phi_k - phi_opt) / phi_opt <= 1e-6 in the pipeline's
//                    solve (a frame whose solve stops short counts as 61)
//   sweeps_max       the largest
//   not_reached      frames whose stopping rule stopped short of 1e-6
//   to_gap_cpu_us    median over the frames of the thread CPU time of a
//                    Solve() that stops at 1e-6 (max_iterations = k, on a
//                    copy of the adjuster as it stood before the frame, the
//                    copy assigned into the same object each time, as hot as
//                    BM_WarmFrame's solves; each frame's time the median of
//                    15 such solves)
//   rule_cpu_us      median over the frames of the CPU time of the
//                    pipeline's own Solve() (the stopping rule's sweeps)
constexpr int kSequenceFrames = 15;
constexpr int kSequenceTimings = 15;

void BM_WarmSequence(benchmark::State& state, CaseKey key, bool carry, int depth) {
  const SimOptions cold_options = MakeSimOptions(key, "cold");
  const SimulatedNetwork sim = Simulate(cold_options);
  AdjustmentOptions options;
  options.method = Method::kAccelerated;
  options.phi_tolerance = 1e-7;
  options.max_iterations = 60;
  options.compute_covariance = false;
  options.anderson_carry_history = carry;
  options.anderson_depth = depth;
  std::vector<double> sweeps, to_gap_us, rule_us, samples;
  int not_reached = 0;
  for (auto _ : state) {
    sweeps.clear();
    to_gap_us.clear();
    rule_us.clear();
    not_reached = 0;
    SeparateAdjuster adjuster(options);
    Network net = sim.network;
    if (!adjuster.Prepare(net).ok()) Fail("prepare failed");
    adjuster.Solve(&net);  // frame A, cold
    // Assigned, not constructed, per frame and solve: their memory is
    // reused, so the timed solves run as hot as BM_WarmFrame's.
    SeparateAdjuster before = adjuster, timed = adjuster;
    Network copy = net;
    for (int f = 0; f < kSequenceFrames; ++f) {
      net = NextFrame(sim, cold_options, net, /*seed=*/2001 + f);
      const Network start = net;
      Network optimum = net;
      const double phi_opt = SolveToOptimum(&optimum);
      // The pipeline's solve, and the sweeps it took to 1e-6; then the time
      // of a solve that stops there, from the adjuster as it stood before.
      before = adjuster;
      const double c0 = ThreadCpuSeconds();
      const Solution& s = adjuster.Solve(&net);
      rule_us.push_back((ThreadCpuSeconds() - c0) * 1e6);
      const int k = FirstWithinGap(s.summary.history, phi_opt, 0);
      if (k < 0) ++not_reached;
      AdjustmentOptions stop_options = options;
      stop_options.phi_tolerance = 0;
      stop_options.max_iterations = k;
      if (k > 0) {
        samples.clear();
        for (int r = 0; r < kSequenceTimings; ++r) {
          timed = before;
          if (!timed.SetOptions(stop_options).ok()) Fail("options");
          copy = start;
          const double t0 = ThreadCpuSeconds();
          timed.Solve(&copy);
          samples.push_back((ThreadCpuSeconds() - t0) * 1e6);
        }
        to_gap_us.push_back(Median(samples));
      }
      sweeps.push_back(k > 0 ? k : options.max_iterations + 1);
    }
  }
  state.counters["sweeps_median"] = Median(sweeps);
  state.counters["sweeps_max"] = *std::max_element(sweeps.begin(), sweeps.end());
  state.counters["not_reached"] = not_reached;
  state.counters["to_gap_cpu_us"] = to_gap_us.empty() ? -1 : Median(to_gap_us);
  state.counters["rule_cpu_us"] = Median(rule_us);
}

void RegisterAll() {
  const SimDatum datums[] = {SimDatum::kFree, SimDatum::kFixedControl, SimDatum::kWeightedControl,
                             SimDatum::kFixedCameras};
  const CaseKey sizes[] = {{SimDatum::kFree, 4, 100, 1.0},
                           {SimDatum::kFree, 8, 1000, 1.0},
                           {SimDatum::kFree, 8, 1000, 0.5},
                           {SimDatum::kFree, 16, 5000, 1.0}};
  for (CaseKey key : sizes) {
    for (SimDatum datum : datums) {
      key.datum = datum;
      for (Start start : {Start::kCold, Start::kWarm, Start::kWarmPreset}) {
        const std::string name = "BM_Sweeps/" + CaseName(key) + "/" + StartName(start);
        benchmark::RegisterBenchmark(name.c_str(), BM_Sweeps, key, start)
            ->Iterations(1)
            ->Unit(benchmark::kMillisecond);
      }
    }
  }
  // Weakly linked camera groups: 2 groups of 4 cameras x 400 points and 4
  // of 4 cameras x 1000 points (ring), 3 or 5 / 10 link points per pair of
  // consecutive groups; control spread over the field, or in group 0 only
  // (ctl-g0: the datum reaches the other groups only through the links);
  // fixed cameras are cameras 0 and 1 (group 0).
  struct GroupCase {
    int cameras, points, groups, link;
  };
  for (const GroupCase& gc : {GroupCase{8, 400, 2, 3}, GroupCase{8, 400, 2, 5},
                              GroupCase{16, 1000, 4, 3}, GroupCase{16, 1000, 4, 10}}) {
    for (const auto& [datum, control_group] :
         {std::pair{SimDatum::kFree, -1}, std::pair{SimDatum::kFixedControl, -1},
          std::pair{SimDatum::kFixedControl, 0}, std::pair{SimDatum::kWeightedControl, 0},
          std::pair{SimDatum::kFixedCameras, -1}}) {
      CaseKey key{datum, gc.cameras, gc.points, 1.0};
      key.camera_groups = gc.groups;
      key.link_points = gc.link;
      key.control_group = control_group;
      for (Start start : {Start::kCold, Start::kWarm}) {
        const std::string name = "BM_Sweeps/" + CaseName(key) + "/" + StartName(start);
        benchmark::RegisterBenchmark(name.c_str(), BM_Sweeps, key, start)
            ->Iterations(1)
            ->Unit(benchmark::kMillisecond);
      }
    }
  }
  // Self-calibration (the simulator starts the intrinsics at their true
  // values; the cold start perturbs points and poses only), controlled datums.
  for (Calibration calibration : {Calibration::kSelf, Calibration::kGroup}) {
    for (SimDatum datum : {SimDatum::kFixedControl, SimDatum::kWeightedControl}) {
      for (CaseKey key :
           {CaseKey{datum, 4, 100, 1.0, calibration}, CaseKey{datum, 8, 1000, 1.0, calibration}}) {
        for (Start start : {Start::kCold, Start::kWarm}) {
          const std::string name = "BM_Sweeps/" + CaseName(key) + "/" + StartName(start);
          benchmark::RegisterBenchmark(name.c_str(), BM_Sweeps, key, start)
              ->Iterations(1)
              ->Unit(benchmark::kMillisecond);
        }
      }
    }
  }
  const auto register_sequence = [](const CaseKey& key) {
    for (const auto& [carry, depth] :
         {std::pair{false, 5}, std::pair{true, 5}, std::pair{false, 8}, std::pair{true, 8}}) {
      const std::string name = "BM_WarmSequence/" + CaseName(key) + "/carry" + (carry ? "1" : "0") +
                               "/depth" + std::to_string(depth);
      benchmark::RegisterBenchmark(name.c_str(), BM_WarmSequence, key, carry, depth)
          ->Iterations(1)
          ->Unit(benchmark::kMillisecond);
    }
  };
  for (CaseKey key : {CaseKey{SimDatum::kFree, 4, 100, 1.0}, CaseKey{SimDatum::kFree, 8, 1000, 0.5},
                      CaseKey{SimDatum::kFree, 16, 5000, 1.0}}) {
    for (SimDatum datum : datums) {
      key.datum = datum;
      register_sequence(key);
    }
  }
  for (const GroupCase& gc : {GroupCase{8, 400, 2, 3}, GroupCase{16, 1000, 4, 3}}) {
    for (const auto& [datum, control_group] :
         {std::pair{SimDatum::kFree, -1}, std::pair{SimDatum::kFixedControl, 0},
          std::pair{SimDatum::kFixedCameras, -1}}) {
      CaseKey key{datum, gc.cameras, gc.points, 1.0};
      key.camera_groups = gc.groups;
      key.link_points = gc.link;
      key.control_group = control_group;
      // Not carried with weakly linked groups: carry1 runs as carry0.
      register_sequence(key);
    }
  }
  for (SimDatum datum : datums) {
    for (bool by_sweeps : {true, false}) {
      for (bool covariance : {false, true}) {
        const std::string name = "BM_WarmFrame/" + std::string(DatumName(datum)) + "/" +
                                 (by_sweeps ? "sweepsK" : "tol1e-7") + "/cov" +
                                 (covariance ? "1" : "0");
        benchmark::RegisterBenchmark(name.c_str(), BM_WarmFrame, datum, by_sweeps, covariance)
            ->UseManualTime()
            ->Unit(benchmark::kMicrosecond);
      }
    }
  }
}

void PrintTable() {
  if (Rows().empty()) return;
  std::printf(
      "\nSweeps to within %g of the optimal phi (-1: not within the cap of %d "
      "accelerated / %d plain)\n",
      kGap, kAcceleratedCap, kPlainCap);
  std::printf("| %-44s | %7s | %6s | %11s | %5s | %11s | %8s |\n", "network/start", "obs", "bundle",
              "accelerated", "plain", "accel gap", "global");
  std::printf("|%s|%s|%s|%s|%s|%s|%s|\n", std::string(46, '-').c_str(), std::string(9, '-').c_str(),
              std::string(8, '-').c_str(), std::string(13, '-').c_str(),
              std::string(7, '-').c_str(), std::string(13, '-').c_str(),
              std::string(10, '-').c_str());
  for (const Row& r : Rows()) {
    const std::string global = r.global_similarity == -2 ? "" : std::to_string(r.global_similarity);
    std::printf("| %-44s | %7d | %6d | %11d | %5d | %11.2e | %8s |\n", r.name.c_str(),
                r.observations, r.bundle_iterations, r.accelerated, r.plain, r.accel_final_gap,
                global.c_str());
  }
}

}  // namespace
}  // namespace sepadj

int main(int argc, char** argv) {
  sepadj::RegisterAll();
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  sepadj::PrintTable();
  return 0;
}
