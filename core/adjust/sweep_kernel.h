// The inner loop of the separate adjustment (separate_adjustment.h): a
// packed, vectorised copy of a network's observations and points, and the
// fused pass that does, per sweep, the intersection of every point, the
// accumulation of every pose-only camera's 6x6 resection system and phi.
//
// Why one fused pass. A sweep is intersection (cameras fixed) then
// resection (points fixed). The resection system of camera j sums terms of
// (camera j as it was before the resection, point i after its
// intersection); camera j does not change during the intersection and
// point i is final as soon as its own 3x3 block is solved. So right after
// solving point i, its observations' resection terms can be added to the
// cameras' accumulators: the resection needs no second pass over the
// observations, only a 6x6 solve per camera. And the residuals that the
// intersection of sweep k+1 computes first, at the point before its own
// update, are those of the state after sweep k (cameras are not touched
// until the resection), so phi of that state is their weighted sum plus the
// control terms: the pass that starts sweep k+1 also evaluates phi(x_k).
// The pass writes the updated points to a second buffer and Commit() makes
// them current, so that a driver that stops at phi(x_k) (converged, budget,
// Anderson safeguard) simply discards the speculative half-sweep. One pass
// touches every observation twice (at the old and at the new point), which
// is the least a fresh linearisation of both blocks needs.
//
// Layout (structure of arrays, built once by Build, why each choice):
//   * Points are packed in groups of kLanes (8 with AVX-512, 4 with AVX2,
//     1 otherwise) that are intersected together, one point per SIMD lane:
//     the 3x3 systems of a group are accumulated and solved lane-parallel,
//     with no horizontal reduction. Intersections of different points are
//     independent, so the order of the points is free; Build sorts them by
//     the set of cameras that see them, so that the points of a group share
//     cameras and few lanes idle (with full visibility no lane idles).
//   * A group's observations are *slots*, one per camera that sees any of
//     its points: kLanes observations of the same camera, so the camera's
//     parameters are broadcast, never gathered. Per slot, contiguous: u, v
//     (or, for a pinhole-like camera, the precomputed offsets below),
//     w_u, w_v (1 / sigma^2), each kLanes doubles; a bit mask says which
//     lanes hold an observation that is used (outlier removal clears bits:
//     nothing moves, no allocation).
//   * Point coordinates: kLanes x, then y, then z per group (two buffers,
//     current and next). Per-camera kernel constants (CameraParams): R as 9
//     doubles, t, and the model's parameters with the derived factors the
//     kernel needs, so that the inner loop has no branch on the model beyond
//     one switch per slot.
//   * Kernels are specialised per camera kind: kOpenCv (distortion
//     evaluated per observation), kPhotogrammetric (the model's correction
//     depends on the measured (u, v) only, and is evaluated per
//     observation only when its intrinsics are adjusted), kPinhole (no
//     distortion to evaluate with the pose: an OpenCV camera with zero
//     distortion, or a photogrammetric camera with fixed intrinsics, whose
//     correction is folded into per-observation offsets when the values are
//     loaded): r = a * (X / Z, Y / Z) + o.
//
// Solves. 3x3 point blocks and 6x6 pose blocks are solved in closed form
// (an unpivoted LDL^T: of the Jacobi-scaled block for the poses, as in the
// reference; of the block itself for the points, which is the same to
// rounding, an unpivoted LDL^T being invariant under diagonal scaling, and
// needs no square roots) when the block is clearly well conditioned;
// otherwise the exact reference solve (SolveBlock: pivoted Eigen LDLT and
// its pivot-ratio test) decides. The test: the reference accepts when
// min pivot > rcond * max pivot of the pivoted LDL^T of the scaled matrix
// S = D N D (unit diagonal). Every pivot of any symmetric LDL^T of an SPD
// matrix lies in [lambda_min(S), max diag(S)] and lambda_min(S) >=
// 1 / trace(S^-1), trace(S^-1) = sum_i n_ii (N^-1)_ii; so 1 / trace(S^-1)
// > 2 rcond (the 2 covers rounding, max diag(S) = 1 to the last bit)
// means the reference accepts, and the closed form is used. Results agree
// to rounding.
//
// Rounding: sums are taken in another order than the reference's and FMAs
// are used, so results agree with the straightforward implementation to
// rounding (~1e-15 relative per sweep for well-conditioned blocks), not
// bitwise. Real-time safe: no allocation after Build.
#pragma once

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <new>
#include <span>
#include <vector>

