// The fast path of the separate adjustment (sweep_kernel.h and the driver in
// separate_adjustment.cc) against the slow obvious reference: the
// straightforward implementation it replaced, kept below verbatim (renamed
// ReferenceAdjuster): one observation at a time through
// ObservationResidual, Eigen blocks, a separate residual pass for phi.
//
// Per-iteration states (k sweeps from the same start, k = 1..K), the phi
// history and every reported figure must agree to ~1e-12 relative on
// random networks: both camera models, with and without distortion,
// control points (fixed, weighted, partially fixed), fixed cameras,
// self-calibration (own intrinsics) and intrinsics groups, partial
// visibility, mixed kernels, duplicate observations, outlier rounds,
// degenerate blocks. Also: the closed-form 6x6 solve never accepts what
// the reference rejects, and Solve() does not allocate.
#include "core/adjust/sweep_kernel.h"

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/Eigenvalues>
#include <Eigen/QR>
#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <limits>
#include <map>
#include <random>
#include <span>
#include <string>
#include <vector>

#include "core/adjust/adjustment.h"
#include "core/adjust/pose_covariance.h"
#include "core/adjust/separate_adjustment.h"
#include "core/adjust/summary.h"
#include "core/common/result.h"
#include "core/geometry/rotation.h"
#include "core/network/network.h"
#include "core/sim/network_sim.h"
#include "tests/support/allocation_counter.h"

// ============================================================================
// Reference: the straightforward implementation (verbatim, renamed).
// ============================================================================

namespace sepadj::reference {

class ReferenceAdjuster {
 public:
  explicit ReferenceAdjuster(const AdjustmentOptions& options = {});

  // Options can change between solves (e.g. the budget); method must be
  // kSeparate or kAccelerated.
  Status SetOptions(const AdjustmentOptions& options);
  const AdjustmentOptions& options() const { return options_; }

  // Builds the observation index of `network`'s structure (which cameras see
  // which points, groups, unknowns) and sizes all workspaces. Values
  // (poses, coordinates, uv) may change freely between Prepare and Solve;
  // the structure may not.
  Status Prepare(const Network& network);

  // Adjusts `network` in place from its current values. The returned
  // solution stays valid until the next call. Outlier re-solves
  // (options.drop_outliers) run inside.
  const Solution& Solve(Network* network);

 private:
  struct CameraBlock {
    bool pose_adjusted = false;
    int n_own = 0;  // own (not shared) adjusted interior parameters
    std::array<int, kMaxIntrinsics> own{};
    int group = -1;        // index into groups_, -1: no shared unknowns
    int state_offset = 0;  // Anderson state: pose (6), then own intrinsics
    int size() const { return (pose_adjusted ? 6 : 0) + n_own; }
  };
  struct GroupBlock {
    int n = 0;
    std::array<int, kMaxIntrinsics> intrinsics{};
    int cameras_begin = 0, cameras_end = 0;  // into group_cameras_
    int state_offset = 0;
  };
  struct SweepFigures {
    double max_correction = 0;
    bool numerical_failure = false;
  };

  // One sweep of the plain alternation; returns the largest correction.
  SweepFigures Sweep(Network* network);
  void IntersectPoints(Network* network, SweepFigures* figures);
  void ResectCameras(Network* network, SweepFigures* figures);
  void AdjustGroups(Network* network, SweepFigures* figures);
  // The accelerated method's similarity correction; returns false when the
  // datum is free (nothing to correct).
  bool SimilarityCorrection(Network* network, SweepFigures* figures);
  double Phi(const Network& network) const;
  void RunIterations(Network* network);
  void ComputeCovariances(const Network& network);
  int FlagOutliers(const Network& network);

  // Anderson state: packing of the unknowns into one vector.
  void PackState(const Network& network, Eigen::VectorXd* x) const;
  void UnpackState(const Eigen::VectorXd& x, Network* network) const;
  void ResetAnderson(const Network& network);
  bool AndersonExtrapolate(const Eigen::VectorXd& x, const Eigen::VectorXd& g,
                           Eigen::VectorXd* next);

  AdjustmentOptions options_;
  Solution solution_;

  // Structure (Prepare).
  int n_cameras_ = 0;
  int n_points_ = 0;
  int n_observations_ = 0;
  bool free_network_ = false;
  std::vector<int> point_obs_begin_;  // CSR: observations of point i
  std::vector<int> point_obs_;
  std::vector<int> camera_obs_begin_;  // CSR: observations of camera j
  std::vector<int> camera_obs_;
  std::vector<Eigen::Vector2d> weight_;  // 1 / sigma^2 per observation
  std::vector<CameraBlock> camera_blocks_;
  std::vector<GroupBlock> groups_;
  std::vector<int> group_cameras_;                  // members of each group, CSR by GroupBlock
  std::vector<unsigned char> point_adjusted_mask_;  // bit a: coordinate a adjusted
  std::vector<unsigned char> point_skip_;           // flagged: left out of resection
  std::vector<unsigned char> similarity_mask_;      // coordinates the similarity moves

