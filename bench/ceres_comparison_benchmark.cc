// Time to the same final phi: Ceres Solver 2.1 against the accelerated
// separate adjustment, same problem, same start, same gauge, single thread.
//
// BM_CeresVsSepadj/<model>/<datum>/<cameras>x<points>/<start>/<ceres solver>
//
// Problem: a simulated network (SimulateNetwork defaults, convergent layout
// for 4 cameras, ring for more, seed 1; intrinsics known, not adjusted). The
// Ceres problem is built from the sepadj Network the way users write it:
//   - one autodiff residual block (2 residuals) per image observation, a
//     templated functor of the observation's camera model with the spec's
//     residual formulas (shared/spec/network-format.md): opencv
//     r = uv_obs - project(X_cam); photogrammetric
//     r = ((-c Xi/Zi) - (x + dx)) / sx, ((-c Yi/Zi) - (y + dy)) / sy with
//     (Xi, Yi, Zi) = diag(1, -1, -1) X_cam and x + dx, y + dy from the
//     measured uv (constants of the observation, computed once in the
//     functor's constructor);
//   - residuals scaled by 1 / sigma_px (the weight), so phi = 2 * cost;
//   - parameter blocks: per camera a 6-vector [rotation vector, t] with
//     X_cam = AngleAxisRotatePoint(w, X) + t, per point a 3-vector;
//   - datum: fixed control points and fixed cameras are constant parameter
//     blocks (SetParameterBlockConstant); a weighted control point gets a
//     3-residual prior block (X - X_c) / sigma.
// The free network has no Ceres equivalent without choosing a gauge (Ceres
// has no inner constraints), so it is not compared; the fixed-cameras datum
// is the comparison with a gauge held by cameras.
//
// Common optimum phi_opt: the bundle adjustment's phi (Method::kBundle,
// phi_tolerance 1e-14). Before timing, the benchmark aborts unless
//   - 2 * Ceres cost at the start equals sepadj's ComputePhi (rel. 1e-9),
//   - Ceres run to its own convergence (tight tolerances) ends at phi within
//     1e-6 of phi_opt, and sepadj's ComputePhi of Ceres' solution agrees with
//     Ceres' 2 * cost (rel. 1e-9).
// Either failing means the cost functions disagree.
//
// Timed, both to phi <= phi_opt * (1 + 1e-6):
//   Ceres   ceres::Solve() on the prebuilt Problem, LM (defaults), the given
//           linear solver, num_threads 1, function/gradient/parameter
//           tolerance 1e-16, stopped by an IterationCallback as soon as
//           2 * cost <= target. Parameter reset before each solve not timed.
//           ceres_us counts the whole Solve() call (its preprocessing is
//           part of every solve a user makes); ceres_minimizer_us only
//           Summary::minimizer_time_in_seconds.
//   sepadj  SeparateAdjuster (accelerated) prepared once, Solve() with
//           max_iterations = the first sweep count that reaches the target
//           (from the history of one untimed solve), phi_tolerance 0, no
//           covariance. Network copy before each solve not timed.
// Counters (medians over the samples of this run): ceres_us, sepadj_us,
// ratio = ceres_us / sepadj_us (wall), ceres_minimizer_us, ratio_minimizer,
// ceres_cpu_us, sepadj_cpu_us, ratio_cpu (thread CPU time of the same
// solves: less disturbed by other load), ceres_iterations, sepadj_sweeps,
// observations. The benchmark's Time
// column is Ceres' (manual time); read the counters.
//
// Starts: cold = the "cold" preset; warm = the real-time pipeline: frame A
// (the cold network) solved to its optimum, the true targets (not control
// points) and adjustable cameras moved by the "warm" preset's motion,
// re-imaged with fresh noise; the start is frame A's solution (the same
// construction as convergence_benchmark.cc).
//
//   cmake --build build/bench -j2 --target ceres_comparison_benchmark
//   build/bench/bench/ceres_comparison_benchmark                        # all
//   build/bench/bench/ceres_comparison_benchmark --benchmark_filter=4x100
#include <benchmark/benchmark.h>
#include <ceres/ceres.h>
#include <ceres/rotation.h>
#include <link.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <tuple>
#include <vector>

#include "core/adjust/adjustment.h"
#include "core/adjust/separate_adjustment.h"
#include "core/geometry/rotation.h"
#include "core/sim/network_sim.h"