#include "core/camera/camera_model.h"
#include "core/geometry/rigid.h"
#include "core/network/network.h"

namespace sepadj::sweep {

#if defined(SEPADJ_COUNT_OPS)
// bench/kernel_op_count: the kernels over a plain C++ vector type that counts
// every vector operation (OpCounts below), with the AVX-512 build's 8 lanes.
inline constexpr int kLanes = 8;
#elif defined(__AVX512F__) && !defined(SEPADJ_YMM)
// (SEPADJ_YMM: the 4-lane AVX2 kernels in an AVX-512 build, i.e. with 32
// vector registers; an experiment of bench/README.md, no preset.)
inline constexpr int kLanes = 8;
#elif defined(__AVX2__) && defined(__FMA__)
inline constexpr int kLanes = 4;
#else
inline constexpr int kLanes = 1;
#endif
using LaneBits = uint32_t;  // bit l: lane l

#if defined(SEPADJ_COUNT_OPS)
// Vector operations of the kernels since the last reset (one per kLanes
// doubles, as one instruction of the AVX-512 build): multiplies and fused
// multiply-adds (the FMA pipes), additions, subtractions and negations,
// divisions, square roots, loads, broadcasts, stores, and the rest (compares,
// selects, abs, max, horizontal sums).
struct OpCounts {
  long fma = 0, mul = 0, add = 0, div = 0, sqrt = 0, load = 0, broadcast = 0, store = 0, other = 0;
};
OpCounts& Ops();
#endif

// Storage of the packed arrays: 64-byte aligned, so that no vector load or
// store of the kernels splits a cache line (every block in them is a
// multiple of kLanes doubles).
template <class T>
struct CacheLineAllocator {
  using value_type = T;
  static constexpr std::align_val_t kAlignment{64};
  CacheLineAllocator() = default;
  template <class U>
  CacheLineAllocator(const CacheLineAllocator<U>&) {}  // NOLINT: allocator rebind
  T* allocate(std::size_t n) { return static_cast<T*>(::operator new(n * sizeof(T), kAlignment)); }
  void deallocate(T* p, std::size_t) { ::operator delete(p, kAlignment); }
  bool operator==(const CacheLineAllocator&) const { return true; }
};
template <class T>
using AlignedVector = std::vector<T, CacheLineAllocator<T>>;

// The exact block solve of the reference implementation: solves the
// symmetric positive (semi-)definite system n * x = -g after Jacobi scaling;
// returns false when the scaled matrix's reciprocal condition (estimated
// from the pivoted LDLT pivots) is below `min_rcond`.
template <class Matrix, class Vector>
bool SolveBlock(const Matrix& n, const Vector& g, double min_rcond, Vector* x) {
  Vector d = n.diagonal();
  for (int i = 0; i < d.size(); ++i) {
    if (!(d[i] > 0) || !std::isfinite(d[i])) return false;
    d[i] = 1.0 / std::sqrt(d[i]);
  }
  const Matrix scaled = d.asDiagonal() * n * d.asDiagonal();
  Eigen::LDLT<Matrix> ldlt(scaled);
  if (ldlt.info() != Eigen::Success) return false;
  const auto pivots = ldlt.vectorD();
  const double lo = pivots.minCoeff(), hi = pivots.maxCoeff();
  if (!(lo > min_rcond * hi)) return false;
  *x = -(d.asDiagonal() * ldlt.solve(d.asDiagonal() * g));
  return x->allFinite();
}

// The inverse of a block that SolveBlock accepted (reference).
template <class Matrix>
Matrix InverseBlock(const Matrix& n) {
  Eigen::Matrix<double, Matrix::RowsAtCompileTime, 1, 0, Matrix::MaxRowsAtCompileTime, 1> d =
      n.diagonal().cwiseSqrt().cwiseInverse();
  const Matrix scaled = d.asDiagonal() * n * d.asDiagonal();
  Eigen::LDLT<Matrix> ldlt(scaled);
  Matrix identity = Matrix::Identity(n.rows(), n.cols());
  return d.asDiagonal() * ldlt.solve(identity) * d.asDiagonal();
}

// Closed-form counterpart of SolveBlock for a fixed size N (n full,
// symmetric): true with x set when the block is clearly well conditioned
// (see the header), false when the exact SolveBlock must decide.
template <int N>
bool SolveBlockFast(const Eigen::Matrix<double, N, N>& n, const Eigen::Matrix<double, N, 1>& g,
                    double min_rcond, Eigen::Matrix<double, N, 1>* x);

// Closed-form inverse of a block that SolveBlock accepted (as InverseBlock);
// false when the unpivoted factorisation breaks down (use InverseBlock).
template <int N>
bool InverseBlockFast(const Eigen::Matrix<double, N, N>& n, Eigen::Matrix<double, N, N>* inverse);

// Anderson acceleration's small least-squares system in one pass over its
// state (n doubles): with d_q = mu .* (f[q] - f[q + 1]) for q < m and
// e = mu .* f[0], gram(p, q) = d_p . d_q (m x m, column-major, leading
// dimension ld, both triangles) and rhs(p) = d_p . e; 1 <= m <= 16.
void AndersonSystem(const double* const* f, int m, const double* mu, int n, double* gram, int ld,
                    double* rhs);
// Anderson's extrapolation in one pass: out = g - sum_q gamma[q] (c[q] -
// c[q + 1]) (q < m, the columns newest first; the difference form, whose
// small differences of nearby iterates are exact); false when a result is
// not finite.
bool AndersonCombine(const double* g, const double* const* c, const double* gamma, int m, int n,
                     double* out);

enum class CameraKind : uint8_t { kPinhole, kOpenCv, kOpenCvAdjusted, kPhotogrammetric };

// kPinhole when nothing of the model has to be evaluated with the pose (see
// the header); `intrinsics_adjusted`: own or shared intrinsics are unknowns.
CameraKind ChooseKind(const Intrinsics& k, bool intrinsics_adjusted);

// Per-camera constants of the kernels (see the .cc for the meaning of k[]).
struct alignas(64) CameraParams {
  double r[9] = {};  // cam_from_world rotation, row-major
  double t[3] = {};
  double k[24] = {};
  CameraKind kind = CameraKind::kOpenCv;
  bool accumulate = false;  // pose-only block: resection system from the pass
};
void MakeCameraParams(const Rigid3& cam_from_world, const Intrinsics& intrinsics, CameraKind kind,
                      bool accumulate, CameraParams* params);

// Per camera accumulator of the pass: the 21 entries of the upper triangle of
// the 6x6 normal matrix (row-major), then the 6 of the gradient, kLanes
// doubles each (summed over lanes by CameraSystem).
inline constexpr int kCameraAccumulators = 27;

struct PassOptions {
  double min_reciprocal_condition = 1e-12;
  bool write_metric = false;  // sqrt of the point blocks' diagonal (Anderson)
  // false: the caller will not continue (its last allowed iteration), so
  // the pass only evaluates (phi, residuals, normal matrices, the staged
  // points), without the resection systems.
  bool stage_resection = true;
};

struct PassResult {
  double phi = 0;             // at the current state (before the pass's updates)
  double max_correction = 0;  // largest |dx| of the intersection
};

class PackedNetwork {
 public:
  // Builds the layout for `network`'s structure (and the observations'
  // sigma_px, which LoadValues refreshes). `point_adjusted_mask[i]` bit a:
  // coordinate a of point i is an unknown. Points with `pack_first[i]` set
  // (empty: none) go before the others seen by the same cameras, so that
  // they share groups: the similarity correction's held points (control),
  // whose system then visits few groups instead of one per control point.
  // Allocates.
  void Build(const Network& network, std::span<const unsigned char> point_adjusted_mask,
             std::span<const unsigned char> pack_first = {});