  // Anderson workspace.
  int state_size_ = 0;
  int history_ = 0;  // number of stored (f, g) pairs
  int history_head_ = 0;
  Eigen::VectorXd x_, g_, next_, metric_;
  Eigen::MatrixXd f_hist_, g_hist_;  // state_size x (depth + 1), ring buffer
  Eigen::MatrixXd df_;               // state_size x depth
  std::vector<Eigen::Matrix3d> reference_rotation_;
};

namespace {

using Clock = std::chrono::steady_clock;
constexpr int kMaxBlock = 6 + kMaxIntrinsics;
using BlockMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxBlock, kMaxBlock>;
using BlockVector = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxBlock, 1>;
using Matrix67 = Eigen::Matrix<double, 3, 7>;
using Matrix7 = Eigen::Matrix<double, 7, 7>;
using Vector7 = Eigen::Matrix<double, 7, 1>;

double Micros(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::micro>(b - a).count();
}

// Solves the symmetric positive (semi-)definite system n * x = -g after
// Jacobi scaling; returns false when the scaled matrix's reciprocal
// condition (estimated from the LDLT pivots) is below `min_rcond`.
template <class Matrix, class Vector>
bool SolveBlock(const Matrix& n, const Vector& g, double min_rcond, Vector* x,
                Vector* scale_out = nullptr) {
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
  if (scale_out != nullptr) *scale_out = d;
  return x->allFinite();
}

// The inverse of a block that SolveBlock accepted.
template <class Matrix>
Matrix InverseBlock(const Matrix& n) {
  Eigen::Matrix<double, Matrix::RowsAtCompileTime, 1, 0, Matrix::MaxRowsAtCompileTime, 1> d =
      n.diagonal().cwiseSqrt().cwiseInverse();
  const Matrix scaled = d.asDiagonal() * n * d.asDiagonal();
  Eigen::LDLT<Matrix> ldlt(scaled);
  Matrix identity = Matrix::Identity(n.rows(), n.cols());
  return d.asDiagonal() * ldlt.solve(identity) * d.asDiagonal();
}

}  // namespace

ReferenceAdjuster::ReferenceAdjuster(const AdjustmentOptions& options) : options_(options) {}

Status ReferenceAdjuster::SetOptions(const AdjustmentOptions& options) {
  if (Status s = options.Validate(); !s.ok()) return s;
  if (options.method == Method::kBundle) {
    return Error{"ReferenceAdjuster: method must be separate or accelerated"};
  }
  options_ = options;
  return Status::Ok();
}

Status ReferenceAdjuster::Prepare(const Network& network) {
  if (Status s = SetOptions(options_); !s.ok()) return s;
  n_cameras_ = static_cast<int>(network.cameras.size());
  n_points_ = static_cast<int>(network.points.size());
  n_observations_ = static_cast<int>(network.observations.size());
  free_network_ = IsFreeNetwork(network);

  // Observation index (CSR), by point and by camera.
  point_obs_begin_.assign(n_points_ + 1, 0);
  camera_obs_begin_.assign(n_cameras_ + 1, 0);
  for (const Observation& o : network.observations) {
    if (o.camera < 0 || o.camera >= n_cameras_ || o.point < 0 || o.point >= n_points_) {
      return Error{
          "ReferenceAdjuster: observation refers to a camera or point "
          "out of range (validate the network first)"};
    }
    ++point_obs_begin_[o.point + 1];
    ++camera_obs_begin_[o.camera + 1];
  }
  for (int i = 0; i < n_points_; ++i) point_obs_begin_[i + 1] += point_obs_begin_[i];
  for (int j = 0; j < n_cameras_; ++j) camera_obs_begin_[j + 1] += camera_obs_begin_[j];
  point_obs_.resize(n_observations_);
  camera_obs_.resize(n_observations_);
  {
    std::vector<int> pfill(point_obs_begin_.begin(), point_obs_begin_.end() - 1);
    std::vector<int> cfill(camera_obs_begin_.begin(), camera_obs_begin_.end() - 1);
    for (int k = 0; k < n_observations_; ++k) {
      const Observation& o = network.observations[k];
      point_obs_[pfill[o.point]++] = k;
      camera_obs_[cfill[o.camera]++] = k;
    }
  }
  weight_.resize(n_observations_);
  for (int k = 0; k < n_observations_; ++k) {
    weight_[k] = network.observations[k].sigma_px.array().square().inverse();
  }

  point_adjusted_mask_.resize(n_points_);
  point_skip_.assign(n_points_, 0);
  for (int i = 0; i < n_points_; ++i) {
    const Point& p = network.points[i];
    unsigned char mask = 0;
    for (int a = 0; a < 3; ++a) mask |= p.IsAdjusted(a) ? (1u << a) : 0u;
    point_adjusted_mask_[i] = mask;
  }
  // Control points anchor the similarity correction: it moves the rest of
  // the network relative to them (the slow mode of the alternation), see
  // SimilarityCorrection. Optionally weighted control moves with the rest.
  similarity_mask_.resize(n_points_);
  for (int i = 0; i < n_points_; ++i) {
    const Point& p = network.points[i];
    similarity_mask_[i] =
        p.is_control && options_.similarity_holds_control ? 0 : point_adjusted_mask_[i];
  }

  // Camera blocks and intrinsics groups.
  camera_blocks_.assign(n_cameras_, CameraBlock{});
  groups_.clear();
  group_cameras_.clear();
  std::map<std::string, std::vector<int>> members;
  for (int j = 0; j < n_cameras_; ++j) {
    const Camera& c = network.cameras[j];
    CameraBlock& b = camera_blocks_[j];
    b.pose_adjusted = !c.fixed;
    if (c.adjust_intrinsics.size() > static_cast<size_t>(kMaxIntrinsics)) {
      return Error{"ReferenceAdjuster: camera " + c.id + " adjusts too many intrinsics"};
    }
    if (!c.intrinsics_group.empty() && !c.adjust_intrinsics.empty()) {
      members[c.intrinsics_group].push_back(j);
    } else {
      b.n_own = static_cast<int>(c.adjust_intrinsics.size());
      std::copy(c.adjust_intrinsics.begin(), c.adjust_intrinsics.end(), b.own.begin());
    }
  }
  for (const auto& [name, cams] : members) {
    GroupBlock g;
    const Camera& first = network.cameras[cams.front()];
    g.n = static_cast<int>(first.adjust_intrinsics.size());
    std::copy(first.adjust_intrinsics.begin(), first.adjust_intrinsics.end(), g.intrinsics.begin());
    g.cameras_begin = static_cast<int>(group_cameras_.size());
    for (int j : cams) {
      group_cameras_.push_back(j);
      camera_blocks_[j].group = static_cast<int>(groups_.size());
    }
    g.cameras_end = static_cast<int>(group_cameras_.size());
    groups_.push_back(g);
  }

  // Anderson state layout: points (3 each), cameras (6 + own), groups.
  int offset = 3 * n_points_;
  for (CameraBlock& b : camera_blocks_) {
    b.state_offset = offset;
    offset += 6 + b.n_own;
  }
  for (GroupBlock& g : groups_) {
    g.state_offset = offset;
    offset += g.n;
  }
  state_size_ = offset;
  const int depth = std::max(options_.anderson_depth, 1);
  x_.setZero(state_size_);
  g_.setZero(state_size_);
  next_.setZero(state_size_);
  metric_.setOnes(state_size_);
  f_hist_.setZero(state_size_, depth + 1);
  g_hist_.setZero(state_size_, depth + 1);
  df_.setZero(state_size_, depth);
  reference_rotation_.assign(n_cameras_, Eigen::Matrix3d::Identity());

  solution_.points.assign(n_points_, PointSolution{});
  solution_.cameras.assign(n_cameras_, CameraSolution{});
  solution_.observations.assign(n_observations_, ObservationSolution{});
  solution_.summary.history.clear();
  solution_.summary.history.reserve(
      static_cast<size_t>(options_.max_iterations) * (options_.max_outlier_rounds + 1) + 2);
  return Status::Ok();
}

// --- Intersection -----------------------------------------------------------

void ReferenceAdjuster::IntersectPoints(Network* network, SweepFigures* figures) {
  const double min_rcond = options_.min_reciprocal_condition;
  for (int i = 0; i < n_points_; ++i) {
    const unsigned mask = point_adjusted_mask_[i];
    if (mask == 0) continue;
    Point& point = network->points[i];
    Eigen::Matrix3d u = Eigen::Matrix3d::Zero();
    Eigen::Vector3d b = Eigen::Vector3d::Zero();
    int rays = 0;
    for (int k = point_obs_begin_[i]; k < point_obs_begin_[i + 1]; ++k) {
      const int o = point_obs_[k];
      if (!solution_.observations[o].used) continue;
      const Observation& obs = network->observations[o];
      const Camera& cam = network->cameras[obs.camera];
      const Eigen::Vector3d xc = cam.cam_from_world * point.xyz;
      Eigen::Vector2d r;
      Eigen::Matrix<double, 2, 3> dp;
      if (!ObservationResidual(cam.intrinsics, xc, obs.uv, &r, &dp, nullptr)) continue;
      const Eigen::Matrix<double, 2, 3> a = dp * cam.cam_from_world.rotation;
      const Eigen::Matrix<double, 2, 3> wa = weight_[o].asDiagonal() * a;
      u.noalias() += a.transpose() * wa;
      b.noalias() += wa.transpose() * r;
      ++rays;
    }
    if (point.is_control) {
      for (int a = 0; a < 3; ++a) {
        if (point.control.IsFixed(a)) continue;
        const double w = 1.0 / (point.control.sigma[a] * point.control.sigma[a]);
        u(a, a) += w;
        b[a] += w * (point.xyz[a] - point.control.xyz[a]);
      }
    }
    for (int a = 0; a < 3; ++a) {
      if (mask & (1u << a)) continue;
      u.row(a).setZero();
      u.col(a).setZero();
      u(a, a) = 1.0;
      b[a] = 0.0;
    }
    for (int a = 0; a < 3; ++a) metric_[3 * i + a] = std::sqrt(std::max(u(a, a), 0.0));
    solution_.points[i].rays = rays;
    Eigen::Vector3d dx;
    if (!SolveBlock(u, b, min_rcond, &dx)) {
      if (!solution_.points[i].flagged) {
        solution_.points[i].flagged = true;
        point_skip_[i] = 1;
      }
      continue;
    }
    solution_.points[i].flagged = false;
    point_skip_[i] = 0;
    point.xyz += dx;
    figures->max_correction = std::max(figures->max_correction, dx.cwiseAbs().maxCoeff());
  }
}

// --- Resection ----------------------------------------------------------------

void ReferenceAdjuster::ResectCameras(Network* network, SweepFigures* figures) {
  const double min_rcond = options_.min_reciprocal_condition;
  for (int j = 0; j < n_cameras_; ++j) {
    const CameraBlock& block = camera_blocks_[j];
    const int size = block.size();
    if (size == 0) continue;
    Camera& cam = network->cameras[j];
    const int pose = block.pose_adjusted ? 6 : 0;
    BlockMatrix v = BlockMatrix::Zero(size, size);
    BlockVector b = BlockVector::Zero(size);
    Eigen::Matrix<double, 6, 6> v6 = Eigen::Matrix<double, 6, 6>::Zero();
    Eigen::Matrix<double, 6, 1> b6 = Eigen::Matrix<double, 6, 1>::Zero();
    const bool fast = (size == 6 && pose == 6);
    IntrinsicsJacobian dk;
    for (int k = camera_obs_begin_[j]; k < camera_obs_begin_[j + 1]; ++k) {
      const int o = camera_obs_[k];
      const Observation& obs = network->observations[o];
      if (!solution_.observations[o].used || point_skip_[obs.point]) continue;
      const Eigen::Vector3d xc = cam.cam_from_world * network->points[obs.point].xyz;
      Eigen::Vector2d r;
      Eigen::Matrix<double, 2, 3> dp;
      if (!ObservationResidual(cam.intrinsics, xc, obs.uv, &r, &dp,
                               block.n_own > 0 ? &dk : nullptr)) {
        continue;
      }
      // d X_cam / d dw = -[X_cam]_x, d X_cam / d dt = I.
      Eigen::Matrix<double, 2, 6> jp;
      jp.leftCols<3>().noalias() = -dp * Skew(xc);
      jp.rightCols<3>() = dp;
      if (fast) {
        const Eigen::Matrix<double, 2, 6> wj = weight_[o].asDiagonal() * jp;
        v6.noalias() += jp.transpose() * wj;
        b6.noalias() += wj.transpose() * r;
        continue;
      }
      Eigen::Matrix<double, 2, Eigen::Dynamic, 0, 2, kMaxBlock> jac(2, size);
      if (pose) jac.leftCols<6>() = jp;
      for (int q = 0; q < block.n_own; ++q) jac.col(pose + q) = dk.col(block.own[q]);
      const Eigen::Matrix<double, 2, Eigen::Dynamic, 0, 2, kMaxBlock> wj =
          weight_[o].asDiagonal() * jac;
      v.noalias() += jac.transpose() * wj;
      b.noalias() += wj.transpose() * r;
    }
    if (fast) {
      v = v6;
      b = b6;
    }
    for (int q = 0; q < size; ++q) {
      const int off = pose ? q : 6 + q;
      metric_[block.state_offset + off] = std::sqrt(std::max(v(q, q), 0.0));
    }
    BlockVector delta;
    if (!SolveBlock(v, b, min_rcond, &delta)) {
      solution_.cameras[j].flagged = true;
      continue;
    }
    solution_.cameras[j].flagged = false;
    if (pose) {
      const Eigen::Vector3d center = cam.cam_from_world.Center();
      const Eigen::Matrix3d rot = RotationFromVector(delta.head<3>());
      cam.cam_from_world.rotation = rot * cam.cam_from_world.rotation;
      cam.cam_from_world.translation = rot * cam.cam_from_world.translation + delta.segment<3>(3);
      figures->max_correction = std::max(
          figures->max_correction, (cam.cam_from_world.Center() - center).cwiseAbs().maxCoeff());
    }
    for (int q = 0; q < block.n_own; ++q) cam.intrinsics[block.own[q]] += delta[pose + q];
  }
}

void ReferenceAdjuster::AdjustGroups(Network* network, SweepFigures* figures) {
  const double min_rcond = options_.min_reciprocal_condition;
  IntrinsicsJacobian dk;
  for (const GroupBlock& g : groups_) {
    BlockMatrix n = BlockMatrix::Zero(g.n, g.n);
    BlockVector b = BlockVector::Zero(g.n);
    for (int m = g.cameras_begin; m < g.cameras_end; ++m) {
      const int j = group_cameras_[m];
      const Camera& cam = network->cameras[j];
      for (int k = camera_obs_begin_[j]; k < camera_obs_begin_[j + 1]; ++k) {
        const int o = camera_obs_[k];
        const Observation& obs = network->observations[o];
        if (!solution_.observations[o].used || point_skip_[obs.point]) continue;
        const Eigen::Vector3d xc = cam.cam_from_world * network->points[obs.point].xyz;
        Eigen::Vector2d r;
        if (!ObservationResidual(cam.intrinsics, xc, obs.uv, &r, nullptr, &dk)) continue;
        Eigen::Matrix<double, 2, Eigen::Dynamic, 0, 2, kMaxBlock> jac(2, g.n);
        for (int q = 0; q < g.n; ++q) jac.col(q) = dk.col(g.intrinsics[q]);
        const Eigen::Matrix<double, 2, Eigen::Dynamic, 0, 2, kMaxBlock> wj =
            weight_[o].asDiagonal() * jac;
        n.noalias() += jac.transpose() * wj;
        b.noalias() += wj.transpose() * r;
      }
    }
    for (int q = 0; q < g.n; ++q) metric_[g.state_offset + q] = std::sqrt(std::max(n(q, q), 0.0));
    BlockVector delta;
    if (!SolveBlock(n, b, min_rcond, &delta)) {
      figures->numerical_failure = true;
      continue;
    }
    for (int m = g.cameras_begin; m < g.cameras_end; ++m) {
      Camera& cam = network->cameras[group_cameras_[m]];
      for (int q = 0; q < g.n; ++q) cam.intrinsics[g.intrinsics[q]] += delta[q];
    }
  }
}

ReferenceAdjuster::SweepFigures ReferenceAdjuster::Sweep(Network* network) {
  SweepFigures figures;
  IntersectPoints(network, &figures);
  ResectCameras(network, &figures);
  AdjustGroups(network, &figures);
  return figures;
}

// --- Similarity correction ---------------------------------------------------

bool ReferenceAdjuster::SimilarityCorrection(Network* network, SweepFigures* figures) {
  if (free_network_) return false;
  // Centre of the similarity: the centroid of the points, for conditioning.
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  for (const Point& p : network->points) centre += p.xyz;
  centre /= std::max(n_points_, 1);

  // d S(X) / d (dT, dw, dlambda) = [I, -[X - c]_x, X - c].
  const auto h = [&](const Eigen::Vector3d& x) {
    Matrix67 m;
    const Eigen::Vector3d d = x - centre;
    m.leftCols<3>().setIdentity();
    m.block<3, 3>(0, 3) = -Skew(d);
    m.col(6) = d;
    return m;
  };
  Matrix7 n = Matrix7::Zero();
  Vector7 b = Vector7::Zero();
  for (int i = 0; i < n_points_; ++i) {
    const Point& point = network->points[i];
    const unsigned mask = similarity_mask_[i];
    const Matrix67 hx = h(point.xyz);
    Matrix67 moving = hx, fixed_part = hx;  // P_free H and P_fixed H
    for (int a = 0; a < 3; ++a) {
      if (mask & (1u << a)) {
        fixed_part.row(a).setZero();
      } else {
        moving.row(a).setZero();
      }
    }
    for (int k = point_obs_begin_[i]; k < point_obs_begin_[i + 1]; ++k) {
      const int o = point_obs_[k];
      if (!solution_.observations[o].used) continue;
      const Observation& obs = network->observations[o];
      const Camera& cam = network->cameras[obs.camera];
      // Motion of the point relative to the camera under S.
      const bool camera_moves = camera_blocks_[obs.camera].pose_adjusted;
      if (camera_moves && mask == 7u) continue;   // invariant
      if (!camera_moves && mask == 0u) continue;  // nothing moves
      const Matrix67 rel = camera_moves ? Matrix67(-fixed_part) : moving;
      const Eigen::Vector3d xc = cam.cam_from_world * point.xyz;
      Eigen::Vector2d r;
      Eigen::Matrix<double, 2, 3> dp;
      if (!ObservationResidual(cam.intrinsics, xc, obs.uv, &r, &dp, nullptr)) continue;
      const Eigen::Matrix<double, 2, 7> j = dp * cam.cam_from_world.rotation * rel;
      const Eigen::Matrix<double, 2, 7> wj = weight_[o].asDiagonal() * j;
      n.noalias() += j.transpose() * wj;
      b.noalias() += wj.transpose() * r;
    }
    if (point.is_control && mask != 0) {
      for (int a = 0; a < 3; ++a) {
        if (point.control.IsFixed(a)) continue;
        const double w = 1.0 / (point.control.sigma[a] * point.control.sigma[a]);
        n.noalias() += w * moving.row(a).transpose() * moving.row(a);
        b.noalias() += w * (point.xyz[a] - point.control.xyz[a]) * moving.row(a).transpose();
      }
    }
  }
  // Pseudo-inverse of the Jacobi-scaled system: a datum that leaves some
  // freedom (which validation rejects) must not produce a wild step.
  Vector7 d = n.diagonal();
  if (!(d.maxCoeff() > 0)) return false;
  for (int q = 0; q < 7; ++q) d[q] = d[q] > 0 ? 1.0 / std::sqrt(d[q]) : 0.0;
  const Matrix7 scaled = d.asDiagonal() * n * d.asDiagonal();
  Eigen::SelfAdjointEigenSolver<Matrix7> eig(scaled);
  const Vector7 lambda = eig.eigenvalues();
  const double cutoff = 1e-10 * lambda.maxCoeff();
  Vector7 coeff = eig.eigenvectors().transpose() * (d.asDiagonal() * b);
  for (int q = 0; q < 7; ++q) coeff[q] = lambda[q] > cutoff ? coeff[q] / lambda[q] : 0.0;
  const Vector7 s = -(d.asDiagonal() * (eig.eigenvectors() * coeff));
  if (!s.allFinite()) return false;

  Similarity3 sim;
  sim.scale = 1.0 + s[6];
  sim.rotation = RotationFromVector(s.segment<3>(3));
  sim.translation = centre + s.head<3>() - sim.scale * (sim.rotation * centre);
  for (int i = 0; i < n_points_; ++i) {
    const unsigned mask = similarity_mask_[i];
    if (mask == 0) continue;
    Point& p = network->points[i];
    const Eigen::Vector3d moved = sim * p.xyz;
    for (int a = 0; a < 3; ++a) {
      if (!(mask & (1u << a))) continue;
      figures->max_correction = std::max(figures->max_correction, std::abs(moved[a] - p.xyz[a]));
      p.xyz[a] = moved[a];
    }
  }
  for (int j = 0; j < n_cameras_; ++j) {
    if (!camera_blocks_[j].pose_adjusted) continue;
    Camera& cam = network->cameras[j];
    cam.cam_from_world = TransformCamFromWorld(cam.cam_from_world, sim);
  }
  return true;
}

// --- phi ------------------------------------------------------------------------

double ReferenceAdjuster::Phi(const Network& network) const {
  double phi = 0;
  for (int o = 0; o < n_observations_; ++o) {
    if (!solution_.observations[o].used) continue;
    const Observation& obs = network.observations[o];
    const Camera& cam = network.cameras[obs.camera];
    Eigen::Vector2d r;
    if (!ObservationResidual(cam.intrinsics, cam.cam_from_world * network.points[obs.point].xyz,
                             obs.uv, &r, nullptr, nullptr)) {
      return std::numeric_limits<double>::infinity();
    }
    phi += r.cwiseAbs2().dot(weight_[o]);
  }
  for (const Point& p : network.points) {
    if (!p.is_control) continue;
    for (int a = 0; a < 3; ++a) {
      if (p.control.IsFixed(a)) continue;
      const double d = (p.xyz[a] - p.control.xyz[a]) / p.control.sigma[a];
      phi += d * d;
    }
  }
  return phi;
}

// --- Anderson acceleration ---------------------------------------------------

void ReferenceAdjuster::PackState(const Network& network, Eigen::VectorXd* x) const {
  for (int i = 0; i < n_points_; ++i) x->segment<3>(3 * i) = network.points[i].xyz;
  for (int j = 0; j < n_cameras_; ++j) {
    const CameraBlock& b = camera_blocks_[j];
    const Camera& cam = network.cameras[j];
    x->segment<3>(b.state_offset) =
        VectorFromRotation(cam.cam_from_world.rotation * reference_rotation_[j].transpose());
    x->segment<3>(b.state_offset + 3) = cam.cam_from_world.translation;
    for (int q = 0; q < b.n_own; ++q) (*x)[b.state_offset + 6 + q] = cam.intrinsics[b.own[q]];
  }
  for (const GroupBlock& g : groups_) {
    const Camera& cam = network.cameras[group_cameras_[g.cameras_begin]];
    for (int q = 0; q < g.n; ++q) (*x)[g.state_offset + q] = cam.intrinsics[g.intrinsics[q]];
  }
}

void ReferenceAdjuster::UnpackState(const Eigen::VectorXd& x, Network* network) const {
  for (int i = 0; i < n_points_; ++i) {
    const unsigned mask = point_adjusted_mask_[i];
    for (int a = 0; a < 3; ++a) {
      if (mask & (1u << a)) network->points[i].xyz[a] = x[3 * i + a];
    }
  }
  for (int j = 0; j < n_cameras_; ++j) {
    const CameraBlock& b = camera_blocks_[j];
    Camera& cam = network->cameras[j];
    if (b.pose_adjusted) {
      cam.cam_from_world.rotation =
          RotationFromVector(x.segment<3>(b.state_offset)) * reference_rotation_[j];
      cam.cam_from_world.translation = x.segment<3>(b.state_offset + 3);
    }
    for (int q = 0; q < b.n_own; ++q) cam.intrinsics[b.own[q]] = x[b.state_offset + 6 + q];
  }
  for (const GroupBlock& g : groups_) {
    for (int m = g.cameras_begin; m < g.cameras_end; ++m) {
      Camera& cam = network->cameras[group_cameras_[m]];
      for (int q = 0; q < g.n; ++q) cam.intrinsics[g.intrinsics[q]] = x[g.state_offset + q];
    }
  }
}

void ReferenceAdjuster::ResetAnderson(const Network& network) {
  history_ = 0;
  history_head_ = 0;
  for (int j = 0; j < n_cameras_; ++j) {
    reference_rotation_[j] = network.cameras[j].cam_from_world.rotation;
  }
}

bool ReferenceAdjuster::AndersonExtrapolate(const Eigen::VectorXd& x, const Eigen::VectorXd& g,
                                            Eigen::VectorXd* next) {
  const int depth = options_.anderson_depth;
  const int slots = depth + 1;
  // Store f = g - x and g in the ring buffer.
  f_hist_.col(history_head_) = g - x;
  g_hist_.col(history_head_) = g;
  const int newest = history_head_;
  history_head_ = (history_head_ + 1) % slots;
  history_ = std::min(history_ + 1, slots);
  const int m = history_ - 1;
  if (m < 1) return false;

  // Differences of consecutive entries, newest first, scaled by the metric.
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 16, 16> gram(m, m);
  Eigen::Matrix<double, Eigen::Dynamic, 1, 0, 16, 1> rhs(m);
  const auto col = [&](int age) { return (newest - age + slots) % slots; };
  for (int q = 0; q < m; ++q) {
    df_.col(q) = metric_.cwiseProduct(f_hist_.col(col(q)) - f_hist_.col(col(q + 1)));
  }
  const auto df = df_.leftCols(m);
  gram.noalias() = df.transpose() * df;
  rhs.noalias() = df.transpose() * metric_.cwiseProduct(f_hist_.col(newest));
  const double reg = 1e-12 * std::max(gram.trace(), std::numeric_limits<double>::min());
  gram.diagonal().array() += reg;
  Eigen::LDLT<decltype(gram)> ldlt(gram);
  const auto gamma = ldlt.solve(rhs).eval();
  if (!gamma.allFinite()) return false;
  *next = g;
  for (int q = 0; q < m; ++q) {
    next->noalias() -= gamma[q] * (g_hist_.col(col(q)) - g_hist_.col(col(q + 1)));
  }
  return next->allFinite();
}

// --- Driver ----------------------------------------------------------------------

void ReferenceAdjuster::RunIterations(Network* network) {
  Summary& summary = solution_.summary;
  const auto start = Clock::now();
  const bool accelerated = options_.method == Method::kAccelerated;
  const bool anderson = accelerated && options_.anderson_depth > 0;
  double phi = Phi(*network);
  if (summary.history.empty()) summary.initial_phi = phi;
  if (anderson) ResetAnderson(*network);
  // Tolerance 0: phi unchanged and no coordinate moved by more than 16 ulp
  // of the largest (as the kernel's driver).
  double coordinate_scale = 0;
  for (const Point& p : network->points) {
    coordinate_scale = std::max(coordinate_scale, p.xyz.cwiseAbs().maxCoeff());
  }
  for (const Camera& c : network->cameras) {
    coordinate_scale = std::max(coordinate_scale, c.cam_from_world.Center().cwiseAbs().maxCoeff());
  }
  const double settled_correction = 16 * std::numeric_limits<double>::epsilon() * coordinate_scale;
  double last_iteration_us = 0;
  summary.termination = Termination::kIterationBudget;
  summary.converged = false;
  for (int it = 1; it <= options_.max_iterations; ++it) {
    const auto t0 = Clock::now();
    if (options_.time_budget_us > 0 &&
        Micros(start, t0) + last_iteration_us > options_.time_budget_us) {
      summary.termination = Termination::kTimeBudget;
      break;
    }
    if (anderson) PackState(*network, &x_);
    SweepFigures figures = Sweep(network);
    if (accelerated && options_.similarity_correction) SimilarityCorrection(network, &figures);
    double phi_new;
    if (anderson) {
      PackState(*network, &g_);
      if (AndersonExtrapolate(x_, g_, &next_)) {
        UnpackState(next_, network);
        phi_new = Phi(*network);
        if (!(phi_new <= phi)) {  // rose (or not finite): plain step, fresh history
          UnpackState(g_, network);
          phi_new = Phi(*network);
          ResetAnderson(*network);
        } else {
          double moved = 0;
          for (int i = 0; i < n_points_; ++i) {
            moved = std::max(
                moved, (next_.segment<3>(3 * i) - x_.segment<3>(3 * i)).cwiseAbs().maxCoeff());
          }
          figures.max_correction = std::max(figures.max_correction, moved);
        }
      } else {
        phi_new = Phi(*network);
      }
    } else {
      phi_new = Phi(*network);
    }
    ++summary.iterations;
    if (summary.history.size() < summary.history.capacity()) {
      summary.history.push_back({summary.iterations, figures.max_correction, phi_new});
    }
    last_iteration_us = Micros(t0, Clock::now());
    if (!std::isfinite(phi_new)) {
      summary.termination = Termination::kNumericalFailure;
      phi = phi_new;
      break;
    }
    const double decrease = phi - phi_new;
    phi = phi_new;
    if (phi_new == 0 ||
        (decrease >= 0 && decrease <= options_.phi_tolerance * (phi_new + decrease) &&
         (options_.phi_tolerance > 0 || figures.max_correction <= settled_correction))) {
      summary.termination = Termination::kConverged;
      summary.converged = true;
      break;
    }
  }
  summary.phi = phi;
  summary.time_us += Micros(start, Clock::now());
}

int ReferenceAdjuster::FlagOutliers(const Network& network) {
  // (Since the reference was taken: nothing flagged without sigma0.)
  const double sigma0 = solution_.summary.sigma0;
  int flagged = 0;
  for (int o = 0; o < n_observations_; ++o) {
    ObservationSolution& s = solution_.observations[o];
    if (!s.used) continue;
    const Eigen::Vector2d normalised =
        s.residual_px.cwiseQuotient(network.observations[o].sigma_px) / std::max(sigma0, 1e-300);
    s.outlier = sigma0 > 0 && normalised.cwiseAbs().maxCoeff() > options_.outlier_threshold;
    flagged += s.outlier ? 1 : 0;
  }
  return flagged;
}

void ReferenceAdjuster::ComputeCovariances(const Network& network) {
  const double s2 = solution_.summary.sigma0 * solution_.summary.sigma0;
  for (int i = 0; i < n_points_; ++i) {
    PointSolution& ps = solution_.points[i];
    ps.covariance.setZero();
    const unsigned mask = point_adjusted_mask_[i];
    if (mask == 0 || ps.flagged) continue;
    const Point& point = network.points[i];
    Eigen::Matrix3d u = Eigen::Matrix3d::Zero();
    for (int k = point_obs_begin_[i]; k < point_obs_begin_[i + 1]; ++k) {
      const int o = point_obs_[k];
      if (!solution_.observations[o].used) continue;
      const Observation& obs = network.observations[o];
      const Camera& cam = network.cameras[obs.camera];
      Eigen::Vector2d r;
      Eigen::Matrix<double, 2, 3> dp;
      if (!ObservationResidual(cam.intrinsics, cam.cam_from_world * point.xyz, obs.uv, &r, &dp,
                               nullptr)) {
        continue;
      }
      const Eigen::Matrix<double, 2, 3> a = dp * cam.cam_from_world.rotation;
      u.noalias() += a.transpose() * weight_[o].asDiagonal() * a;
    }
    if (point.is_control) {
      for (int a = 0; a < 3; ++a) {
        if (!point.control.IsFixed(a))
          u(a, a) += 1.0 / (point.control.sigma[a] * point.control.sigma[a]);
      }
    }
    for (int a = 0; a < 3; ++a) {
      if (mask & (1u << a)) continue;
      u.row(a).setZero();
      u.col(a).setZero();
      u(a, a) = 1.0;
    }
    Eigen::Matrix3d q = InverseBlock(u);
    for (int a = 0; a < 3; ++a) {
      if (mask & (1u << a)) continue;
      q.row(a).setZero();
      q.col(a).setZero();
    }
    ps.covariance = s2 * q;
  }
  for (int j = 0; j < n_cameras_; ++j) {
    CameraSolution& cs = solution_.cameras[j];
    cs.sigma_center.setZero();
    cs.sigma_omega_phi_kappa_rad.setZero();
    cs.sigma_intrinsics.fill(0.0);
    const CameraBlock& block = camera_blocks_[j];
    const Camera& cam = network.cameras[j];
    const int pose = block.pose_adjusted ? 6 : 0;
    // The camera's full block: pose, own and shared interior parameters.
    int shared = block.group >= 0 ? groups_[block.group].n : 0;
    const int size = pose + block.n_own + shared;
    if (size == 0 || cs.flagged) continue;
    BlockMatrix v = BlockMatrix::Zero(size, size);
    IntrinsicsJacobian dk;
    for (int k = camera_obs_begin_[j]; k < camera_obs_begin_[j + 1]; ++k) {
      const int o = camera_obs_[k];
      const Observation& obs = network.observations[o];
      if (!solution_.observations[o].used || point_skip_[obs.point]) continue;
      const Eigen::Vector3d xc = cam.cam_from_world * network.points[obs.point].xyz;
      Eigen::Vector2d r;
      Eigen::Matrix<double, 2, 3> dp;
      if (!ObservationResidual(cam.intrinsics, xc, obs.uv, &r, &dp, &dk)) continue;
      Eigen::Matrix<double, 2, Eigen::Dynamic, 0, 2, kMaxBlock> jac(2, size);
      if (pose) {
        jac.leftCols<3>() = -dp * Skew(xc);
        jac.middleCols<3>(3) = dp;
      }
      for (int q = 0; q < block.n_own; ++q) jac.col(pose + q) = dk.col(block.own[q]);
      for (int q = 0; q < shared; ++q) {
        jac.col(pose + block.n_own + q) = dk.col(groups_[block.group].intrinsics[q]);
      }
      v.noalias() += jac.transpose() * weight_[o].asDiagonal() * jac;
    }
    BlockVector probe = BlockVector::Zero(size), dummy;
    if (!SolveBlock(v, probe, options_.min_reciprocal_condition, &dummy)) {
      cs.flagged = true;
      continue;
    }
    const BlockMatrix q = s2 * InverseBlock(v);
    if (pose) {
      PoseSigmas(cam.cam_from_world, q.topLeftCorner<6, 6>(), &cs.sigma_center,
                 &cs.sigma_omega_phi_kappa_rad);
    }
    for (int p = 0; p < block.n_own; ++p) {
      cs.sigma_intrinsics[block.own[p]] = std::sqrt(std::max(q(pose + p, pose + p), 0.0));
    }
    for (int p = 0; p < shared; ++p) {
      const int idx = pose + block.n_own + p;
      cs.sigma_intrinsics[groups_[block.group].intrinsics[p]] =
          std::sqrt(std::max(q(idx, idx), 0.0));
    }
  }
}

const Solution& ReferenceAdjuster::Solve(Network* network) {
  Summary& summary = solution_.summary;
  summary.method = options_.method;
  summary.iterations = 0;
  summary.time_us = 0;
  summary.history.clear();
  summary.outliers = 0;
  for (ObservationSolution& o : solution_.observations) o = ObservationSolution{};
  for (PointSolution& p : solution_.points) p = PointSolution{};
  for (CameraSolution& c : solution_.cameras) c = CameraSolution{};
  std::fill(point_skip_.begin(), point_skip_.end(), 0);

  for (int round = 0;; ++round) {
    RunIterations(network);
    // Residuals and sigma0 at the solution.
    const double phi = ComputePhi(*network, &solution_.observations);
    summary.phi = phi;
    summary.redundancy = Redundancy(*network, solution_.observations);
    summary.sigma0 = summary.redundancy > 0 ? std::sqrt(phi / summary.redundancy) : 0.0;
    summary.outliers = FlagOutliers(*network);
    if (!options_.drop_outliers || summary.outliers == 0 || round >= options_.max_outlier_rounds) {
      break;
    }
    for (ObservationSolution& o : solution_.observations) {
      if (o.outlier) o.used = false;
    }
  }
  // (Since the reference was taken: every round's flags count.)
  summary.outliers = 0;
  for (const ObservationSolution& o : solution_.observations) summary.outliers += o.outlier ? 1 : 0;
  summary.points_flagged = 0;
  for (const PointSolution& p : solution_.points) summary.points_flagged += p.flagged ? 1 : 0;
  if (options_.compute_covariance) ComputeCovariances(*network);
  summary.cameras_flagged = 0;
  for (const CameraSolution& c : solution_.cameras) summary.cameras_flagged += c.flagged ? 1 : 0;
  return solution_;
}

}  // namespace sepadj::reference