namespace sepadj {
namespace {

constexpr double kGap = 1e-6;
constexpr int kAcceleratedCap = 500;

[[noreturn]] void Fail(const std::string& what) {
  std::fprintf(stderr, "ceres_comparison_benchmark: %s\n", what.c_str());
  std::abort();
}

double RelativeDifference(double a, double b) { return std::abs(a - b) / std::abs(b); }

// Debian's CMake package imports libceres.a, compiled for baseline x86-64
// (Eigen aligns to 16 bytes). Linked statically into our -march=x86-64-v3
// build (32 bytes), the linker merges the two sets of Eigen template
// instantiations (one definition rule violated): Ceres then frees memory
// that our Eigen allocated with a different alignment scheme ("double free
// or corruption" in Eigen's sparse Cholesky) or computes with mismatched
// kernels. The shared libceres.so keeps its Eigen symbols hidden, so it is
// safe. See bench/README.md for the link flag.
bool SharedCeresLoaded() {
  bool found = false;
  dl_iterate_phdr(
      [](dl_phdr_info* info, size_t, void* data) {
        if (info->dlpi_name != nullptr && std::strstr(info->dlpi_name, "libceres.so") != nullptr) {
          *static_cast<bool*>(data) = true;
        }
        return 0;
      },
      &found);
  return found;
}

void CheckCeresLink() {
  if (EIGEN_MAX_ALIGN_BYTES <= 16 || SharedCeresLoaded()) return;
  if (const char* allow = std::getenv("SEPADJ_ALLOW_STATIC_CERES"); allow && *allow == '1') return;
  Fail("Ceres is linked statically into a build with EIGEN_MAX_ALIGN_BYTES = " +
       std::to_string(EIGEN_MAX_ALIGN_BYTES) +
       ": its Eigen instantiations clash with ours (ODR). Link libceres.so "
       "(bench/README.md), or set SEPADJ_ALLOW_STATIC_CERES=1 if your Ceres was "
       "built with the same flags.");
}

// --- Cost functions, as a Ceres user writes them ------------------------------

// opencv model: r = uv_obs - (fx xd + cx, fy yd + cy), scaled by 1/sigma.
struct OpenCvReprojection {
  OpenCvReprojection(const Intrinsics& k, const Observation& obs) : uv(obs.uv) {
    using namespace opencv_index;
    fx = k[kFx], fy = k[kFy], cx = k[kCx], cy = k[kCy];
    k1 = k[kK1], k2 = k[kK2], k3 = k[kK3], p1 = k[kP1], p2 = k[kP2];
    wu = 1.0 / obs.sigma_px[0], wv = 1.0 / obs.sigma_px[1];
  }

  template <typename T>
  bool operator()(const T* camera, const T* point, T* residual) const {
    T p[3];
    ceres::AngleAxisRotatePoint(camera, point, p);
    p[0] += camera[3];
    p[1] += camera[4];
    p[2] += camera[5];
    if (!(p[2] > T(0))) return false;
    const T x = p[0] / p[2], y = p[1] / p[2];
    const T r2 = x * x + y * y;
    const T radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    const T xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
    const T yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
    residual[0] = (uv[0] - (fx * xd + cx)) * wu;
    residual[1] = (uv[1] - (fy * yd + cy)) * wv;
    return true;
  }

  Eigen::Vector2d uv;
  double fx, fy, cx, cy, k1, k2, k3, p1, p2, wu, wv;
};

// photogrammetric model: the corrected measured image coordinates x + dx,
// y + dy depend only on the observation and the (known) intrinsics.
struct PhotogrammetricCollinearity {
  PhotogrammetricCollinearity(const Intrinsics& k, const Observation& obs) {
    using namespace photogrammetric_index;
    sx = k.pixel_size_mm[0], sy = k.pixel_size_mm[1], c = k[kC];
    const double x = obs.uv[0] * sx - k[kXp];
    const double y = -(obs.uv[1] * sy - k[kYp]);
    const double r2 = x * x + y * y;
    const double radial = k[kK1] * r2 + k[kK2] * r2 * r2 + k[kK3] * r2 * r2 * r2;
    const double dx =
        x * radial + k[kP1] * (r2 + 2 * x * x) + 2 * k[kP2] * x * y + k[kB1] * x + k[kB2] * y;
    const double dy = y * radial + 2 * k[kP1] * x * y + k[kP2] * (r2 + 2 * y * y);
    x_corrected = x + dx;
    y_corrected = y + dy;
    wu = 1.0 / obs.sigma_px[0], wv = 1.0 / obs.sigma_px[1];
  }