  // Loads the values of a solve: point coordinates, control values, image
  // coordinates (through the cameras' kinds in `cameras`, parallel to
  // network.cameras), all observations used, no point flagged.
  void LoadValues(const Network& network, std::span<const CameraParams> cameras);
  // Drops an observation from the pass (outlier removal).
  void SetUnused(int observation);

  // The fused pass (see the header) from the current points; the updated
  // points, flags and ray counts go to the next buffer, the resection systems
  // of the cameras with `accumulate` to their accumulators. Also keeps, for
  // the state it starts from, each observation's residual and whether it was
  // in front of its camera, and each point's 3x3 normal matrix (after the
  // control and fixed-coordinate terms).
  PassResult Pass(std::span<const CameraParams> cameras, const PassOptions& options);
  // Makes the next buffer current.
  void Commit() { current_ ^= 1; }
  // The decrease of phi that the Gauss-Newton model of the last pass
  // predicts for its staged intersection: sum over the points of
  // dx^T U dx (dx = staged - current, U the pass's 3x3 normal matrix).
  double StagedIntersectionDecrease() const;
  // Accumulates the resection systems of the cameras with `accumulate` at
  // the current points (for the covariances, and the accelerated method's
  // resection first), like the pass does at the new; `staged`: at the
  // points the last pass staged (what the pass itself left there).
  void AccumulateCameraSystems(std::span<const CameraParams> cameras, bool staged = false);
  // Camera j's accumulated system: n (6x6, full) and g.
  void CameraSystem(int camera, Eigen::Matrix<double, 6, 6>* n,
                    Eigen::Matrix<double, 6, 1>* g) const;
  // The systems of up to kLanes cameras at once, one camera per lane: their
  // diagonals, and where the closed form accepts the block (the returned
  // bits), the solutions delta = -n^-1 g. Lanes it does not accept are for
  // the exact SolveBlock (CameraSystem). Real-time safe.
  LaneBits SolveCameraSystems(const int* cameras, int count, double min_reciprocal_condition,
                              double (*delta)[kLanes], double (*diagonal)[kLanes]) const;