// ============================================================================
// Tests
// ============================================================================

namespace sepadj {
namespace {

using reference::ReferenceAdjuster;
using BlockMatrix6 = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 16, 16>;
using BlockVector6 = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, 16, 1>;

// --- Networks -------------------------------------------------------------------

struct Case {
  std::string name;
  SimOptions sim;
  std::function<void(Network*)> edit;  // may be empty
};

SimOptions Base(int cameras, int points, const char* start = "cold") {
  SimOptions o;
  o.cameras = cameras;
  o.points = points;
  o.layout = cameras <= 4 ? SimLayout::kConvergent : SimLayout::kRing;
  o.seed = 7;
  ApplyStartPreset(start, &o);
  return o;
}

std::vector<Case> Cases() {
  std::vector<Case> cases;
  // 61 points: not a multiple of any lane count, so groups are padded.
  cases.push_back({"opencv-distorted-free", Base(4, 61), {}});
  {
    SimOptions o = Base(4, 61);
    o.distortion = false;
    cases.push_back({"opencv-pinhole-free", o, {}});
  }
  {
    SimOptions o = Base(5, 61);
    o.model = CameraModel::kPhotogrammetric;
    cases.push_back({"photogrammetric-free", o, {}});
  }
  {
    SimOptions o = Base(4, 61);
    o.model = CameraModel::kPhotogrammetric;
    o.distortion = false;
    o.datum = SimDatum::kFixedControl;
    cases.push_back({"photogrammetric-pinhole-fixed-control", o, {}});
  }
  {
    SimOptions o = Base(6, 80, "warm");
    o.adjust_intrinsics = {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"};
    cases.push_back({"opencv-self-calibration", o, {}});
  }
  {
    SimOptions o = Base(6, 80, "warm");
    o.model = CameraModel::kPhotogrammetric;
    o.adjust_intrinsics = {"c_mm", "xp_mm", "yp_mm", "k1", "k2", "b1"};
    cases.push_back({"photogrammetric-self-calibration", o, {}});
  }
  {
    SimOptions o = Base(5, 80, "warm");
    o.shared_intrinsics = true;
    o.adjust_intrinsics = {"fx", "fy", "k1", "k2"};
    cases.push_back({"opencv-intrinsics-group", o, {}});
  }
  {
    SimOptions o = Base(5, 80, "warm");
    o.model = CameraModel::kPhotogrammetric;
    o.shared_intrinsics = true;
    o.adjust_intrinsics = {"c_mm", "k1"};
    o.datum = SimDatum::kWeightedControl;
    cases.push_back({"photogrammetric-intrinsics-group-weighted-control", o, {}});
  }
  {
    SimOptions o = Base(4, 61);
    o.datum = SimDatum::kFixedControl;
    cases.push_back({"fixed-control", o, {}});
  }
  {
    SimOptions o = Base(4, 61);
    o.datum = SimDatum::kWeightedControl;
    cases.push_back({"weighted-control", o, {}});
  }
  {
    SimOptions o = Base(4, 61);
    o.datum = SimDatum::kWeightedControl;
    o.control_points = 8;
    // Partially fixed control: some coordinates weighted, some fixed.
    cases.push_back({"partially-fixed-control", o, [](Network* net) {
                       int k = 0;
                       for (Point& p : net->points) {
                         if (!p.is_control) continue;
                         p.control.sigma[k % 3] = 0;
                         if (k % 2 == 0) p.control.sigma[(k + 1) % 3] = 0;
                         p.xyz[k % 3] = p.control.xyz[k % 3];
                         if (k % 2 == 0) p.xyz[(k + 1) % 3] = p.control.xyz[(k + 1) % 3];
                         ++k;
                       }
                     }});
  }
  {
    SimOptions o = Base(5, 61);
    o.datum = SimDatum::kFixedCameras;
    cases.push_back({"fixed-cameras", o, {}});
  }
  {
    SimOptions o = Base(5, 80, "warm");
    o.datum = SimDatum::kFixedCameras;
    o.adjust_intrinsics = {"fx", "fy", "cx", "cy"};
    cases.push_back({"fixed-cameras-self-calibration", o, {}});
  }
  {
    SimOptions o = Base(8, 150);
    o.visibility = 0.5;
    cases.push_back({"partial-visibility", o, {}});
  }
  {
    SimOptions o = Base(16, 120, "warm");
    o.visibility = 0.7;
    o.datum = SimDatum::kFixedControl;
    cases.push_back({"16-cameras-partial-visibility-control", o, {}});
  }
  {
    // Camera 0 without distortion: a pinhole kernel next to distorted ones.
    SimOptions o = Base(4, 61, "warm");
    cases.push_back({"mixed-kinds", o, [](Network* net) {
                       Intrinsics& k = net->cameras[0].intrinsics;
                       using namespace opencv_index;
                       k[kK1] = k[kK2] = k[kK3] = k[kP1] = k[kP2] = 0;
                     }});
  }
  {
    // A point observed twice by the same camera.
    SimOptions o = Base(4, 61, "warm");
    cases.push_back({"duplicate-observations", o, [](Network* net) {
                       for (int k : {0, 7, 30}) {
                         Observation dup = net->observations[k];
                         dup.uv += Eigen::Vector2d(0.03, -0.02);
                         net->observations.push_back(dup);
                       }
                     }});
  }
  return cases;
}

SimulatedNetwork Simulate(const Case& c) {
  auto sim = SimulateNetwork(c.sim);
  EXPECT_TRUE(sim.ok()) << c.name << ": " << (sim.ok() ? "" : sim.error().message);
  SimulatedNetwork out = std::move(sim).value();
  if (c.edit) c.edit(&out.network);
  return out;
}

// --- Comparison -------------------------------------------------------------------

// Largest difference of the states, each kind of unknown relative to its own
// scale: coordinates to the largest |coordinate|, translations to the
// largest |t|, rotations absolutely (entries in [-1, 1]), intrinsics to the
// magnitude of each value, at least 1 (distortion terms are small and
// dimensionless: 1e-12 absolute on k1 is 1e-12 f r^3 pixels).
struct StateDiff {
  double points = 0, rotations = 0, translations = 0, intrinsics = 0;
  double Max() const { return std::max({points, rotations, translations, intrinsics}); }
};

StateDiff Compare(const Network& a, const Network& b) {
  StateDiff d;
  double point_scale = 1, t_scale = 1;
  for (const Point& p : a.points) point_scale = std::max(point_scale, p.xyz.cwiseAbs().maxCoeff());
  for (const Camera& c : a.cameras) {
    t_scale = std::max(t_scale, c.cam_from_world.translation.cwiseAbs().maxCoeff());
  }
  for (size_t i = 0; i < a.points.size(); ++i) {
    d.points =
        std::max(d.points, (a.points[i].xyz - b.points[i].xyz).cwiseAbs().maxCoeff() / point_scale);
  }
  for (size_t j = 0; j < a.cameras.size(); ++j) {
    const Camera &ca = a.cameras[j], &cb = b.cameras[j];
    d.rotations =
        std::max(d.rotations,
                 (ca.cam_from_world.rotation - cb.cam_from_world.rotation).cwiseAbs().maxCoeff());
    d.translations = std::max(
        d.translations,
        (ca.cam_from_world.translation - cb.cam_from_world.translation).cwiseAbs().maxCoeff() /
            t_scale);
    for (int q = 0; q < kMaxIntrinsics; ++q) {
      const double scale = std::max(std::abs(ca.intrinsics[q]), 1.0);
      d.intrinsics = std::max(d.intrinsics, std::abs(ca.intrinsics[q] - cb.intrinsics[q]) / scale);
    }
  }
  return d;
}

double Rel(double a, double b) {
  if (a == b) return 0;  // also both infinite
  if (std::isnan(a) && std::isnan(b)) return 0;
  return std::abs(a - b) / std::max({std::abs(a), std::abs(b), 1e-300});
}

template <class A>
double RelNorm(const A& a, const A& b) {
  if (a.hasNaN() && b.hasNaN()) return 0;  // phi infinite: sigma0 too
  if (a == b) return 0;
  return (a - b).norm() / std::max({a.norm(), b.norm(), 1e-300});
}

// How far two solutions of the same problem are apart, per reported figure.
struct SolutionDiff {
  double state = 0;           // Compare().Max()
  double phi = 0;             // relative: phi, sigma0, each iteration's phi
  double max_correction = 0;  // per iteration, relative to the coordinate scale
  double residual = 0;        // px, relative to max(1, |r|)
  double covariance = 0;      // relative: point covariances, camera sigmas
  double angle_sigma = 0;     // relative: omega-phi-kappa sigmas
};

SolutionDiff Measure(const Network& an, const Solution& a, const Network& bn, const Solution& b) {
  SolutionDiff d;
  d.state = Compare(an, bn).Max();
  d.phi = std::max(Rel(a.summary.phi, b.summary.phi), Rel(a.summary.sigma0, b.summary.sigma0));
  double scale = 1;
  for (const Point& p : an.points) scale = std::max(scale, p.xyz.cwiseAbs().maxCoeff());
  const size_t n = std::min(a.summary.history.size(), b.summary.history.size());
  for (size_t k = 0; k < n; ++k) {
    const IterationRecord &ra = a.summary.history[k], &rb = b.summary.history[k];
    d.phi = std::max(d.phi, Rel(ra.phi, rb.phi));
    d.max_correction =
        std::max(d.max_correction, std::abs(ra.max_correction - rb.max_correction) / scale);
  }
  for (size_t i = 0; i < a.points.size(); ++i) {
    d.covariance = std::max(d.covariance, RelNorm(a.points[i].covariance, b.points[i].covariance));
  }
  for (size_t j = 0; j < a.cameras.size(); ++j) {
    const CameraSolution &ca = a.cameras[j], &cb = b.cameras[j];
    d.covariance = std::max(d.covariance, RelNorm(ca.sigma_center, cb.sigma_center));
    d.angle_sigma = std::max(d.angle_sigma,
                             RelNorm(ca.sigma_omega_phi_kappa_rad, cb.sigma_omega_phi_kappa_rad));
    for (int q = 0; q < kMaxIntrinsics; ++q) {
      d.covariance = std::max(d.covariance, Rel(ca.sigma_intrinsics[q], cb.sigma_intrinsics[q]));
    }
  }
  for (size_t o = 0; o < a.observations.size(); ++o) {
    const Eigen::Vector2d &ra = a.observations[o].residual_px, &rb = b.observations[o].residual_px;
    d.residual = std::max(
        d.residual, (ra - rb).cwiseAbs().maxCoeff() / std::max(1.0, ra.cwiseAbs().maxCoeff()));
  }
  return d;
}

// Tolerances. The fast path sums in another order, uses FMAs and
// closed-form solves, so it agrees with the reference to rounding; how far
// rounding carries depends on the problem: Anderson's least squares and the
// ill-conditioned self-calibration blocks amplify it, phi away from its
// minimum moves at first order with the state, covariances are inverses of
// blocks. So each figure may differ by kSafety times what 1 ulp of noise on
// the image coordinates does to the reference itself on the same case, and
// never needs to be closer than the floors: the brief's ~1e-12 relative for
// states and phi. A real bug (a wrong Jacobian entry, a missing term, a
// skipped observation) gives differences of 1e-6 and more.
constexpr double kSafety = 30;
SolutionDiff Floors() {
  SolutionDiff f;
  f.state = 1e-12;
  f.phi = 1e-12;
  f.max_correction = 1e-12;
  f.residual = 1e-9;  // px
  f.covariance = 1e-10;
  // PoseSigmas differentiates omega-phi-kappa by central differences with a
  // 1e-6 rad step: a rotation difference of 1e-15 becomes 1e-9.
  f.angle_sigma = 1e-8;
  return f;
}

// What 1 ulp of noise on the image coordinates does to the reference, for
// each of `iterations` (the options' max_iterations), as tolerances, from
// `kinds` kinds of noise (all coordinates up; all down; alternating). One
// sample of a chaotic quantity can be far below its typical size: a
// converged self-calibration (many sweeps, phi tolerance 1e-9) drew one 45x
// below the kernel's rounding difference on one machine, the three
// together within the safety factor; a few sweeps are not chaotic yet.
SolutionDiff Tolerances(const Network& start, AdjustmentOptions options,
                        std::span<const int> iterations, int kinds = 1) {
  SolutionDiff t;
  for (int k : iterations) {
    options.max_iterations = k;
    Network a = start;
    ReferenceAdjuster ra(options);
    EXPECT_TRUE(ra.Prepare(a).ok());
    const Solution sa = ra.Solve(&a);
    for (int kind = 0; kind < kinds; ++kind) {
      Network b = start;
      for (size_t o = 0; o < b.observations.size(); ++o) {
        const double up = kind == 0 || (kind == 2 && o % 2 == 0) ? 1 : -1;
        b.observations[o].uv *= 1.0 + up * 2e-16;
      }
      ReferenceAdjuster rb(options);
      EXPECT_TRUE(rb.Prepare(b).ok());
      const Solution sb = rb.Solve(&b);
      const SolutionDiff d = Measure(a, sa, b, sb);
      t.state = std::max(t.state, d.state);
      t.phi = std::max(t.phi, d.phi);
      t.max_correction = std::max(t.max_correction, d.max_correction);
      t.residual = std::max(t.residual, d.residual);
      t.covariance = std::max(t.covariance, d.covariance);
      t.angle_sigma = std::max(t.angle_sigma, d.angle_sigma);
    }
  }
  const SolutionDiff f = Floors();
  t.state = std::max(f.state, kSafety * t.state);
  t.phi = std::max(f.phi, kSafety * t.phi);
  t.max_correction = std::max(f.max_correction, kSafety * t.max_correction);
  t.residual = std::max(f.residual, kSafety * t.residual);
  t.covariance = std::max(f.covariance, kSafety * t.covariance);
  t.angle_sigma = std::max(f.angle_sigma, kSafety * t.angle_sigma);
  return t;
}

// Everything a Solve reports, fast against reference: discrete outcomes
// exactly, figures within `tol`.
void ExpectSameSolution(const std::string& what, const SolutionDiff& tol, const Network& ref_net,
                        const Solution& ref, const Network& fast_net, const Solution& fast) {
  SCOPED_TRACE(what);
  const Summary &rs = ref.summary, &fs = fast.summary;
  EXPECT_EQ(rs.iterations, fs.iterations);
  EXPECT_EQ(rs.termination, fs.termination);
  EXPECT_EQ(rs.converged, fs.converged);
  EXPECT_EQ(rs.redundancy, fs.redundancy);
  EXPECT_EQ(rs.points_flagged, fs.points_flagged);
  EXPECT_EQ(rs.cameras_flagged, fs.cameras_flagged);
  EXPECT_EQ(rs.outliers, fs.outliers);
  EXPECT_LE(Rel(rs.initial_phi, fs.initial_phi), Floors().phi);
  ASSERT_EQ(rs.history.size(), fs.history.size());
  for (size_t k = 0; k < rs.history.size(); ++k) {
    EXPECT_EQ(rs.history[k].iteration, fs.history[k].iteration);
  }
  for (size_t i = 0; i < ref.points.size(); ++i) {
    EXPECT_EQ(ref.points[i].flagged, fast.points[i].flagged) << "point " << i;
    EXPECT_EQ(ref.points[i].rays, fast.points[i].rays) << "point " << i;
  }
  for (size_t j = 0; j < ref.cameras.size(); ++j) {
    EXPECT_EQ(ref.cameras[j].flagged, fast.cameras[j].flagged) << "camera " << j;
  }
  for (size_t o = 0; o < ref.observations.size(); ++o) {
    EXPECT_EQ(ref.observations[o].used, fast.observations[o].used) << "observation " << o;
    EXPECT_EQ(ref.observations[o].outlier, fast.observations[o].outlier) << "observation " << o;
  }
  const SolutionDiff d = Measure(ref_net, ref, fast_net, fast);
  EXPECT_LE(d.state, tol.state);
  EXPECT_LE(d.phi, tol.phi);
  EXPECT_LE(d.max_correction, tol.max_correction);
  EXPECT_LE(d.residual, tol.residual);
  EXPECT_LE(d.covariance, tol.covariance);
  EXPECT_LE(d.angle_sigma, tol.angle_sigma);
}

// Solves a copy of `start` with both implementations.
struct Pair {
  Network ref_net, fast_net;
  Solution ref, fast;
};

Pair SolveBoth(const Network& start, const AdjustmentOptions& options) {
  Pair p{start, start, {}, {}};
  ReferenceAdjuster ref(options);
  EXPECT_TRUE(ref.Prepare(start).ok());
  p.ref = ref.Solve(&p.ref_net);
  // The reference has the three-block group step and always intersects
  // first; the joint step (joint_group_step) and the resection first from a
  // far start (resection_first_from_far_start) are checked against the
  // bundle adjustment in adjustment_methods_test.cc.
  AdjustmentOptions fast_options = options;
  fast_options.joint_group_step = false;
  fast_options.resection_first_from_far_start = false;
  SeparateAdjuster fast(fast_options);
  EXPECT_TRUE(fast.Prepare(start).ok());
  p.fast = fast.Solve(&p.fast_net);
  return p;
}

// Per-iteration states: k sweeps (iterations) of each, from the same start,
// for k = 1..max_sweeps.
void ExpectSameIterates(const Case& c, Method method, int max_sweeps) {
  const SimulatedNetwork sim = Simulate(c);
  AdjustmentOptions options;
  options.method = method;
  options.phi_tolerance = 0;
  std::vector<int> ks;
  for (int k = 1; k <= max_sweeps; ++k) ks.push_back(k);
  const SolutionDiff tol = Tolerances(sim.network, options, ks);
  SolutionDiff worst;
  for (int k : ks) {
    options.max_iterations = k;
    const Pair p = SolveBoth(sim.network, options);
    ExpectSameSolution(c.name + " " + std::string(MethodName(method)) + " after " +
                           std::to_string(k) + " iterations",
                       tol, p.ref_net, p.ref, p.fast_net, p.fast);
    const SolutionDiff d = Measure(p.ref_net, p.ref, p.fast_net, p.fast);
    worst.state = std::max(worst.state, d.state);
    worst.phi = std::max(worst.phi, d.phi);
  }
  std::printf("%-48s %-11s state %.1e (allowed %.0e)  phi %.1e (allowed %.0e)\n", c.name.c_str(),
              std::string(MethodName(method)).c_str(), worst.state, tol.state, worst.phi, tol.phi);
}

TEST(SweepKernel, PlainSweepsMatchReference) {
  for (const Case& c : Cases()) ExpectSameIterates(c, Method::kSeparate, 8);
}

TEST(SweepKernel, AcceleratedIterationsMatchReference) {
  for (const Case& c : Cases()) ExpectSameIterates(c, Method::kAccelerated, 6);
}

TEST(SweepKernel, ConvergedSolveMatchesReference) {
  for (const Case& c : Cases()) {
    const SimulatedNetwork sim = Simulate(c);
    for (Method m : {Method::kSeparate, Method::kAccelerated}) {
      AdjustmentOptions options;
      options.method = m;
      options.max_iterations = m == Method::kSeparate ? 60 : 100;
      options.phi_tolerance = 1e-9;
      const Pair p = SolveBoth(sim.network, options);
      const int k[] = {options.max_iterations};
      // Both stop at the same iteration; the states agree to rounding.
      ExpectSameSolution(c.name + " converged " + std::string(MethodName(m)),
                         Tolerances(sim.network, options, k, 3), p.ref_net, p.ref, p.fast_net,
                         p.fast);
    }
  }
}

TEST(SweepKernel, OutlierRoundsMatchReference) {
  for (SimDatum datum : {SimDatum::kFree, SimDatum::kWeightedControl}) {
    SimOptions o = Base(6, 120, "warm");
    o.datum = datum;
    o.gross_error_fraction = 0.03;
    o.gross_error_px = 3;
    const SimulatedNetwork sim = Simulate({"outliers", o, {}});
    for (Method m : {Method::kSeparate, Method::kAccelerated}) {
      AdjustmentOptions options;
      options.method = m;
      options.max_iterations = 40;
      options.phi_tolerance = 1e-9;
      options.drop_outliers = true;
      const Pair p = SolveBoth(sim.network, options);
      if (std::getenv("DBG")) {
        for (size_t k = 0;
             k < std::max(p.ref.summary.history.size(), p.fast.summary.history.size()); ++k) {
          std::printf("%3zu ref %.12g  fast %.12g\n", k,
                      k < p.ref.summary.history.size() ? p.ref.summary.history[k].phi : 0.0,
                      k < p.fast.summary.history.size() ? p.fast.summary.history[k].phi : 0.0);
        }
      }
      int dropped = 0;  // the outlier rounds did run
      for (const ObservationSolution& o : p.ref.observations) dropped += o.used ? 0 : 1;
      EXPECT_GT(dropped, 0);
      const int k[] = {options.max_iterations};
      ExpectSameSolution(
          "outliers " + std::string(DatumName(datum)) + " " + std::string(MethodName(m)),
          Tolerances(sim.network, options, k), p.ref_net, p.ref, p.fast_net, p.fast);
    }
  }
}

TEST(SweepKernel, DegenerateBlocksTakeTheExactPath) {
  // Singular and nearly singular blocks, which the closed forms leave to the
  // exact reference test, which flags them.
  SimOptions o = Base(4, 61, "warm");
  SimulatedNetwork sim = Simulate({"degenerate", o, {}});
  Network& net = sim.network;
  Point lonely = net.points[3];
  lonely.id = 100000;
  lonely.xyz += Eigen::Vector3d(5, -3, 2);
  net.points.push_back(lonely);
  Observation obs;
  obs.camera = 1;
  obs.point = static_cast<int>(net.points.size()) - 1;
  const Eigen::Vector3d xc = net.cameras[1].cam_from_world * lonely.xyz;
  obs.uv = *Project(net.cameras[1].intrinsics, xc);
  obs.sigma_px = Eigen::Vector2d(0.05, 0.05);
  net.observations.push_back(obs);
  // A point seen by camera 0 and by a twin of camera 0 1 mm beside it
  // only: nearly parallel rays, a block with a pivot ratio ~1e-7, which
  // the threshold below flags robustly (a ratio near the threshold would be
  // decided by rounding, see ConditionThresholdFlagsTheSameCameras).
  const int parallel = 10;
  Camera twin = net.cameras[0];
  twin.id = "twin";
  twin.cam_from_world.translation += Eigen::Vector3d(1, 0, 0);
  net.cameras.push_back(twin);
  {
    std::vector<Observation> kept;
    for (const Observation& ob : net.observations) {
      if (ob.point != parallel || ob.camera == 0) kept.push_back(ob);
    }
    Observation e;
    e.camera = static_cast<int>(net.cameras.size()) - 1;
    e.point = parallel;
    e.uv = *Project(twin.intrinsics, twin.cam_from_world * net.points[parallel].xyz);
    e.sigma_px = Eigen::Vector2d(0.05, 0.05);
    kept.push_back(e);
    net.observations = kept;
  }
  // A camera that sees two points only: a singular 6x6 block.
  Camera extra = net.cameras[0];
  extra.id = "extra";
  extra.cam_from_world.translation += Eigen::Vector3d(10, 0, 0);
  net.cameras.push_back(extra);
  for (int i : {0, 1}) {
    Observation e;
    e.camera = static_cast<int>(net.cameras.size()) - 1;
    e.point = i;
    e.uv = *Project(extra.intrinsics, extra.cam_from_world * net.points[i].xyz);
    e.sigma_px = Eigen::Vector2d(0.05, 0.05);
    net.observations.push_back(e);
  }
  for (Method m : {Method::kSeparate, Method::kAccelerated}) {
    AdjustmentOptions options;
    options.method = m;
    options.max_iterations = 20;
    options.min_reciprocal_condition = 1e-5;
    const Pair p = SolveBoth(net, options);
    EXPECT_EQ(p.fast.summary.points_flagged, 2);
    EXPECT_TRUE(p.fast.points.back().flagged);
    EXPECT_TRUE(p.fast.points[parallel].flagged);
    EXPECT_EQ(p.fast.summary.cameras_flagged, 2);  // the twin sees one point
    EXPECT_TRUE(p.fast.cameras.back().flagged);
    const int k[] = {options.max_iterations};
    ExpectSameSolution("degenerate " + std::string(MethodName(m)), Tolerances(net, options, k),
                       p.ref_net, p.ref, p.fast_net, p.fast);
  }
}

// The scaled LDLT pivot ratio SolveBlock tests, of every point's 3x3 and
// every camera's 6x6 pose block at the network's current state (all
// observations used).
struct BlockRatios {
  std::vector<double> points, cameras;
};

template <class Matrix>
double PivotRatio(const Matrix& n) {
  const auto d = n.diagonal().cwiseSqrt().cwiseInverse().eval();
  const Matrix scaled = d.asDiagonal() * n * d.asDiagonal();
  const Eigen::LDLT<Matrix> ldlt(scaled);
  return ldlt.vectorD().minCoeff() / ldlt.vectorD().maxCoeff();
}

BlockRatios Ratios(const Network& net) {
  std::vector<Eigen::Matrix3d> u(net.points.size(), Eigen::Matrix3d::Zero());
  std::vector<Eigen::Matrix<double, 6, 6>> v(net.cameras.size(),
                                             Eigen::Matrix<double, 6, 6>::Zero());
  for (const Observation& obs : net.observations) {
    const Camera& cam = net.cameras[obs.camera];
    const Eigen::Vector3d xc = cam.cam_from_world * net.points[obs.point].xyz;
    Eigen::Vector2d r;
    Eigen::Matrix<double, 2, 3> dp;
    if (!ObservationResidual(cam.intrinsics, xc, obs.uv, &r, &dp, nullptr)) continue;
    const Eigen::Vector2d w = obs.sigma_px.array().square().inverse();
    const Eigen::Matrix<double, 2, 3> a = dp * cam.cam_from_world.rotation;
    u[obs.point].noalias() += a.transpose() * w.asDiagonal() * a;
    Eigen::Matrix<double, 2, 6> jp;
    jp.leftCols<3>() = -dp * Skew(xc);
    jp.rightCols<3>() = dp;
    v[obs.camera].noalias() += jp.transpose() * w.asDiagonal() * jp;
  }
  BlockRatios ratios;
  for (const auto& m : u) ratios.points.push_back(PivotRatio(m));
  for (const auto& m : v) ratios.cameras.push_back(PivotRatio(m));
  return ratios;
}

TEST(SweepKernel, ConditionThresholdFlagsTheSameCameras) {
  // With a demanding min_reciprocal_condition the pose blocks are near the
  // threshold: the closed form must leave every one the reference would
  // reject to the exact test, and flag the same.
  //
  // A block's pivot ratio moves while the network is solved (here by up
  // to 20 %), so each block has an interval: its ratios at the start and
  // at the end of an unthresholded solve, widened by 5 % each way. The
  // thresholds are placed in the gaps between the intervals, so that
  // which blocks fall below is decided by the geometry and not by the
  // last bits of rounding: at a threshold within rounding of a ratio,
  // both implementations, or one of them built at another optimisation
  // level, may decide either way (for the 3x3 point blocks, whose
  // Jacobi-scaled diagonal is unity, even the pivot order of Eigen's LDLT
  // is decided by rounding).
  //
  // Thresholds above every camera are left out: with all cameras flagged
  // only the points move, and when phi stops falling is again a matter of
  // rounding. The two networks were chosen for gaps that flag some of
  // their cameras and not others.
  struct Geometry {
    int cameras;
    double visibility;
  };
  for (const Geometry g : {Geometry{3, 0.7}, Geometry{6, 0.5}}) {
    SimOptions o = Base(g.cameras, 120, "warm");
    o.visibility = g.visibility;
    o.seed = 9;
    const SimulatedNetwork sim = Simulate({"threshold", o, {}});
    AdjustmentOptions loose;
    loose.max_iterations = 6;
    loose.min_reciprocal_condition = 1e-6;
    const Pair unthresholded = SolveBoth(sim.network, loose);
    const BlockRatios start = Ratios(sim.network), end = Ratios(unthresholded.ref_net);
    struct Interval {
      double lo, hi;
    };
    std::vector<Interval> points, cameras;
    for (size_t i = 0; i < start.points.size(); ++i) {
      points.push_back({std::min(start.points[i], end.points[i]) / 1.05,
                        std::max(start.points[i], end.points[i]) * 1.05});
    }
    for (size_t j = 0; j < start.cameras.size(); ++j) {
      cameras.push_back({std::min(start.cameras[j], end.cameras[j]) / 1.05,
                         std::max(start.cameras[j], end.cameras[j]) * 1.05});
    }
    std::vector<Interval> all = points;
    all.insert(all.end(), cameras.begin(), cameras.end());
    std::sort(all.begin(), all.end(),
              [](const Interval& a, const Interval& b) { return a.lo < b.lo; });
    double camera_high = 0;
    for (const Interval& c : cameras) camera_high = std::max(camera_high, c.hi);
    // Thresholds: the middle of every gap between the merged intervals up
    // to the first one above the strongest camera.
    std::vector<double> thresholds = {1e-6};
    double covered = all.front().hi;
    for (size_t k = 1; k < all.size() && covered <= camera_high; ++k) {
      if (all[k].lo > covered) thresholds.push_back(std::sqrt(covered * all[k].lo));
      covered = std::max(covered, all[k].hi);
    }
    int thresholds_flagging_cameras = 0;
    for (double rcond : thresholds) {
      int expected_cameras = 0, expected_points = 0;
      for (const Interval& c : cameras) expected_cameras += c.hi < rcond;
      for (const Interval& p : points) expected_points += p.hi < rcond;
      if (expected_cameras == g.cameras) continue;
      for (Method m : {Method::kSeparate, Method::kAccelerated}) {
        AdjustmentOptions options;
        options.method = m;
        options.max_iterations = 6;
        options.phi_tolerance = 0;  // phi may stall at rounding level: run all 6
        options.min_reciprocal_condition = rcond;
        const Pair p = SolveBoth(sim.network, options);
        const int k[] = {options.max_iterations};
        const std::string what =
            "rcond " + std::to_string(rcond) + " " + std::string(MethodName(m));
        ExpectSameSolution(what, Tolerances(sim.network, options, k), p.ref_net, p.ref, p.fast_net,
                           p.fast);
        // A flagged point's rays no longer count, so a camera can only lose
        // strength: at least the blocks weak on their own are flagged.
        EXPECT_GE(p.ref.summary.cameras_flagged, expected_cameras) << what;
        EXPECT_GE(p.ref.summary.points_flagged, expected_points) << what;
      }
      thresholds_flagging_cameras += expected_cameras > 0;
    }
    EXPECT_GE(thresholds_flagging_cameras, 1) << g.cameras << " cameras";  // the thresholds bit
  }
}

TEST(SweepKernel, PointBehindACameraIsANumericalFailureInBoth) {
  SimOptions o = Base(4, 61, "warm");
  SimulatedNetwork sim = Simulate({"behind", o, {}});
  Network& net = sim.network;
  // Move point 5 behind camera 0 (mirror it through the camera centre).
  const Eigen::Vector3d c = net.cameras[0].cam_from_world.Center();
  net.points[5].xyz = c - (net.points[5].xyz - c);
  for (Method m : {Method::kSeparate, Method::kAccelerated}) {
    AdjustmentOptions options;
    options.method = m;
    options.max_iterations = 5;
    const Pair p = SolveBoth(net, options);
    EXPECT_EQ(p.fast.summary.termination, Termination::kNumericalFailure);
    ExpectSameSolution("behind " + std::string(MethodName(m)), Floors(), p.ref_net, p.ref,
                       p.fast_net, p.fast);
  }
}

TEST(SweepKernel, ClosedFormBlockSolveDecidesLikeTheReference) {
  std::mt19937_64 rng(3);
  std::normal_distribution<double> normal;
  int fast_accepted = 0, declined = 0;
  for (int trial = 0; trial < 4000; ++trial) {
    // Random SPD 6x6 with a condition number from 1 to 1e18.
    Eigen::Matrix<double, 6, 6> q, a;
    for (int i = 0; i < 36; ++i) q.data()[i] = normal(rng);
    const Eigen::HouseholderQR<Eigen::Matrix<double, 6, 6>> qr(q);
    const Eigen::Matrix<double, 6, 6> basis = qr.householderQ();
    Eigen::Matrix<double, 6, 1> lambda, g;
    const double log_cond = 18.0 * (trial % 100) / 99.0;
    for (int i = 0; i < 6; ++i) lambda[i] = std::pow(10.0, -log_cond * i / 5.0);
    a = basis * lambda.asDiagonal() * basis.transpose();
    // Badly scaled unknowns, as a pose block (radians vs mm).
    Eigen::Matrix<double, 6, 1> s;
    for (int i = 0; i < 6; ++i) s[i] = std::pow(10.0, 3.0 * normal(rng));
    a = s.asDiagonal() * a * s.asDiagonal();
    for (int i = 0; i < 6; ++i) g[i] = normal(rng);
    Eigen::Matrix<double, 6, 1> x_fast;
    BlockMatrix6 n = a;
    BlockVector6 x_ref;
    const bool ref_ok = sweep::SolveBlock(n, BlockVector6(g), 1e-12, &x_ref);
    if (sweep::SolveBlockFast<6>(a, g, 1e-12, &x_fast)) {
      ++fast_accepted;
      EXPECT_TRUE(ref_ok) << "trial " << trial;  // never accepts what the reference rejects
      if (ref_ok) {
        // Both are backward stable: they agree to about cond * eps.
        const double cond = std::pow(10.0, log_cond);
        EXPECT_LE((x_fast - x_ref).norm(), 1e-13 * cond * x_ref.norm() + 1e-300) << trial;
      }
    } else {
      ++declined;
    }
  }
  EXPECT_GT(fast_accepted, 1000);
  EXPECT_GT(declined, 100);
}

// The one-pass Anderson system against the formulas it fuses, for every history length and state
// sizes that leave a tail.
TEST(SweepKernel, AndersonSystemMatchesTheDotProducts) {
  std::mt19937_64 rng(5);
  std::normal_distribution<double> normal;
  for (const int n : {1, 7, 333}) {
    for (int m = 1; m <= 16; ++m) {
      Eigen::MatrixXd f(n, m + 1);
      Eigen::VectorXd mu(n);
      for (int i = 0; i < n; ++i) {
        mu[i] = std::exp(normal(rng));
        for (int k = 0; k <= m; ++k) f(i, k) = normal(rng);
      }
      std::vector<const double*> fc(m + 1);
      for (int k = 0; k <= m; ++k) fc[k] = f.col(k).data();
      Eigen::MatrixXd gram = Eigen::MatrixXd::Constant(m, m, std::nan(""));
      Eigen::VectorXd rhs = Eigen::VectorXd::Constant(m, std::nan(""));
      sweep::AndersonSystem(fc.data(), m, mu.data(), n, gram.data(), m, rhs.data());
      Eigen::MatrixXd d(n, m);
      for (int q = 0; q < m; ++q) d.col(q) = mu.cwiseProduct(f.col(q) - f.col(q + 1));
      const Eigen::MatrixXd gram_ref = d.transpose() * d;
      const Eigen::VectorXd rhs_ref = d.transpose() * mu.cwiseProduct(f.col(0));
      const double scale = gram_ref.cwiseAbs().maxCoeff();
      EXPECT_LE((gram - gram_ref).cwiseAbs().maxCoeff(), 1e-13 * scale) << n << " " << m;
      EXPECT_LE((rhs - rhs_ref).cwiseAbs().maxCoeff(), 1e-13 * scale) << n << " " << m;
    }
  }
}

// The one-pass extrapolation against its formula, every history length, tails;
// a non-finite result anywhere is reported.
TEST(SweepKernel, AndersonCombineMatchesTheDifferenceForm) {
  std::mt19937_64 rng(6);
  std::normal_distribution<double> normal;
  for (const int n : {1, 7, 333}) {
    for (int m = 1; m <= 16; ++m) {
      Eigen::MatrixXd c(n, m + 1);
      Eigen::VectorXd g(n), gamma(m);
      for (int i = 0; i < n; ++i) {
        g[i] = normal(rng);
        for (int k = 0; k <= m; ++k) c(i, k) = normal(rng);
      }
      for (int q = 0; q < m; ++q) gamma[q] = 3.0 * normal(rng);
      std::vector<const double*> cc(m + 1);
      for (int k = 0; k <= m; ++k) cc[k] = c.col(k).data();
      Eigen::VectorXd out = Eigen::VectorXd::Constant(n, std::nan(""));
      ASSERT_TRUE(sweep::AndersonCombine(g.data(), cc.data(), gamma.data(), m, n, out.data()));
      Eigen::VectorXd ref = g;
      for (int q = 0; q < m; ++q) ref -= gamma[q] * (c.col(q) - c.col(q + 1));
      EXPECT_LE((out - ref).cwiseAbs().maxCoeff(), 1e-13 * (1.0 + ref.cwiseAbs().maxCoeff()))
          << n << " " << m;
      for (const double bad : {std::numeric_limits<double>::infinity(), std::nan("")}) {
        const int at = static_cast<int>(rng() % static_cast<uint64_t>(n));
        c(at, m) = bad;
        EXPECT_FALSE(sweep::AndersonCombine(g.data(), cc.data(), gamma.data(), m, n, out.data()))
            << n << " " << m << " at " << at;
        c(at, m) = 0.0;
      }
    }
  }
}

TEST(SweepKernel, SolveDoesNotAllocate) {
  SimOptions o = Base(6, 120, "warm");
  o.datum = SimDatum::kWeightedControl;
  o.gross_error_fraction = 0.02;
  o.shared_intrinsics = true;
  o.adjust_intrinsics = {"fx", "fy", "k1"};
  const SimulatedNetwork sim = Simulate({"alloc", o, {}});
  for (Method m : {Method::kSeparate, Method::kAccelerated}) {
    AdjustmentOptions options;
    options.method = m;
    options.max_iterations = 30;
    options.drop_outliers = true;
    SeparateAdjuster adjuster(options);
    ASSERT_TRUE(adjuster.Prepare(sim.network).ok());
    Network net = sim.network;
    adjuster.Solve(&net);  // warm-up (nothing to size, but be fair)
    net = sim.network;
    test_support::AllocationScope allocations;
    const Solution& s = adjuster.Solve(&net);
    EXPECT_EQ(allocations.count(), 0) << MethodName(m);
    EXPECT_GT(s.summary.iterations, 1);
  }
}

// The accelerated method's choice of the first block from a far start
// (AdjustmentOptions::resection_first_from_far_start) is real-time safe
// too, whichever block it chooses: cameras 2 deg off (the resection goes
// first: the first phi differs from the intersection-first solve's) and
// cameras exact with points 50 mm off (the intersection goes first).
TEST(SweepKernel, FirstBlockChoiceDoesNotAllocate) {
  SimOptions cameras_off = Base(8, 160, "cold");
  cameras_off.datum = SimDatum::kFixedControl;
  cameras_off.visibility = 0.5;
  SimOptions points_off = cameras_off;
  points_off.start_position_error = 0;
  points_off.start_angle_error_deg = 0;
  points_off.start_point_error = 50;
  for (int start = 0; start < 2; ++start) {
    const SimulatedNetwork sim =
        Simulate({"first-block", start == 0 ? cameras_off : points_off, {}});
    double first_phi[2] = {0, 0};
    for (int on = 0; on < 2; ++on) {
      AdjustmentOptions options;
      options.method = Method::kAccelerated;
      options.max_iterations = 20;
      options.resection_first_from_far_start = on == 1;
      SeparateAdjuster adjuster(options);
      ASSERT_TRUE(adjuster.Prepare(sim.network).ok());
      Network net = sim.network;
      adjuster.Solve(&net);  // warm-up
      net = sim.network;
      test_support::AllocationScope allocations;
      const Solution& s = adjuster.Solve(&net);
      EXPECT_EQ(allocations.count(), 0) << "option " << on;
      ASSERT_FALSE(s.summary.history.empty());
      first_phi[on] = s.summary.history.front().phi;
    }
    const bool resected_first = first_phi[0] != first_phi[1];
    EXPECT_EQ(resected_first, start == 0) << (start == 0 ? "cameras off" : "points off");
  }
}

}  // namespace
}  // namespace sepadj