  template <typename T>
  bool operator()(const T* camera, const T* point, T* residual) const {
    T p[3];
    ceres::AngleAxisRotatePoint(camera, point, p);
    // Image space: (Xi, Yi, Zi) = diag(1, -1, -1) * X_cam (R = diag(1,-1,-1) M).
    const T xi = p[0] + camera[3];
    const T yi = -(p[1] + camera[4]);
    const T zi = -(p[2] + camera[5]);
    if (!(zi < T(0))) return false;
    residual[0] = ((-c * xi / zi) - x_corrected) / sx * wu;
    residual[1] = ((-c * yi / zi) - y_corrected) / sy * wv;
    return true;
  }

  double sx, sy, c, x_corrected, y_corrected, wu, wv;
};

// Weighted control coordinate: (X - X_c) / sigma.
struct ControlPrior {
  ControlPrior(const Eigen::Vector3d& xyz, const Eigen::Vector3d& sigma)
      : control(xyz), weight(sigma.cwiseInverse()) {}
  template <typename T>
  bool operator()(const T* point, T* residual) const {
    for (int a = 0; a < 3; ++a) residual[a] = (point[a] - control[a]) * weight[a];
    return true;
  }
  Eigen::Vector3d control, weight;
};

// A ceres::Problem over parameter arrays that mirror a Network.
class CeresNetwork {
 public:
  explicit CeresNetwork(const Network& network)
      : cameras_(network.cameras.size()), points_(network.points.size()) {
    ceres::Problem::Options options;
    problem_ = std::make_unique<ceres::Problem>(options);
    Load(network);
    for (const Observation& obs : network.observations) {
      const Camera& cam = network.cameras[obs.camera];
      ceres::CostFunction* cost;
      if (cam.intrinsics.model == CameraModel::kOpenCv) {
        cost = new ceres::AutoDiffCostFunction<OpenCvReprojection, 2, 6, 3>(
            new OpenCvReprojection(cam.intrinsics, obs));
      } else {
        cost = new ceres::AutoDiffCostFunction<PhotogrammetricCollinearity, 2, 6, 3>(
            new PhotogrammetricCollinearity(cam.intrinsics, obs));
      }
      problem_->AddResidualBlock(cost, nullptr, cameras_[obs.camera].data(),
                                 points_[obs.point].data());
    }
    for (size_t j = 0; j < network.cameras.size(); ++j) {
      if (network.cameras[j].fixed) problem_->SetParameterBlockConstant(cameras_[j].data());
    }
    for (size_t i = 0; i < network.points.size(); ++i) {
      const Point& p = network.points[i];
      if (!p.is_control) continue;
      if (p.control.AllFixed()) {
        problem_->SetParameterBlockConstant(points_[i].data());
      } else {
        if ((p.control.sigma.array() == 0).any()) Fail("partly fixed control not supported");
        problem_->AddResidualBlock(new ceres::AutoDiffCostFunction<ControlPrior, 3, 3>(
                                       new ControlPrior(p.control.xyz, p.control.sigma)),
                                   nullptr, points_[i].data());
      }
    }
  }

  void Load(const Network& network) {
    for (size_t j = 0; j < network.cameras.size(); ++j) {
      const Rigid3& pose = network.cameras[j].cam_from_world;
      const Eigen::Vector3d w = VectorFromRotation(pose.rotation);
      cameras_[j] = {
          w[0], w[1], w[2], pose.translation[0], pose.translation[1], pose.translation[2]};
    }
    for (size_t i = 0; i < network.points.size(); ++i) {
      const Eigen::Vector3d& x = network.points[i].xyz;
      points_[i] = {x[0], x[1], x[2]};
    }
  }

  void Store(Network* network) const {
    for (size_t j = 0; j < network->cameras.size(); ++j) {
      const auto& c = cameras_[j];
      Rigid3& pose = network->cameras[j].cam_from_world;
      pose.rotation = RotationFromVector(Eigen::Vector3d(c[0], c[1], c[2]));
      pose.translation = Eigen::Vector3d(c[3], c[4], c[5]);
    }
    for (size_t i = 0; i < network->points.size(); ++i) {
      network->points[i].xyz = Eigen::Vector3d(points_[i][0], points_[i][1], points_[i][2]);
    }
  }