  // The similarity correction (separate_adjustment.cc SimilarityCorrection)
  // at the current points and `cameras`. A common similarity S (dT, dw,
  // dlambda about `centre`) moves coordinate a of point i when bit a of
  // similarity_mask[i] (SetSimilarityMask) is set, and every camera with
  // camera_moves[j]; an observation's scaled residual then changes by
  // A' H_rel s, A' = d r' / d X_world, H = [I, -[X - centre]_x, X - centre]
  // with the rows of the coordinates that move relative to its camera. The
  // sums over the used observations in front of their cameras of
  // H_rel^T A'^T A' H_rel and H_rel^T A'^T r' (control terms left out: the
  // caller adds them), per point from two split 3x3 sums (cameras that move
  // and cameras that do not), lane-parallel. Real-time safe.
  void SetSimilarityMask(std::span<const unsigned char> similarity_mask);  // allocates
  void SimilaritySystem(std::span<const CameraParams> cameras,
                        std::span<const unsigned char> camera_moves, const Eigen::Vector3d& centre,
                        Eigen::Matrix<double, 7, 7>* n, Eigen::Matrix<double, 7, 1>* b);

  // All points at once, in packed order (for drivers that treat the points
  // as one vector: Anderson, the similarity correction; no per-point
  // indirection). The current coordinates, PointStateSize() doubles: per
  // group kLanes x, then y, then z; lanes without a point hold 0.
  int PointStateSize() const { return n_groups_ * 3 * kLanes; }
  const double* PointState() const { return xyz_[current_].data(); }
  // The last pass's sqrt(max(U_aa, 0)) in the same order (1 where no pass
  // wrote it).
  const double* PointMetrics() const { return metric_.data(); }
  // Sets the unknown coordinates from x (same order); the others are left.
  void SetPointState(const double* x);
  // The sum of the current points' coordinates.
  Eigen::Vector3d PointSum() const;
  // X -> a X + t for the coordinates that move with the similarity
  // (SetSimilarityMask); returns the largest |change|.
  double TransformSimilarityPoints(const Eigen::Matrix3d& a, const Eigen::Vector3d& t);

  // Current point values, by point index.
  Eigen::Vector3d PointXyz(int point) const {
    const int p = pos_of_point_[point];
    const double* b = Block(xyz_[current_], p);
    return {b[0], b[kLanes], b[2 * kLanes]};
  }
  void SetPointCoordinate(int point, int axis, double value) {
    const int p = pos_of_point_[point];
    Block(xyz_[current_], p)[axis * kLanes] = value;
  }
  bool PointFlagged(int point) const {
    const int p = pos_of_point_[point];
    return (flags_[current_][p / kLanes] >> (p % kLanes)) & 1u;
  }
  int PointRays(int point) const { return static_cast<int>(rays_[current_][pos_of_point_[point]]); }
  // From the last pass: sqrt(max(U_aa, 0)), and the 3x3 normal matrix.
  double PointMetric(int point, int axis) const {
    const int p = pos_of_point_[point];
    return Block(metric_, p)[axis * kLanes];
  }
  Eigen::Matrix3d PointNormal(int point) const;
  // From the last pass: the observation's residual and whether its point was
  // in front of the camera (when not, the residual is not defined).
  bool ObservationInFront(int observation) const {
    const int p = obs_pos_[observation];
    return !((slot_behind_[p / kLanes] >> (p % kLanes)) & 1u);
  }
  // r / sigma (sigma_px as LoadValues saw it).
  Eigen::Vector2d ObservationScaledResidual(int observation) const {
    const int p = obs_pos_[observation];
    const double* r = residual_.data() + (p / kLanes) * 2 * kLanes + p % kLanes;
    return {r[0], r[kLanes]};
  }
  // Inverts the 3x3 normal matrices of the last pass (closed form,
  // lane-parallel); then PointNormalInverse gives U^-1 of a point, or false
  // when the closed form broke down (use InverseBlock on PointNormal).
  void InvertPointNormals();
  bool PointNormalInverse(int point, Eigen::Matrix3d* inverse) const;

 private:
  struct Group {
    int slots_begin = 0, slots_end = 0;
    LaneBits present = 0;            // lanes that hold a point
    LaneBits update = 0;             // lanes whose point has an unknown coordinate
    LaneBits free[3] = {};           // lanes whose coordinate a is an unknown
    LaneBits weighted[3] = {};       // lanes whose coordinate a is weighted control
    int control = -1;                // offset into control_ (9 kLanes doubles), -1: none
    bool fixed_coordinates = false;  // some adjusted lane has a fixed coordinate
  };
  // The resection terms of a group's points (x, y, z: kLanes each), flagged
  // lanes left out, into the accumulators of the cameras with `accumulate`.
  void ResectGroup(const Group& group, std::span<const CameraParams> cameras, const double* x,
                   const double* y, const double* z, LaneBits flagged);
  static double* Block(AlignedVector<double>& v, int pos) {
    return v.data() + (pos / kLanes) * 3 * kLanes + pos % kLanes;
  }
  static const double* Block(const AlignedVector<double>& v, int pos) {
    return v.data() + (pos / kLanes) * 3 * kLanes + pos % kLanes;
  }

  int n_groups_ = 0;
  int n_cameras_ = 0;
  std::vector<Group> groups_;
  std::vector<int> slot_camera_;
  std::vector<LaneBits> slot_present_, slot_used_, slot_behind_;
  AlignedVector<double> slot_data_;  // per slot: f_u, f_v, 1/sigma_u, 1/sigma_v (kLanes each)
  AlignedVector<double> residual_;   // per slot: r_u/sigma_u, r_v/sigma_v (kLanes each)
  AlignedVector<double> control_;    // per control group: w[3], 1/sigma[3], xyz_c[3]
  AlignedVector<double> xyz_[2];     // per group: x, y, z (kLanes each)
  std::vector<LaneBits> flags_[2];
  AlignedVector<double> rays_[2];         // per pos
  AlignedVector<double> metric_;          // per group: 3 x kLanes
  AlignedVector<double> normal_;          // per group: u00 u01 u02 u11 u12 u22 (kLanes each)
  AlignedVector<double> normal_inverse_;  // the same layout (InvertPointNormals)
  std::vector<LaneBits> inverse_ok_;
  AlignedVector<double> accumulators_;  // per camera: kCameraAccumulators x kLanes
  // Per group and axis: lanes whose coordinate moves with the similarity
  // (SetSimilarityMask); per group: lanes with some coordinate that moves /
  // that does not.
  std::vector<LaneBits> similarity_moves_, similarity_any_moving_, similarity_any_held_;
  AlignedVector<double> similarity_acc_;  // 35 x kLanes: 7x7 upper triangle, then b
  std::vector<int> pos_of_point_, point_of_pos_, obs_pos_, obs_point_pos_;
  AlignedVector<double> rays_used_;  // per pos: used observations of the point
  int current_ = 0;
};

}  // namespace sepadj::sweep