  double Phi() {
    double cost = 0;
    ceres::Problem::EvaluateOptions options;
    options.num_threads = 1;
    problem_->Evaluate(options, &cost, nullptr, nullptr, nullptr);
    return 2.0 * cost;
  }

  ceres::Problem* problem() { return problem_.get(); }

 private:
  std::vector<std::array<double, 6>> cameras_;
  std::vector<std::array<double, 3>> points_;
  std::unique_ptr<ceres::Problem> problem_;
};

// Stops Ceres as soon as phi = 2 * cost reaches the target.
class StopAtPhi : public ceres::IterationCallback {
 public:
  explicit StopAtPhi(double target_phi) : target_phi_(target_phi) {}
  ceres::CallbackReturnType operator()(const ceres::IterationSummary& s) override {
    return 2.0 * s.cost <= target_phi_ ? ceres::SOLVER_TERMINATE_SUCCESSFULLY
                                       : ceres::SOLVER_CONTINUE;
  }

 private:
  double target_phi_;
};

struct CeresConfig {
  const char* name;
  ceres::LinearSolverType linear_solver;
  ceres::SparseLinearAlgebraLibraryType sparse_library;
};

ceres::Solver::Options SolverOptions(const CeresConfig& config) {
  ceres::Solver::Options o;
  o.linear_solver_type = config.linear_solver;
  o.sparse_linear_algebra_library_type = config.sparse_library;
  o.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
  o.num_threads = 1;
  o.function_tolerance = 1e-16;
  o.gradient_tolerance = 1e-16;
  o.parameter_tolerance = 1e-16;
  o.max_num_iterations = 500;
  o.logging_type = ceres::SILENT;
  o.minimizer_progress_to_stdout = false;
  return o;
}

// --- Networks and frames (the same construction as convergence_benchmark) ----

struct CaseKey {
  CameraModel model = CameraModel::kOpenCv;
  SimDatum datum = SimDatum::kFixedControl;
  int cameras = 4;
  int points = 100;
  auto operator<=>(const CaseKey&) const = default;
};

SimOptions MakeSimOptions(const CaseKey& key, const char* preset) {
  SimOptions o;
  o.cameras = key.cameras;
  o.points = key.points;
  o.datum = key.datum;
  o.model = key.model;
  o.layout = key.cameras <= 4 ? SimLayout::kConvergent : SimLayout::kRing;
  if (!ApplyStartPreset(preset, &o).ok()) Fail("bad preset");
  return o;
}

double SolveToOptimum(Network* network) {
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
    Fail("bundle adjustment: numerical failure");
  }
  return solution->summary.phi;
}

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

struct Problem {
  Network start;
  double phi_opt = 0;
  int sepadj_sweeps = 0;  // accelerated sweeps to within kGap
};

struct CaseData {
  Problem cold, warm;
};

AdjustmentOptions SepadjOptions(int max_iterations) {
  AdjustmentOptions o;
  o.method = Method::kAccelerated;
  o.max_iterations = max_iterations;
  o.phi_tolerance = 0;
  o.compute_covariance = false;
  return o;
}

int SweepsToGap(const Problem& problem) {
  Network net = problem.start;
  Solution solution;
  if (!SeparateAdjust(&net, SepadjOptions(kAcceleratedCap), &solution).ok()) {
    Fail("sepadj: prepare failed");
  }
  const auto& history = solution.summary.history;
  for (size_t k = 0; k < history.size(); ++k) {
    if (history[k].phi <= problem.phi_opt * (1 + kGap)) return static_cast<int>(k) + 1;
  }
  Fail("sepadj accelerated does not reach 1e-6 of phi_opt within " +
       std::to_string(kAcceleratedCap) + " sweeps");
}

const CaseData& GetCase(const CaseKey& key) {
  static std::map<CaseKey, std::unique_ptr<CaseData>> cache;
  auto& slot = cache[key];
  if (slot) return *slot;
  slot = std::make_unique<CaseData>();
  const SimOptions options = MakeSimOptions(key, "cold");
  auto sim = SimulateNetwork(options);
  if (!sim.ok()) Fail(sim.error().message);
  slot->cold.start = sim->network;
  Network solved_a = sim->network;
  slot->cold.phi_opt = SolveToOptimum(&solved_a);
  slot->warm.start = NextFrame(*sim, options, solved_a, /*seed=*/1001);
  Network solved_b = slot->warm.start;
  slot->warm.phi_opt = SolveToOptimum(&solved_b);
  slot->cold.sepadj_sweeps = SweepsToGap(slot->cold);
  slot->warm.sepadj_sweeps = SweepsToGap(slot->warm);
  return *slot;
}

// Aborts unless Ceres' cost and sepadj's phi agree (see the header).
void CheckAgreement(const Problem& problem, const CeresConfig& config, CeresNetwork* ceres_net) {
  ceres_net->Load(problem.start);
  const double phi_start = ComputePhi(problem.start, nullptr);
  const double ceres_start = ceres_net->Phi();
  if (RelativeDifference(ceres_start, phi_start) > 1e-9) {
    Fail("cost functions disagree at the start: ceres " + std::to_string(ceres_start) +
         ", sepadj " + std::to_string(phi_start));
  }
  ceres::Solver::Summary summary;
  ceres::Solve(SolverOptions(config), ceres_net->problem(), &summary);
  const double ceres_final = 2.0 * summary.final_cost;
  Network solved = problem.start;
  ceres_net->Store(&solved);
  const double sepadj_of_ceres = ComputePhi(solved, nullptr);
  if (RelativeDifference(sepadj_of_ceres, ceres_final) > 1e-9) {
    Fail("cost functions disagree at Ceres' solution: ceres " + std::to_string(ceres_final) +
         ", sepadj " + std::to_string(sepadj_of_ceres));
  }
  if (RelativeDifference(ceres_final, problem.phi_opt) > kGap) {
    Fail("Ceres' optimum " + std::to_string(ceres_final) + " differs from the bundle's " +
         std::to_string(problem.phi_opt) + " (" + summary.BriefReport() + ")");
  }
}

// Thread CPU time: less disturbed than wall time by other load on a shared
// machine (both solvers run single-threaded in this thread).
double ThreadCpuSeconds() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

double Median(std::vector<double> v) {
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

void BM_CeresVsSepadj(benchmark::State& state, CaseKey key, bool warm, CeresConfig config) {
  const CaseData& data = GetCase(key);
  const Problem& problem = warm ? data.warm : data.cold;
  const double target = problem.phi_opt * (1 + kGap);
  CeresNetwork ceres_net(problem.start);
  CheckAgreement(problem, config, &ceres_net);

  StopAtPhi stop(target);
  ceres::Solver::Options ceres_options = SolverOptions(config);
  ceres_options.callbacks.push_back(&stop);

  SeparateAdjuster adjuster(SepadjOptions(problem.sepadj_sweeps));
  Network net = problem.start;
  if (!adjuster.Prepare(net).ok()) Fail("sepadj: prepare failed");
  const int sepadj_per_iteration = key.points <= 100 ? 20 : 5;

  std::vector<double> ceres_us, minimizer_us, sepadj_us, ceres_cpu_us, sepadj_cpu_us;
  int ceres_iterations = 0;
  bool ceres_reached = true;
  for (auto _ : state) {
    ceres_net.Load(problem.start);
    ceres::Solver::Summary summary;
    const double c0 = ThreadCpuSeconds();
    const auto t0 = std::chrono::steady_clock::now();
    ceres::Solve(ceres_options, ceres_net.problem(), &summary);
    const auto t1 = std::chrono::steady_clock::now();
    ceres_cpu_us.push_back((ThreadCpuSeconds() - c0) * 1e6);
    const double seconds = std::chrono::duration<double>(t1 - t0).count();
    state.SetIterationTime(seconds);
    ceres_us.push_back(seconds * 1e6);
    minimizer_us.push_back(summary.minimizer_time_in_seconds * 1e6);
    ceres_iterations = summary.num_successful_steps + summary.num_unsuccessful_steps;
    const double ceres_phi = 2.0 * summary.final_cost;
    ceres_reached = ceres_reached && ceres_phi <= target;

    double sepadj_phi = 0;
    for (int r = 0; r < sepadj_per_iteration; ++r) {
      net = problem.start;
      const double c1 = ThreadCpuSeconds();
      const auto s0 = std::chrono::steady_clock::now();
      const Solution& s = adjuster.Solve(&net);
      const auto s1 = std::chrono::steady_clock::now();
      sepadj_cpu_us.push_back((ThreadCpuSeconds() - c1) * 1e6);
      sepadj_us.push_back(std::chrono::duration<double>(s1 - s0).count() * 1e6);
      sepadj_phi = s.summary.phi;
    }
    if (!(sepadj_phi <= target)) Fail("sepadj did not reach the target phi");
    if (RelativeDifference(ceres_phi, sepadj_phi) > kGap) {
      Fail("final phi disagree: ceres " + std::to_string(ceres_phi) + ", sepadj " +
           std::to_string(sepadj_phi));
    }
  }
  const double c = Median(ceres_us), m = Median(minimizer_us), s = Median(sepadj_us);
  state.counters["ceres_us"] = c;
  state.counters["ceres_minimizer_us"] = m;
  state.counters["sepadj_us"] = s;
  state.counters["ratio"] = c / s;
  state.counters["ratio_minimizer"] = m / s;
  const double cc = Median(ceres_cpu_us), sc = Median(sepadj_cpu_us);
  state.counters["ceres_cpu_us"] = cc;
  state.counters["sepadj_cpu_us"] = sc;
  state.counters["ratio_cpu"] = cc / sc;
  state.counters["ceres_iterations"] = ceres_iterations;
  state.counters["ceres_reached"] = ceres_reached ? 1 : 0;
  state.counters["sepadj_sweeps"] = problem.sepadj_sweeps;
  state.counters["observations"] = static_cast<double>(problem.start.observations.size());
}

void RegisterAll() {
  // CX_SPARSE (also in Debian's build) is deprecated in 2.1 and left out.
  std::vector<CeresConfig> configs = {{"DENSE_SCHUR", ceres::DENSE_SCHUR, ceres::SUITE_SPARSE}};
  for (auto [name, library] : {std::pair{"SPARSE_SCHUR-SUITE_SPARSE", ceres::SUITE_SPARSE},
                               std::pair{"SPARSE_SCHUR-EIGEN_SPARSE", ceres::EIGEN_SPARSE}}) {
    if (ceres::IsSparseLinearAlgebraLibraryTypeAvailable(library)) {
      configs.push_back({name, ceres::SPARSE_SCHUR, library});
    }
  }
  struct Size {
    int cameras, points, iterations;
  };
  const Size sizes[] = {{4, 100, 30}, {8, 1000, 8}, {16, 5000, 3}};
  // The main grid: opencv, both gauge-equivalent datums, all sizes and
  // linear solvers; then weighted control and the photogrammetric model at
  // the smallest and the largest size with the dense and the first sparse
  // solver.
  std::vector<std::tuple<CaseKey, int, std::vector<CeresConfig>>> cases;
  for (SimDatum datum : {SimDatum::kFixedControl, SimDatum::kFixedCameras}) {
    for (const Size& size : sizes) {
      cases.push_back(
          {{CameraModel::kOpenCv, datum, size.cameras, size.points}, size.iterations, configs});
    }
  }
  const std::vector<CeresConfig> two(configs.begin(),
                                     configs.begin() + std::min<size_t>(2, configs.size()));
  for (const Size& size : {sizes[0], sizes[2]}) {
    cases.push_back({{CameraModel::kOpenCv, SimDatum::kWeightedControl, size.cameras, size.points},
                     size.iterations,
                     two});
    cases.push_back(
        {{CameraModel::kPhotogrammetric, SimDatum::kFixedControl, size.cameras, size.points},
         size.iterations,
         two});
  }
  for (const auto& [key, iterations, solver_configs] : cases) {
    for (bool warm : {false, true}) {
      for (const CeresConfig& config : solver_configs) {
        const std::string name = "BM_CeresVsSepadj/" + std::string(ModelName(key.model)) + "/" +
                                 std::string(DatumName(key.datum)) + "/" +
                                 std::to_string(key.cameras) + "x" + std::to_string(key.points) +
                                 (warm ? "/warm/" : "/cold/") + config.name;
        benchmark::RegisterBenchmark(name.c_str(), BM_CeresVsSepadj, key, warm, config)
            ->Iterations(iterations)
            ->UseManualTime()
            ->Unit(benchmark::kMillisecond);
      }
    }
  }
}

}  // namespace
}  // namespace sepadj

int main(int argc, char** argv) {
  sepadj::CheckCeresLink();
  sepadj::RegisterAll();
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
