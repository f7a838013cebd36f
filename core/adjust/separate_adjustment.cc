#include "core/adjust/separate_adjustment.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <bit>
#include <chrono>
#include <cmath>
#include <limits>
#include <map>
#include <string>

#include "core/adjust/pose_covariance.h"
#include "core/geometry/rotation.h"

namespace sepadj {

namespace {

using Clock = std::chrono::steady_clock;
using sweep::InverseBlock;
using sweep::SolveBlock;
constexpr int kMaxBlock = 6 + kMaxIntrinsics;
using BlockMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxBlock, kMaxBlock>;
using BlockVector = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxBlock, 1>;
using Matrix6 = Eigen::Matrix<double, 6, 6>;
using Vector6 = Eigen::Matrix<double, 6, 1>;
using Matrix67 = Eigen::Matrix<double, 3, 7>;
using Matrix7 = Eigen::Matrix<double, 7, 7>;
using Vector7 = Eigen::Matrix<double, 7, 1>;

double Micros(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::micro>(b - a).count();
}

// RotationFromVector, with sin(t)/t and (1 - cos(t))/t^2 from their series
// for the small angles of corrections and Anderson states (|w| < 0.1: 7
// terms are exact to the last bit): cheaper than sin and cos and, unlike
// 1 - cos(t), free of cancellation. Same rotation to rounding.
Eigen::Matrix3d RotationFromCorrection(const Eigen::Vector3d& w) {
  const double t2 = w.squaredNorm();
  if (!(t2 < 1e-2)) return RotationFromVector(w);
  const double a =
      1.0 +
      t2 * (-1.0 / 6 +
            t2 * (1.0 / 120 +
                  t2 * (-1.0 / 5040 +
                        t2 * (1.0 / 362880 + t2 * (-1.0 / 39916800 + t2 * (1.0 / 6227020800.0))))));
  const double b =
      0.5 +
      t2 * (-1.0 / 24 +
            t2 * (1.0 / 720 +
                  t2 * (-1.0 / 40320 + t2 * (1.0 / 3628800 + t2 * (-1.0 / 479001600 +
                                                                   t2 * (1.0 / 87178291200.0))))));
  const Eigen::Matrix3d k = Skew(w);
  return Eigen::Matrix3d::Identity() + a * k + b * (k * k);
}

// VectorFromRotation, with atan(u)/u from its series for small rotations.
Eigen::Vector3d VectorFromCorrection(const Eigen::Matrix3d& r) {
  Eigen::Quaterniond q(r);
  q.normalize();
  if (q.w() < 0) q.coeffs() = -q.coeffs();
  const Eigen::Vector3d xyz = q.vec();
  const double s = xyz.norm();
  if (s < 1e-12) return 2.0 * xyz;  // as VectorFromRotation
  const double u = s / q.w();
  if (!(u < 1e-2)) return xyz * (2.0 * std::atan2(s, q.w()) / s);
  // theta / s = 2 atan(s / w) / s = 2 atan(u) / (u w).
  const double u2 = u * u;
  const double atan_ratio =
      1.0 +
      u2 * (-1.0 / 3 +
            u2 * (1.0 / 5 + u2 * (-1.0 / 7 + u2 * (1.0 / 9 + u2 * (-1.0 / 11 + u2 * (1.0 / 13))))));
  return xyz * (2.0 * atan_ratio / q.w());
}

// SolveBlock, through the closed form when that is sure to give the same
// decision (sweep_kernel.h).
bool SolvePoseBlock(const Matrix6& v, const Vector6& b, double min_rcond, Vector6* delta) {
  if (sweep::SolveBlockFast<6>(v, b, min_rcond, delta)) return true;
  const BlockMatrix n = v;
  BlockVector x;
  if (!SolveBlock(n, BlockVector(b), min_rcond, &x)) return false;
  *delta = x;
  return true;
}

}  // namespace

SeparateAdjuster::SeparateAdjuster(const AdjustmentOptions& options) : options_(options) {}

Status SeparateAdjuster::SetOptions(const AdjustmentOptions& options) {
  if (Status s = options.Validate(); !s.ok()) return s;
  if (options.method == Method::kBundle) {
    return Error{"SeparateAdjuster: method must be separate or accelerated"};
  }
  options_ = options;
  // After Prepare: the history ring follows a new depth (an allocation,
  // here and not in a solve); its old entries are of no use then.
  const int slots = std::max(options_.anderson_depth, 1) + 1;
  if (state_size_ > 0 && f_hist_.cols() != slots) {
    f_hist_.setZero(state_size_, slots);
    g_hist_.setZero(state_size_, slots);
    history_ = 0;
    history_head_ = 0;
    carry_ready_ = false;
    carried_ = false;
  }
  return Status::Ok();
}

Status SeparateAdjuster::Prepare(const Network& network) {
  if (Status s = SetOptions(options_); !s.ok()) return s;
  n_cameras_ = static_cast<int>(network.cameras.size());
  n_points_ = static_cast<int>(network.points.size());
  n_observations_ = static_cast<int>(network.observations.size());
  free_network_ = IsFreeNetwork(network);
  parameter_count_ = ParameterCount(network);
  similarity_eig_.Resize(7);

  // Observation index (CSR) by camera, for the generic paths.
  std::vector<int> point_obs_begin(n_points_ + 1, 0), point_obs(n_observations_);
  camera_obs_begin_.assign(n_cameras_ + 1, 0);
  for (const Observation& o : network.observations) {
    if (o.camera < 0 || o.camera >= n_cameras_ || o.point < 0 || o.point >= n_points_) {
      return Error{
          "SeparateAdjuster: observation refers to a camera or point "
          "out of range (validate the network first)"};
    }
    ++point_obs_begin[o.point + 1];
    ++camera_obs_begin_[o.camera + 1];
  }
  for (int i = 0; i < n_points_; ++i) point_obs_begin[i + 1] += point_obs_begin[i];
  for (int j = 0; j < n_cameras_; ++j) camera_obs_begin_[j + 1] += camera_obs_begin_[j];
  camera_obs_.resize(n_observations_);
  {
    std::vector<int> pfill(point_obs_begin.begin(), point_obs_begin.end() - 1);
    std::vector<int> cfill(camera_obs_begin_.begin(), camera_obs_begin_.end() - 1);
    for (int k = 0; k < n_observations_; ++k) {
      const Observation& o = network.observations[k];
      point_obs[pfill[o.point]++] = k;
      camera_obs_[cfill[o.camera]++] = k;
    }
  }
  weight_.resize(n_observations_);  // filled by LoadValues
  active_rays_.assign(n_points_, 0);
  active_camera_obs_.assign(n_cameras_, 0);
  point_prior_.resize(n_points_);
  for (int i = 0; i < n_points_; ++i) {
    const Point& p = network.points[i];
    point_prior_[i] = p.is_control && !p.control.AllFixed() ? 1 : 0;
  }

  point_adjusted_mask_.resize(n_points_);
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
      return Error{"SeparateAdjuster: camera " + c.id + " adjusts too many intrinsics"};
    }
    if (!c.intrinsics_group.empty() && !c.adjust_intrinsics.empty()) {
      members[c.intrinsics_group].push_back(j);
    } else {
      b.n_own = static_cast<int>(c.adjust_intrinsics.size());
      std::copy(c.adjust_intrinsics.begin(), c.adjust_intrinsics.end(), b.own.begin());
    }
  }
  any_own_intrinsics_ = false;
  for (const CameraBlock& b : camera_blocks_)
    any_own_intrinsics_ = any_own_intrinsics_ || b.n_own > 0;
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

  control_points_.clear();
  weighted_control_ = 0;
  for (int i = 0; i < n_points_; ++i) {
    const Point& p = network.points[i];
    if (!p.is_control) continue;
    control_points_.push_back(i);
    for (int a = 0; a < 3; ++a) weighted_control_ += p.control.IsFixed(a) ? 0 : 1;
  }

  // Similarity correction: the image residual between a moving camera and a
  // point that moves in full is invariant, and nothing moves between a fixed
  // camera and a point that does not move: only the rest enters its system
  // (sweep::PackedNetwork::SimilaritySystem).
  moving_control_points_.clear();
  for (int i = 0; i < n_points_; ++i) {
    if (network.points[i].is_control && similarity_mask_[i] != 0) {
      moving_control_points_.push_back(i);
    }
  }
  camera_moves_.resize(n_cameras_);
  group_delta0_.resize(n_cameras_);
  group_ainv_c_.resize(n_cameras_);
  group_eliminated_.assign(n_cameras_, 0);
  for (int j = 0; j < n_cameras_; ++j) camera_moves_[j] = camera_blocks_[j].pose_adjusted ? 1 : 0;

  FindLinkGroups(network);

  // Packed layout, camera state.
  {
    // The points the similarity correction holds in few groups (see Build).
    std::vector<unsigned char> held(n_points_);
    for (int i = 0; i < n_points_; ++i) held[i] = similarity_mask_[i] != 7u ? 1 : 0;
    packed_.Build(network, point_adjusted_mask_, held);
  }
  packed_.SetSimilarityMask(similarity_mask_);
  pose_.resize(n_cameras_);
  intrinsics_.resize(n_cameras_);
  params_.resize(n_cameras_);

  // Anderson state layout: the points in packed order (PackedNetwork::
  // PointState), cameras (6 + own), groups.
  int offset = packed_.PointStateSize();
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
  carry_ready_ = false;
  carried_ = false;
  last_active_.assign(n_observations_, 1);
  reference_rotation_.assign(n_cameras_, Eigen::Matrix3d::Identity());

  solution_.points.assign(n_points_, PointSolution{});
  solution_.cameras.assign(n_cameras_, CameraSolution{});
  solution_.observations.assign(n_observations_, ObservationSolution{});
  solution_.summary.history.clear();
  solution_.summary.history.reserve(
      static_cast<size_t>(options_.max_iterations) * (options_.max_outlier_rounds + 1) + 2);
  return Status::Ok();
}

// --- Packed state ---------------------------------------------------------------

void SeparateAdjuster::RefreshCamera(int j) {
  sweep::MakeCameraParams(pose_[j], intrinsics_[j], params_[j].kind,
                          camera_blocks_[j].accumulated(), &params_[j]);
}

void SeparateAdjuster::LoadValues(const Network& network) {
  for (int j = 0; j < n_cameras_; ++j) {
    const Camera& c = network.cameras[j];
    const CameraBlock& b = camera_blocks_[j];
    pose_[j] = c.cam_from_world;
    intrinsics_[j] = c.intrinsics;
    params_[j].kind = sweep::ChooseKind(c.intrinsics, b.n_own > 0 || b.group >= 0);
    RefreshCamera(j);
  }
  for (int k = 0; k < n_observations_; ++k) {
    weight_[k] = network.observations[k].sigma_px.array().square().inverse();
  }
  packed_.LoadValues(network, params_);
}

void SeparateAdjuster::StoreValues(Network* network) const {
  for (int i = 0; i < n_points_; ++i) network->points[i].xyz = packed_.PointXyz(i);
  for (int j = 0; j < n_cameras_; ++j) {
    network->cameras[j].cam_from_world = pose_[j];
    network->cameras[j].intrinsics = intrinsics_[j];
  }
}

sweep::PassResult SeparateAdjuster::Pass(bool last) {
  sweep::PassOptions o;
  o.min_reciprocal_condition = options_.min_reciprocal_condition;
  o.write_metric = options_.method == Method::kAccelerated && options_.anderson_depth > 0;
  o.stage_resection = !last;
  pass_ = packed_.Pass(params_, o);
  return pass_;
}

bool SeparateAdjuster::Residual(const Network& network, int o, Eigen::Vector3d* xc,
                                Eigen::Vector2d* r, Eigen::Matrix<double, 2, 3>* dp,
                                IntrinsicsJacobian* dk) const {
  const Observation& obs = network.observations[o];
  *xc = pose_[obs.camera] * packed_.PointXyz(obs.point);
  return ObservationResidual(intrinsics_[obs.camera], *xc, obs.uv, r, dp, dk);
}

// --- Resection ------------------------------------------------------------------

void SeparateAdjuster::UpdateCamera(int j, const double* delta, SweepFigures* figures) {
  const CameraBlock& block = camera_blocks_[j];
  const int pose = block.pose_adjusted ? 6 : 0;
  Rigid3& cam = pose_[j];
  if (pose) {
    const Eigen::Vector3d center = cam.Center();
    const Eigen::Matrix3d rot = RotationFromCorrection({delta[0], delta[1], delta[2]});
    cam.rotation = rot * cam.rotation;
    cam.translation = rot * cam.translation + Eigen::Vector3d(delta[3], delta[4], delta[5]);
    figures->max_correction =
        std::max(figures->max_correction, (cam.Center() - center).cwiseAbs().maxCoeff());
  }
  for (int q = 0; q < block.n_own; ++q) intrinsics_[j][block.own[q]] += delta[pose + q];
  RefreshCamera(j);
}

void SeparateAdjuster::ResectCameras(const Network& network, SweepFigures* figures) {
  const double min_rcond = options_.min_reciprocal_condition;
  // Pose-only cameras: the pass accumulated their systems at the new points;
  // solved kLanes at a time, the exact SolveBlock for what the closed form
  // does not accept.
  int batch[sweep::kLanes];
  int count = 0;
  const auto solve_batch = [&]() {
    double delta[6][sweep::kLanes], diagonal[6][sweep::kLanes];
    const sweep::LaneBits accepted =
        packed_.SolveCameraSystems(batch, count, min_rcond, delta, diagonal);
    for (int c = 0; c < count; ++c) {
      const int j = batch[c];
      const CameraBlock& block = camera_blocks_[j];
      for (int q = 0; q < 6; ++q) {
        metric_[block.state_offset + q] = std::sqrt(std::max(diagonal[q][c], 0.0));
      }
      double d[6];
      if ((accepted >> c) & 1u) {
        for (int q = 0; q < 6; ++q) d[q] = delta[q][c];
      } else {
        Matrix6 v;
        Vector6 b;
        packed_.CameraSystem(j, &v, &b);
        Vector6 x;
        if (!SolvePoseBlock(v, b, min_rcond, &x)) {
          solution_.cameras[j].flagged = true;
          continue;
        }
        for (int q = 0; q < 6; ++q) d[q] = x[q];
      }
      solution_.cameras[j].flagged = false;
      UpdateCamera(j, d, figures);
    }
    count = 0;
  };
  for (int j = 0; j < n_cameras_; ++j) {
    if (!camera_blocks_[j].accumulated()) continue;
    batch[count++] = j;
    if (count == sweep::kLanes) solve_batch();
  }
  if (count > 0) solve_batch();

  // Cameras with own interior unknowns (or only those): the generic path.
  for (int j = 0; j < n_cameras_; ++j) {
    const CameraBlock& block = camera_blocks_[j];
    const int size = block.size();
    if (size == 0 || block.accumulated()) continue;
    const int pose = block.pose_adjusted ? 6 : 0;
    if (hold_intrinsics_ && pose == 0) continue;  // nothing but intrinsics: held
    const int own = hold_intrinsics_ ? 0 : block.n_own;
    BlockMatrix v;
    BlockVector b;
    CameraNormals(network, j, pose != 0, block.own.data(), own, &v, &b);
    for (int q = 0; q < pose + own; ++q) {
      const int off = pose ? q : 6 + q;
      metric_[block.state_offset + off] = std::sqrt(std::max(v(q, q), 0.0));
    }
    BlockVector delta;
    if (!SolveBlock(v, b, min_rcond, &delta)) {
      solution_.cameras[j].flagged = true;
      continue;
    }
    solution_.cameras[j].flagged = false;
    if (own < block.n_own) {  // intrinsics held: no correction for them
      delta.conservativeResize(pose + block.n_own);
      delta.tail(block.n_own).setZero();
    }
    UpdateCamera(j, delta.data(), figures);
  }
}

void SeparateAdjuster::AdjustGroups(const Network& network, SweepFigures* figures) {
  const double min_rcond = options_.min_reciprocal_condition;
  IntrinsicsJacobian dk;
  const bool joint = options_.method == Method::kAccelerated && options_.joint_group_step;
  for (const GroupBlock& g : groups_) {
    if (joint && AdjustGroupJointly(network, g, figures)) continue;
    BlockMatrix n = BlockMatrix::Zero(g.n, g.n);
    BlockVector b = BlockVector::Zero(g.n);
    for (int m = g.cameras_begin; m < g.cameras_end; ++m) {
      const int j = group_cameras_[m];
      for (int k = camera_obs_begin_[j]; k < camera_obs_begin_[j + 1]; ++k) {
        const int o = camera_obs_[k];
        if (!solution_.observations[o].used ||
            packed_.PointFlagged(network.observations[o].point)) {
          continue;
        }
        Eigen::Vector3d xc;
        Eigen::Vector2d r;
        if (!Residual(network, o, &xc, &r, nullptr, &dk)) continue;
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
      const int j = group_cameras_[m];
      for (int q = 0; q < g.n; ++q) intrinsics_[j][g.intrinsics[q]] += delta[q];
      RefreshCamera(j);
    }
  }
}

// The group's cameras and its shared interior parameters k together, points
// held. Per camera j the normal equations of (pose_j, k) are
// [[A_j, C_j], [C_j^T, B_j]] with gradient (b_j, g_j); the poses are
// eliminated: (sum_j B_j - C_j^T A_j^-1 C_j) dk = -(sum_j g_j - C_j^T A_j^-1 b_j),
// then dpose_j = -A_j^-1 (b_j + C_j dk). A camera whose pose block is not
// solvable (or fixed) is held. Returns false (nothing changed) when the
// shared block is not solvable either: the caller falls back to the plain
// third block.
bool SeparateAdjuster::AdjustGroupJointly(const Network& network, const GroupBlock& g,
                                          SweepFigures* figures) {
  const double min_rcond = options_.min_reciprocal_condition;
  BlockMatrix shared_n = BlockMatrix::Zero(g.n, g.n);
  BlockVector shared_b = BlockVector::Zero(g.n);
  BlockVector plain_diagonal = BlockVector::Zero(g.n);
  for (int m = g.cameras_begin; m < g.cameras_end; ++m) {
    const int j = group_cameras_[m];
    const CameraBlock& block = camera_blocks_[j];
    const int pose = block.pose_adjusted && block.n_own == 0 ? 6 : 0;
    const int size = pose + g.n;
    if (size > kMaxBlock) return false;
    BlockMatrix n;
    BlockVector b;
    CameraNormals(network, j, pose != 0, g.intrinsics.data(), g.n, &n, &b);
    plain_diagonal += n.diagonal().tail(g.n);
    group_eliminated_[j] = 0;
    shared_n += n.bottomRightCorner(g.n, g.n);
    shared_b += b.tail(g.n);
    if (pose == 0) continue;
    const Matrix6 a = n.topLeftCorner<6, 6>();
    const Vector6 bj = b.head<6>();
    Vector6 delta0;
    if (!sweep::SolveBlock(a, bj, min_rcond, &delta0)) continue;  // held in this step
    const Matrix6 a_inverse = sweep::InverseBlock(a);
    group_delta0_[j] = delta0;
    group_ainv_c_[j].noalias() = a_inverse * n.topRightCorner(6, g.n);
    shared_n.noalias() -= n.topRightCorner(6, g.n).transpose() * group_ainv_c_[j];
    shared_b.noalias() += n.topRightCorner(6, g.n).transpose() * delta0;
    group_eliminated_[j] = 1;
  }
  BlockVector delta;
  if (!SolveBlock(shared_n, shared_b, min_rcond, &delta)) return false;
  // The metric of the shared block for Anderson: as the third block's.
  for (int q = 0; q < g.n; ++q) {
    metric_[g.state_offset + q] = std::sqrt(std::max(plain_diagonal[q], 0.0));
  }
  for (int m = g.cameras_begin; m < g.cameras_end; ++m) {
    const int j = group_cameras_[m];
    if (group_eliminated_[j]) {
      const Vector6 d = group_delta0_[j] - group_ainv_c_[j] * delta;
      UpdateCamera(j, d.data(), figures);
    }
    for (int q = 0; q < g.n; ++q) intrinsics_[j][g.intrinsics[q]] += delta[q];
    RefreshCamera(j);
  }
  return true;
}

// The normal equations of camera j's used observations (points flagged as
// unsolvable left out) in its pose (when `pose`), then the interior
// parameters intrinsics[0..count); sized and zeroed here.
void SeparateAdjuster::CameraNormals(const Network& network, int j, bool pose,
                                     const int* intrinsics, int count, BlockMatrix* n,
                                     BlockVector* b) const {
  const int size = (pose ? 6 : 0) + count;
  n->setZero(size, size);
  b->setZero(size);
  IntrinsicsJacobian dk;
  for (int k = camera_obs_begin_[j]; k < camera_obs_begin_[j + 1]; ++k) {
    const int o = camera_obs_[k];
    if (!solution_.observations[o].used || packed_.PointFlagged(network.observations[o].point)) {
      continue;
    }
    Eigen::Vector3d xc;
    Eigen::Vector2d r;
    Eigen::Matrix<double, 2, 3> dp;
    if (!Residual(network, o, &xc, &r, &dp, count > 0 ? &dk : nullptr)) continue;
    // d X_cam / d dw = -[X_cam]_x, d X_cam / d dt = I.
    Eigen::Matrix<double, 2, Eigen::Dynamic, 0, 2, kMaxBlock> jac(2, size);
    if (pose) {
      jac.leftCols<3>().noalias() = -dp * Skew(xc);
      jac.middleCols<3>(3) = dp;
    }
    const int first = pose ? 6 : 0;
    for (int q = 0; q < count; ++q) jac.col(first + q) = dk.col(intrinsics[q]);
    const Eigen::Matrix<double, 2, Eigen::Dynamic, 0, 2, kMaxBlock> wj =
        weight_[o].asDiagonal() * jac;
    n->noalias() += jac.transpose() * wj;
    b->noalias() += wj.transpose() * r;
  }
}

// --- Similarity correction ---------------------------------------------------

bool SeparateAdjuster::SimilarityCorrection(const Network& network, SweepFigures* figures) {
  if (link_groups_ > 1 && options_.similarity_per_camera_group) {
    return GroupSimilarityCorrection(network, figures);
  }
  if (free_network_) return false;
  // Centre of the similarity: the centroid of the points, for conditioning.
  const Eigen::Vector3d centre = packed_.PointSum() / std::max(n_points_, 1);

  // d S(X) / d (dT, dw, dlambda) = [I, -[X - c]_x, X - c]; `moving` keeps
  // the rows of the coordinates S moves, `fixed_part` the others.
  const auto h = [&](int i, Matrix67* moving, Matrix67* fixed_part) {
    const Eigen::Vector3d d = packed_.PointXyz(i) - centre;
    Matrix67 m;
    m.leftCols<3>().setIdentity();
    m.block<3, 3>(0, 3) = -Skew(d);
    m.col(6) = d;
    *moving = m;
    *fixed_part = m;
    const unsigned mask = similarity_mask_[i];
    for (int a = 0; a < 3; ++a) {
      if (mask & (1u << a)) {
        fixed_part->row(a).setZero();
      } else {
        moving->row(a).setZero();
      }
    }
  };
  Matrix7 n;
  Vector7 b;
  packed_.SimilaritySystem(params_, camera_moves_, centre, &n, &b);
  Matrix67 moving, fixed_part;
  for (const int i : moving_control_points_) {
    const Point& point = network.points[i];
    h(i, &moving, &fixed_part);
    const Eigen::Vector3d xyz = packed_.PointXyz(i);
    for (int a = 0; a < 3; ++a) {
      if (point.control.IsFixed(a)) continue;
      const double w = 1.0 / (point.control.sigma[a] * point.control.sigma[a]);
      n.noalias() += w * moving.row(a).transpose() * moving.row(a);
      b.noalias() += w * (xyz[a] - point.control.xyz[a]) * moving.row(a).transpose();
    }
  }
  // Pseudo-inverse of the Jacobi-scaled system: a datum that leaves some
  // freedom (which validation rejects) must not produce a wild step.
  Vector7 d = n.diagonal();
  if (!(d.maxCoeff() > 0)) return false;
  for (int q = 0; q < 7; ++q) d[q] = d[q] > 0 ? 1.0 / std::sqrt(d[q]) : 0.0;
  const Matrix7 scaled = d.asDiagonal() * n * d.asDiagonal();
  Vector7 s;
  // A well-posed datum (the usual case): the pivoted LDL^T, whose pivots
  // bound the eigenvalues; the eigen-decomposition only when they say the
  // system is near singular. Same solution to rounding, 10x cheaper.
  const Eigen::LDLT<Matrix7> ldlt(scaled);
  const Vector7 pivots = ldlt.vectorD();
  if (ldlt.info() == Eigen::Success && pivots.minCoeff() > 1e-8 * pivots.maxCoeff()) {
    s = -(d.asDiagonal() * ldlt.solve(d.asDiagonal() * b));
  } else {
    if (!similarity_eig_.Compute(scaled)) return false;
    const Vector7 scaled_b = d.asDiagonal() * b;
    similarity_eig_.PseudoSolve(scaled_b, 1e-10, s);
    s = -(d.asDiagonal() * s);
  }
  if (!s.allFinite()) return false;

  Similarity3 sim;
  sim.scale = 1.0 + s[6];
  sim.rotation = RotationFromCorrection(s.segment<3>(3));
  sim.translation = centre + s.head<3>() - sim.scale * (sim.rotation * centre);
  figures->max_correction =
      std::max(figures->max_correction,
               packed_.TransformSimilarityPoints(sim.scale * sim.rotation, sim.translation));
  for (int j = 0; j < n_cameras_; ++j) {
    if (!camera_blocks_[j].pose_adjusted) continue;
    pose_[j] = TransformCamFromWorld(pose_[j], sim);
    RefreshCamera(j);
  }
  return true;
}

// Weakly linked groups: cameras joined where they share at least this
// fraction of the smaller one's distinct points (and >= 3). Partial
// visibility 0.3-0.5 in one cell shares 30-50 %; a handful of link points
// between groups of hundreds, 1-5 %.
constexpr double kStrongLinkFraction = 0.2;
constexpr int kMaxLinkGroups = 16;
// Points seen from two or more groups (the link) get their own correction
// in the groups' system when there are at most this many of them.
constexpr int kMaxFreeLinkPoints = 64;

void SeparateAdjuster::FindLinkGroups(const Network& network) {
  link_groups_ = 1;
  link_obs_.clear();
  link_dim_ = 0;
  camera_link_group_.assign(n_cameras_, -1);
  point_link_group_.assign(n_points_, 0);
  point_link_index_.assign(n_points_, -1);
  std::vector<std::vector<int>> cameras_of_point(n_points_);
  for (const Observation& o : network.observations) cameras_of_point[o.point].push_back(o.camera);
  std::vector<int> seen(n_cameras_, 0), shared(static_cast<size_t>(n_cameras_) * n_cameras_, 0);
  for (std::vector<int>& cams : cameras_of_point) {
    std::sort(cams.begin(), cams.end());
    cams.erase(std::unique(cams.begin(), cams.end()), cams.end());
    for (size_t a = 0; a < cams.size(); ++a) {
      ++seen[cams[a]];
      for (size_t b = a + 1; b < cams.size(); ++b) ++shared[cams[a] * n_cameras_ + cams[b]];
    }
  }
  std::vector<int> parent(n_cameras_);
  for (int j = 0; j < n_cameras_; ++j) parent[j] = j;
  const auto find = [&](int x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  };
  for (int a = 0; a < n_cameras_; ++a) {
    for (int b = a + 1; b < n_cameras_; ++b) {
      const int n = shared[a * n_cameras_ + b];
      if (n >= 3 && n >= kStrongLinkFraction * std::min(seen[a], seen[b]))
        parent[find(a)] = find(b);
    }
  }
  // A camera alone is not a group (a camera that sees a few points, or only
  // the link): it joins the camera it shares most points with.
  std::vector<int> size(n_cameras_, 0);
  for (int j = 0; j < n_cameras_; ++j) ++size[find(j)];
  for (int a = 0; a < n_cameras_; ++a) {
    if (seen[a] == 0 || size[find(a)] > 1) continue;
    int best = -1, best_shared = 0;
    for (int b = 0; b < n_cameras_; ++b) {
      const int n = shared[std::min(a, b) * n_cameras_ + std::max(a, b)];
      if (b != a && n > best_shared) best = b, best_shared = n;
    }
    if (best >= 0) parent[find(a)] = find(best);
  }
  std::vector<int> label(n_cameras_, -1), label_of_root(n_cameras_, -1);
  int groups = 0;
  for (int j = 0; j < n_cameras_; ++j) {
    if (seen[j] == 0) continue;
    int& l = label_of_root[find(j)];
    if (l < 0) l = groups++;
    label[j] = l;
  }
  if (groups < 2 || groups > kMaxLinkGroups) return;
  link_groups_ = groups;

  for (int j = 0; j < n_cameras_; ++j) {
    camera_link_group_[j] = camera_blocks_[j].pose_adjusted ? label[j] : -1;
  }
  std::vector<int> rays(groups);
  for (int i = 0; i < n_points_; ++i) {
    std::fill(rays.begin(), rays.end(), 0);
    for (int c : cameras_of_point[i]) ++rays[label[c]];
    point_link_group_[i] =
        static_cast<int>(std::max_element(rays.begin(), rays.end()) - rays.begin());
  }
  link_dim_ = 7 * (groups - (free_network_ ? 1 : 0));
  std::vector<int> link_points;
  for (int i = 0; i < n_points_; ++i) {
    if (similarity_mask_[i] == 0) continue;
    uint32_t seen_by = 0;
    for (int c : cameras_of_point[i]) seen_by |= 1u << label[c];
    if (std::popcount(seen_by) >= 2) link_points.push_back(i);
  }
  if (static_cast<int>(link_points.size()) > kMaxFreeLinkPoints) link_points.clear();
  // Per link point: the groups of the system (their 7 columns) whose
  // cameras see it.
  link_point_groups_.assign(link_points.size(), 0);
  for (size_t k = 0; k < link_points.size(); ++k) {
    point_link_index_[link_points[k]] = static_cast<int>(k);
    for (int c : cameras_of_point[link_points[k]]) {
      const int g = camera_link_group_[c];
      if (g < 0 || (free_network_ && g == 0)) continue;
      link_point_groups_[k] |= 1u << (free_network_ ? g - 1 : g);
    }
  }
  for (int k = 0; k < n_observations_; ++k) {
    const Observation& o = network.observations[k];
    const int cg = camera_link_group_[o.camera];
    const unsigned mask = similarity_mask_[o.point];
    const bool changes = point_link_index_[o.point] >= 0 ||
                         (cg >= 0 ? (mask != 7u || point_link_group_[o.point] != cg) : mask != 0u);
    if (changes) link_obs_.push_back(k);
  }
  const int ns = link_dim_;
  const size_t n_link = link_points.size();
  link_n_.setZero(ns, ns);
  link_b_.setZero(ns);
  link_s_.setZero(ns);
  link_d_.setZero(ns);
  link_c_.setZero(ns, 3 * static_cast<int>(n_link));
  link_point_n_.assign(n_link, Eigen::Matrix3d::Zero());
  link_point_b_.assign(n_link, Eigen::Vector3d::Zero());
  link_point_s_.assign(n_link, Eigen::Vector3d::Zero());
  link_dinv_.assign(n_link, Eigen::Matrix3d::Zero());
  // Sized here by a first factorisation (Solve then allocates nothing);
  // not by assigning LDLT(size), which copies its uninitialised info field
  // (UBSan).
  link_ldlt_.compute(Eigen::MatrixXd::Identity(ns, ns));
  link_eig_.compute(Eigen::MatrixXd::Identity(ns, ns));
  link_centre_.assign(groups, Eigen::Vector3d::Zero());
  link_count_.assign(groups, 0);
  link_xyz_backup_.assign(n_points_, Eigen::Vector3d::Zero());
  link_pose_backup_.assign(n_cameras_, Rigid3{});
}

bool SeparateAdjuster::GroupSimilarityCorrection(const Network& network, SweepFigures* figures) {
  const int groups = link_groups_;
  // Column of group g's (dT, dw, dlambda) in the system; -1: does not move
  // (a fixed camera) or held (group 0 of a free network).
  const auto column = [&](int g) {
    if (g < 0) return -1;
    if (free_network_) return g == 0 ? -1 : 7 * (g - 1);
    return 7 * g;
  };
  // Centre of each group's similarity: the centroid of its moving points.
  for (int g = 0; g < groups; ++g) {
    link_centre_[g].setZero();
    link_count_[g] = 0;
  }
  for (int i = 0; i < n_points_; ++i) {
    if (similarity_mask_[i] == 0) continue;
    link_centre_[point_link_group_[i]] += packed_.PointXyz(i);
    ++link_count_[point_link_group_[i]];
  }
  for (int g = 0; g < groups; ++g) link_centre_[g] /= std::max(link_count_[g], 1);
  const auto h = [&](int g, const Eigen::Vector3d& x) {
    const Eigen::Vector3d d = x - link_centre_[g];
    Matrix67 m;
    m.leftCols<3>().setIdentity();
    m.block<3, 3>(0, 3) = -Skew(d);
    m.col(6) = d;
    return m;
  };
  link_n_.setZero();
  link_b_.setZero();
  for (size_t k = 0; k < link_point_n_.size(); ++k) {
    link_point_n_[k].setZero();
    link_point_b_[k].setZero();
    for (uint32_t ga = link_point_groups_[k]; ga != 0; ga &= ga - 1) {
      link_c_.block<7, 3>(7 * std::countr_zero(ga), 3 * k).setZero();
    }
  }
  using Matrix27 = Eigen::Matrix<double, 2, 7>;
  LinkPhi before;  // as ComputeLinkPhi, from the same residuals
  for (const int o : link_obs_) {
    const Observation& obs = network.observations[o];
    if (!solution_.observations[o].used || packed_.PointFlagged(obs.point)) continue;
    Eigen::Vector3d xc;
    Eigen::Vector2d r;
    Eigen::Matrix<double, 2, 3> dp;
    if (!Residual(network, o, &xc, &r, &dp, nullptr)) {
      ++before.behind;
      continue;
    }
    before.phi += r.dot(weight_[o].cwiseProduct(r));
    const Eigen::Matrix<double, 2, 3> a = dp * pose_[obs.camera].rotation;  // d r / d X_world
    const Eigen::Vector3d x = packed_.PointXyz(obs.point);
    const unsigned mask = similarity_mask_[obs.point];
    const int cg = camera_link_group_[obs.camera], pg = point_link_group_[obs.point];
    // The camera's group similarity (column ca), and the point's: its
    // group's similarity (cb), or its own correction when it is in the link
    // (link point k).
    const int k = point_link_index_[obs.point];
    int ca = column(cg), cb = -1;
    Matrix27 ja = Matrix27::Zero(), jb = Matrix27::Zero();
    Eigen::Matrix<double, 2, 3> jp = Eigen::Matrix<double, 2, 3>::Zero();
    if (ca >= 0) ja.noalias() = -a * h(cg, x);
    if (k >= 0) {
      for (int q = 0; q < 3; ++q) {
        if (mask & (1u << q)) jp.col(q) = a.col(q);
      }
    } else if (mask != 0 && column(pg) >= 0) {
      cb = column(pg);
      Matrix67 moving = h(pg, x);
      for (int q = 0; q < 3; ++q) {
        if (!(mask & (1u << q))) moving.row(q).setZero();
      }
      jb.noalias() = a * moving;
      if (ca == cb) {
        ja += jb;
        jb.setZero();
        cb = -1;
      }
    }
    const Eigen::Vector2d w = weight_[o];
    const Eigen::Vector2d wr = w.cwiseProduct(r);
    if (ca >= 0) {
      link_n_.block<7, 7>(ca, ca).noalias() += ja.transpose() * w.asDiagonal() * ja;
      link_b_.segment<7>(ca).noalias() += ja.transpose() * wr;
    }
    if (cb >= 0) {
      link_n_.block<7, 7>(cb, cb).noalias() += jb.transpose() * w.asDiagonal() * jb;
      link_b_.segment<7>(cb).noalias() += jb.transpose() * wr;
      if (ca >= 0) {
        const Matrix7 nab = ja.transpose() * w.asDiagonal() * jb;
        link_n_.block<7, 7>(ca, cb) += nab;
        link_n_.block<7, 7>(cb, ca) += nab.transpose();
      }
    }
    if (k >= 0) {
      link_point_n_[k].noalias() += jp.transpose() * w.asDiagonal() * jp;
      link_point_b_[k].noalias() += jp.transpose() * wr;
      if (ca >= 0) link_c_.block<7, 3>(ca, 3 * k).noalias() += ja.transpose() * w.asDiagonal() * jp;
    }
  }
  for (const int i : moving_control_points_) {
    const Point& point = network.points[i];
    const Eigen::Vector3d xyz = packed_.PointXyz(i);
    before.phi += point.control.Phi(xyz);
    if (const int k = point_link_index_[i]; k >= 0) {
      for (int q = 0; q < 3; ++q) {
        if (point.control.IsFixed(q) || !(similarity_mask_[i] & (1u << q))) continue;
        const double w = 1.0 / (point.control.sigma[q] * point.control.sigma[q]);
        link_point_n_[k](q, q) += w;
        link_point_b_[k][q] += w * (xyz[q] - point.control.xyz[q]);
      }
      continue;
    }
    const int cb = column(point_link_group_[i]);
    if (cb < 0) continue;
    const Matrix67 moving = h(point_link_group_[i], xyz);
    for (int q = 0; q < 3; ++q) {
      if (point.control.IsFixed(q) || !(similarity_mask_[i] & (1u << q))) continue;
      const double w = 1.0 / (point.control.sigma[q] * point.control.sigma[q]);
      link_n_.block<7, 7>(cb, cb).noalias() += w * moving.row(q).transpose() * moving.row(q);
      link_b_.segment<7>(cb).noalias() +=
          w * (xyz[q] - point.control.xyz[q]) * moving.row(q).transpose();
    }
  }
  // The link points' corrections are eliminated (each couples only with
  // the groups that see it): the groups' system is reduced by their 3x3
  // blocks, N_ss - C D^-1 C^T, b_s - C D^-1 e. A link point whose block is
  // singular (flagged, or all its link rays unused) is held.
  const int ns = link_dim_;
  for (size_t k = 0; k < link_dinv_.size(); ++k) {
    Eigen::Matrix3d d = link_point_n_[k];
    for (int q = 0; q < 3; ++q) {
      if (!(d(q, q) > 0)) d(q, q) = 1.0;  // a coordinate that does not move
    }
    Eigen::Matrix3d& dinv = link_dinv_[k];
    const Eigen::LDLT<Eigen::Matrix3d> ldlt(d);
    const auto p = ldlt.vectorD();
    if (ldlt.info() == Eigen::Success && p.minCoeff() > 1e-12 * p.maxCoeff()) {
      dinv = ldlt.solve(Eigen::Matrix3d::Identity());
    } else {
      dinv.setZero();
      continue;
    }
    // C is zero but in the rows of the groups that see the point.
    std::array<Eigen::Matrix<double, 7, 3>, kMaxLinkGroups> cd;
    const uint32_t seen_by = link_point_groups_[k];
    for (uint32_t ga = seen_by; ga != 0; ga &= ga - 1) {
      const int a = std::countr_zero(ga);
      cd[a].noalias() = link_c_.block<7, 3>(7 * a, 3 * k) * dinv;
      link_b_.segment<7>(7 * a).noalias() -= cd[a] * link_point_b_[k];
      for (uint32_t gb = seen_by; gb != 0; gb &= gb - 1) {
        const int b = std::countr_zero(gb);
        link_n_.block<7, 7>(7 * a, 7 * b).noalias() -=
            cd[a] * link_c_.block<7, 3>(7 * b, 3 * k).transpose();
      }
    }
  }
  // Jacobi-scaled, as the global correction: the pivoted LDL^T, the
  // pseudo-inverse when it says the system is near singular.
  for (int q = 0; q < ns; ++q) {
    const double nqq = link_n_(q, q);
    link_d_[q] = nqq > 0 ? 1.0 / std::sqrt(nqq) : 0.0;
  }
  if (!(link_d_.maxCoeff() > 0)) return false;
  for (int c = 0; c < ns; ++c) {
    for (int r = 0; r < ns; ++r) link_n_(r, c) *= link_d_[r] * link_d_[c];
  }
  link_b_.array() *= link_d_.array();
  link_ldlt_.compute(link_n_);
  const auto pivots = link_ldlt_.vectorD();
  if (link_ldlt_.info() == Eigen::Success && pivots.minCoeff() > 1e-8 * pivots.maxCoeff()) {
    link_s_ = link_ldlt_.solve(link_b_);
  } else {
    // (Eigen's solver: at 7 per group, Jacobi would take 6x its time at 3
    // groups, 21x at 16. It allocates a work vector here, in this rare
    // case only.)
    link_eig_.compute(link_n_);
    PseudoInverseSolve(link_eig_.eigenvectors(), link_eig_.eigenvalues(), link_b_, 1e-10, link_s_,
                       link_b_);
    link_s_ = link_b_;
  }
  link_s_.array() *= -link_d_.array();
  // The link points follow: d_p = -D^-1 (e + C^T s).
  bool finite = link_s_.allFinite();
  for (size_t k = 0; k < link_dinv_.size(); ++k) {
    Eigen::Vector3d e = link_point_b_[k];
    for (uint32_t ga = link_point_groups_[k]; ga != 0; ga &= ga - 1) {
      const int a = std::countr_zero(ga);
      e.noalias() += link_c_.block<7, 3>(7 * a, 3 * k).transpose() * link_s_.segment<7>(7 * a);
    }
    link_point_s_[k] = -(link_dinv_[k] * e);
    finite = finite && link_point_s_[k].allFinite();
  }
  if (!finite) return false;

  // Far from the solution the linearisation can be poor (a cold start with
  // the datum in one group, 3 link points: the full step raised phi and the
  // solve stalled). Only the link observations and the control priors
  // change under the group similarities, so their phi decides, exactly and
  // cheaply: the step is halved until it does not rise (and puts no point
  // behind a camera), at most 4 times, else nothing moves.
  std::array<Similarity3, kMaxLinkGroups> sim;
  const auto apply = [&](double step) {
    for (int g = 0; g < groups; ++g) {
      const int c = column(g);
      if (c < 0) continue;
      const Vector7 s = step * link_s_.segment<7>(c);
      sim[g].scale = 1.0 + s[6];
      sim[g].rotation = RotationFromCorrection(s.segment<3>(3));
      sim[g].translation =
          link_centre_[g] + s.head<3>() - sim[g].scale * (sim[g].rotation * link_centre_[g]);
    }
    double change = 0;
    for (int i = 0; i < n_points_; ++i) {
      const unsigned mask = similarity_mask_[i];
      const int g = point_link_group_[i];
      const int k = point_link_index_[i];
      if (mask == 0 || (k < 0 && column(g) < 0)) continue;
      const Eigen::Vector3d x = link_xyz_backup_[i];
      const Eigen::Vector3d moved =
          k >= 0 ? Eigen::Vector3d(x + step * link_point_s_[k]) : sim[g] * x;
      for (int q = 0; q < 3; ++q) {
        if (!(mask & (1u << q))) continue;
        packed_.SetPointCoordinate(i, q, moved[q]);
        change = std::max(change, std::abs(moved[q] - x[q]));
      }
    }
    for (int j = 0; j < n_cameras_; ++j) {
      const int g = camera_link_group_[j];
      if (g < 0 || column(g) < 0) continue;
      pose_[j] = TransformCamFromWorld(link_pose_backup_[j], sim[g]);
      RefreshCamera(j);
    }
    return change;
  };
  for (int i = 0; i < n_points_; ++i) link_xyz_backup_[i] = packed_.PointXyz(i);
  for (int j = 0; j < n_cameras_; ++j) link_pose_backup_[j] = pose_[j];
  double step = 1.0;
  for (int attempt = 0; attempt < 5; ++attempt, step *= 0.5) {
    const double change = apply(step);
    const LinkPhi after = ComputeLinkPhi(network);
    if (after.behind <= before.behind && after.phi <= before.phi) {
      figures->max_correction = std::max(figures->max_correction, change);
      return true;
    }
  }
  apply(0.0);  // back where it was
  return false;
}

SeparateAdjuster::LinkPhi SeparateAdjuster::ComputeLinkPhi(const Network& network) const {
  LinkPhi out;
  for (const int o : link_obs_) {
    const Observation& obs = network.observations[o];
    if (!solution_.observations[o].used || packed_.PointFlagged(obs.point)) continue;
    Eigen::Vector3d xc;
    Eigen::Vector2d r;
    if (!Residual(network, o, &xc, &r, nullptr, nullptr)) {
      ++out.behind;
      continue;
    }
    out.phi += r.dot(weight_[o].cwiseProduct(r));
  }
  for (const int i : moving_control_points_) {
    out.phi += network.points[i].control.Phi(packed_.PointXyz(i));
  }
  return out;
}

// --- Anderson acceleration ---------------------------------------------------

void SeparateAdjuster::PackState(Eigen::VectorXd* x) const {
  const int n = packed_.PointStateSize();
  std::copy_n(packed_.PointState(), n, x->data());
  for (int j = 0; j < n_cameras_; ++j) {
    const CameraBlock& b = camera_blocks_[j];
    x->segment<3>(b.state_offset) =
        VectorFromCorrection(pose_[j].rotation * reference_rotation_[j].transpose());
    x->segment<3>(b.state_offset + 3) = pose_[j].translation;
    for (int q = 0; q < b.n_own; ++q) (*x)[b.state_offset + 6 + q] = intrinsics_[j][b.own[q]];
  }
  for (const GroupBlock& g : groups_) {
    const Intrinsics& in = intrinsics_[group_cameras_[g.cameras_begin]];
    for (int q = 0; q < g.n; ++q) (*x)[g.state_offset + q] = in[g.intrinsics[q]];
  }
}

void SeparateAdjuster::UnpackState(const Eigen::VectorXd& x) {
  packed_.SetPointState(x.data());
  for (int j = 0; j < n_cameras_; ++j) {
    const CameraBlock& b = camera_blocks_[j];
    if (b.pose_adjusted) {
      pose_[j].rotation =
          RotationFromCorrection(x.segment<3>(b.state_offset)) * reference_rotation_[j];
      pose_[j].translation = x.segment<3>(b.state_offset + 3);
    }
    for (int q = 0; q < b.n_own; ++q) intrinsics_[j][b.own[q]] = x[b.state_offset + 6 + q];
  }
  for (const GroupBlock& g : groups_) {
    for (int m = g.cameras_begin; m < g.cameras_end; ++m) {
      Intrinsics& in = intrinsics_[group_cameras_[m]];
      for (int q = 0; q < g.n; ++q) in[g.intrinsics[q]] = x[g.state_offset + q];
    }
  }
  for (int j = 0; j < n_cameras_; ++j) RefreshCamera(j);
}

void SeparateAdjuster::ResetAnderson() {
  history_ = 0;
  history_head_ = 0;
  carried_ = false;
  for (int j = 0; j < n_cameras_; ++j) reference_rotation_[j] = pose_[j].rotation;
}

void SeparateAdjuster::StartAnderson() {
  // The carried history's rotation coordinates are relative to the
  // reference rotations of when it was started. The new iterates take the
  // current poses as their reference; the stored entries are shifted onto
  // the first of them (AndersonExtrapolate), so only their differences
  // count, and those change by O(turn) relative (Log(Exp(a) Exp(-b)) =
  // a - b - a x b / 2 + ...): a model of the sweep, not part of the fixed
  // point. A camera turned by more than 0.05 rad since (re-oriented,
  // bumped) is a new geometry: a fresh start. Not with weakly linked
  // camera groups either: there the carried history measured more sweeps,
  // not fewer (bench/README.md, BM_WarmSequence: medians 9-14 -> 11-17).
  constexpr double kMaxTurnRad = 0.05;
  bool carry = options_.anderson_carry_history && carry_ready_ && active_kept_ && history_ >= 2 &&
               link_groups_ == 1;
  for (int j = 0; carry && j < n_cameras_; ++j) {
    const Eigen::Matrix3d turn = pose_[j].rotation * reference_rotation_[j].transpose();
    // |angle| <= t  <=>  trace >= 1 + 2 cos t.
    carry = turn.trace() >= 1.0 + 2.0 * std::cos(kMaxTurnRad);
  }
  carry_ready_ = false;
  if (!carry) {
    ResetAnderson();
    return;
  }
  for (int j = 0; j < n_cameras_; ++j) reference_rotation_[j] = pose_[j].rotation;
  carried_ = true;
}

bool SeparateAdjuster::AndersonExtrapolate(const Eigen::VectorXd& x, const Eigen::VectorXd& g,
                                           Eigen::VectorXd* next) {
  // The points' part of the metric comes from the intersection of this
  // sweep (the pass that staged it).
  std::copy_n(packed_.PointMetrics(), packed_.PointStateSize(), metric_.data());
  const int depth = options_.anderson_depth;
  const int slots = depth + 1;
  int newest;
  if (carried_) {
    // The first sweep of a solve that carries the last solve's history:
    // every stored entry is shifted by the same vector so that the newest
    // becomes (f, g) of this sweep. Their differences, the secant pairs,
    // are unchanged, and none spans the two solves (whose fixed points
    // differ).
    carried_ = false;
    newest = (history_head_ - 1 + slots) % slots;
    for (int age = history_ - 1; age >= 1; --age) {
      const int q = (newest - age + slots) % slots;
      f_hist_.col(q) += (g - x) - f_hist_.col(newest);
      g_hist_.col(q) += g - g_hist_.col(newest);
    }
    f_hist_.col(newest) = g - x;
    g_hist_.col(newest) = g;
  } else {
    // Store f = g - x and g in the ring buffer.
    f_hist_.col(history_head_) = g - x;
    g_hist_.col(history_head_) = g;
    newest = history_head_;
    history_head_ = (history_head_ + 1) % slots;
    history_ = std::min(history_ + 1, slots);
  }
  const int m = history_ - 1;
  if (m < 1) return false;

  const auto col = [&](int age) { return (newest - age + slots) % slots; };
  // The least-squares system of the differences of consecutive entries,
  // newest first, scaled by the metric, in one pass (sweep_kernel.h).
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 16, 16> gram(m, m);
  Eigen::Matrix<double, Eigen::Dynamic, 1, 0, 16, 1> rhs(m);
  std::array<const double*, 17> f;
  for (int q = 0; q <= m; ++q) f[q] = f_hist_.col(col(q)).data();
  sweep::AndersonSystem(f.data(), m, metric_.data(), state_size_, gram.data(), gram.outerStride(),
                        rhs.data());
  const double reg = 1e-12 * std::max(gram.trace(), std::numeric_limits<double>::min());
  gram.diagonal().array() += reg;
  Eigen::LDLT<decltype(gram)> ldlt(gram);
  const auto gamma = ldlt.solve(rhs).eval();
  if (!gamma.allFinite()) return false;
  // next = g - sum_q gamma_q (g_q - g_{q+1}), in this form: the
  // differences of nearby iterates are small and exact, whereas the
  // expanded sum_k c_k g_k loses digits to cancellation when gamma is large.
  std::array<const double*, 17> c;
  for (int q = 0; q <= m; ++q) c[q] = g_hist_.col(col(q)).data();
  return sweep::AndersonCombine(g.data(), c.data(), gamma.data(), m, state_size_, next->data());
}

// --- Driver ----------------------------------------------------------------------

// The iteration of the straightforward implementation,
//   phi = Phi(x); loop { budget?; sweep; [similarity; Anderson]; phi_new = Phi }
// with every "Phi" replaced by the pass that also stages the next sweep's
// intersection (sweep_kernel.h): a sweep = Commit + resection + groups.
void SeparateAdjuster::RunIterations(const Network& network) {
  Summary& summary = solution_.summary;
  const auto start = Clock::now();
  const bool accelerated = options_.method == Method::kAccelerated;
  const bool anderson = accelerated && options_.anderson_depth > 0;
  double phi = Pass(false).phi;
  if (summary.history.empty()) summary.initial_phi = phi;
  // phi_tolerance 0, "to the minimum": phi unchanged by an iteration is
  // not enough there. Once phi is at its rounding, an iteration leaves it
  // exactly equal by chance while the shape still converges (linearly, in
  // self-calibration and weakly linked networks: phi resolves the shape to
  // only ~1e-5 of the points' sigma). The iteration must also move no
  // coordinate by more than 16 units in the last place of the largest.
  // Only then: a solve with a tolerance (the real-time one) skips the scan.
  double settled_correction = 0;
  if (options_.phi_tolerance == 0) {
    double coordinate_scale = 0;
    for (int i = 0; i < n_points_; ++i) {
      coordinate_scale = std::max(coordinate_scale, packed_.PointXyz(i).cwiseAbs().maxCoeff());
    }
    for (const Rigid3& cam : pose_) {
      coordinate_scale = std::max(coordinate_scale, cam.Center().cwiseAbs().maxCoeff());
    }
    settled_correction = 16 * std::numeric_limits<double>::epsilon() * coordinate_scale;
  }
  if (anderson) {
    StartAnderson();
  } else {
    carry_ready_ = false;
  }
  // Accelerated, cameras with their own interior unknowns: a sweep that
  // raises phi (after Anderson's own fallback) is undone and taken again
  // with those unknowns held (poses and points only); they join again in
  // the sweep after. Resected from points still tens of millimetres off, a
  // camera's principal point and distortion take up the points' errors and
  // the alternation can diverge (4 cameras, weighted control, cold start:
  // cx 1024 -> 562 px, phi up 5x in a sweep). The fixed point is the same.
  // The plain method stays the paper's alternation (undoing its sweeps
  // would stall it short of the minimum), and diverges there.
  const bool guard = accelerated && any_own_intrinsics_;
  hold_intrinsics_ = false;
  // The time of the last iteration (the budget test's estimate of the
  // next): from its start to the start of the one after (one clock read
  // per iteration).
  double last_iteration_us = 0;
  Clock::time_point last_start{};
  bool timed = false;
  summary.termination = Termination::kIterationBudget;
  summary.converged = false;
  int first_iteration = 1;
  // Far from the solution: a resection from the starting points first, when
  // the models say it pays (separate_adjustment.h, c.). A resection that
  // raises phi is undone (the iteration still counts: it was spent).
  if (accelerated && options_.resection_first_from_far_start && options_.max_iterations > 0 &&
      !(options_.time_budget_us > 0 && Micros(start, Clock::now()) > options_.time_budget_us) &&
      ResectionFirstPays(phi)) {
    const auto t0 = Clock::now();
    ResetAnderson();  // reference rotations for the state packed here
    PackState(&x_);
    SweepFigures figures;
    ResectCameras(network, &figures);  // from the systems at the starting points
    if (options_.similarity_correction) SimilarityCorrection(network, &figures);
    const bool last = options_.max_iterations == 1;
    double phi_new = Pass(last).phi;
    if (!(phi_new < phi)) {
      UnpackState(x_);
      phi_new = Pass(last).phi;
      figures.max_correction = 0;
    }
    ++summary.iterations;
    if (summary.history.size() < summary.history.capacity()) {
      summary.history.push_back({summary.iterations, figures.max_correction, phi_new});
    }
    phi = phi_new;
    if (anderson) ResetAnderson();
    last_start = t0;
    timed = true;
    first_iteration = 2;
  }
  for (int it = first_iteration; it <= options_.max_iterations; ++it) {
    const auto t0 = Clock::now();
    if (timed) last_iteration_us = Micros(last_start, t0);
    last_start = t0;
    timed = true;
    if (options_.time_budget_us > 0 &&
        Micros(start, t0) + last_iteration_us > options_.time_budget_us) {
      summary.termination = Termination::kTimeBudget;
      break;
    }
    if (anderson || guard) PackState(&x_);
    const bool held = hold_intrinsics_;
    SweepFigures figures;
    figures.max_correction = pass_.max_correction;
    packed_.Commit();
    ResectCameras(network, &figures);
    AdjustGroups(network, &figures);
    if (accelerated && options_.similarity_correction) SimilarityCorrection(network, &figures);
    double phi_new;
    // After the last allowed iteration nothing is staged: the pass only
    // evaluates.
    const bool last = it == options_.max_iterations;
    if (anderson) {
      PackState(&g_);
      if (AndersonExtrapolate(x_, g_, &next_)) {
        UnpackState(next_);
        phi_new = Pass(last).phi;
        if (!(phi_new <= phi)) {  // rose (or not finite): plain step, fresh history
          UnpackState(g_);
          phi_new = Pass(last).phi;  // the one extra pass (see the header)
          ResetAnderson();
        } else {
          // The points as set (only their unknown coordinates moved).
          const int n = packed_.PointStateSize();
          const double moved =
              (Eigen::Map<const Eigen::VectorXd>(packed_.PointState(), n) - x_.head(n))
                  .cwiseAbs()
                  .maxCoeff();
          figures.max_correction = std::max(figures.max_correction, moved);
        }
      } else {
        phi_new = Pass(last).phi;
      }
    } else {
      phi_new = Pass(last).phi;
    }
    ++summary.iterations;
    if (summary.history.size() < summary.history.capacity()) {
      summary.history.push_back({summary.iterations, figures.max_correction, phi_new});
    }
    hold_intrinsics_ = false;
    if (guard && !held && !(phi_new <= phi)) {  // rose, or not finite
      UnpackState(x_);  // undone: the next sweep holds the interior unknowns
      phi_new = Pass(last).phi;
      if (anderson) ResetAnderson();
      hold_intrinsics_ = true;
      phi = phi_new;
      continue;  // nothing moved: not a convergence
    }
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
  // Only with the option on: then the next Solve has compared its active
  // observations with this one's.
  carry_ready_ = options_.anderson_carry_history && anderson && history_ >= 2 &&
                 std::isfinite(phi) && summary.termination != Termination::kNumericalFailure;
}

bool SeparateAdjuster::ResectionFirstPays(double phi) {
  // Far: residuals ~10 sigma RMS and more. The cold starts measured give
  // 1e6-7e6 per scalar observation, the warm ones 2-9: the gate only keeps
  // the decision (and its cost) out of solves near the solution.
  constexpr double kFarPhiPerObservation = 100;
  if (any_own_intrinsics_ || !groups_.empty()) return false;
  if (!(phi > kFarPhiPerObservation * scalar_observations_) || !std::isfinite(phi)) return false;
  // Gauss-Newton decrease of each block alone from the start: the pass's
  // staged intersection, and the pose blocks at the starting points.
  const double intersection = packed_.StagedIntersectionDecrease();
  packed_.AccumulateCameraSystems(params_);
  double resection = 0;
  for (int j = 0; j < n_cameras_; ++j) {
    if (!camera_blocks_[j].accumulated()) continue;
    Matrix6 v;
    Vector6 g, delta;
    packed_.CameraSystem(j, &v, &g);
    if (SolvePoseBlock(v, g, options_.min_reciprocal_condition, &delta)) resection -= delta.dot(g);
  }
  if (resection > intersection) return true;
  packed_.AccumulateCameraSystems(params_, /*staged=*/true);  // as the pass left them
  return false;
}

int SeparateAdjuster::FinalResiduals(const Network& network) {
  // The residuals r = sigma (r / sigma) that the last pass kept at the final
  // state (sigma_px as LoadValues saw it), and the outlier flags from
  // |r_i| / (sigma_i sigma0). Without redundancy (sigma0 = 0) nothing can
  // be judged: nothing is flagged. An observation whose point is behind its
  // camera has no residual (phi is infinite, so is sigma0).
  const double sigma0 = solution_.summary.sigma0;
  const double inverse_sigma0 = sigma0 > 0 ? 1.0 / sigma0 : 0.0;
  const double threshold = options_.outlier_threshold;
  int flagged = 0;
  for (int o = 0; o < n_observations_; ++o) {
    ObservationSolution& s = solution_.observations[o];
    if (!s.used || !packed_.ObservationInFront(o)) continue;
    const Eigen::Vector2d scaled = packed_.ObservationScaledResidual(o);
    s.residual_px = scaled.cwiseProduct(network.observations[o].sigma_px);
    s.outlier = sigma0 > 0 && (scaled * inverse_sigma0).cwiseAbs().maxCoeff() > threshold;
    flagged += s.outlier ? 1 : 0;
  }
  return flagged;
}

void SeparateAdjuster::ComputeCovariances(const Network& network) {
  const double s2 = solution_.summary.sigma0 * solution_.summary.sigma0;
  packed_.InvertPointNormals();
  for (int i = 0; i < n_points_; ++i) {
    PointSolution& ps = solution_.points[i];
    ps.covariance.setZero();
    const unsigned mask = point_adjusted_mask_[i];
    if (mask == 0 || ps.flagged) continue;
    // U at the final state, with the control and fixed-coordinate terms,
    // from the last pass, inverted lane-parallel.
    Eigen::Matrix3d q;
    if (!packed_.PointNormalInverse(i, &q)) q = InverseBlock(packed_.PointNormal(i));
    for (int a = 0; a < 3; ++a) {
      if (mask & (1u << a)) continue;
      q.row(a).setZero();
      q.col(a).setZero();
    }
    ps.covariance = s2 * q;
  }
  packed_.AccumulateCameraSystems(params_);
  for (int j = 0; j < n_cameras_; ++j) {
    CameraSolution& cs = solution_.cameras[j];
    cs.sigma_center.setZero();
    cs.sigma_omega_phi_kappa_rad.setZero();
    cs.sigma_intrinsics.fill(0.0);
    const CameraBlock& block = camera_blocks_[j];
    const int pose = block.pose_adjusted ? 6 : 0;
    // The camera's full block: pose, own and shared interior parameters.
    int shared = block.group >= 0 ? groups_[block.group].n : 0;
    const int size = pose + block.n_own + shared;
    if (size == 0 || cs.flagged) continue;
    if (block.accumulated() && shared == 0) {
      Matrix6 v, q;
      Vector6 b, probe = Vector6::Zero(), dummy;
      packed_.CameraSystem(j, &v, &b);
      if (!SolvePoseBlock(v, probe, options_.min_reciprocal_condition, &dummy)) {
        cs.flagged = true;
        continue;
      }
      if (!sweep::InverseBlockFast<6>(v, &q)) q = InverseBlock(v);
      PoseSigmas(pose_[j], s2 * q, &cs.sigma_center, &cs.sigma_omega_phi_kappa_rad);
      continue;
    }
    std::array<int, kMaxIntrinsics> columns{};
    for (int q = 0; q < block.n_own; ++q) columns[q] = block.own[q];
    for (int q = 0; q < shared; ++q) columns[block.n_own + q] = groups_[block.group].intrinsics[q];
    BlockMatrix v;
    BlockVector unused;
    CameraNormals(network, j, pose != 0, columns.data(), block.n_own + shared, &v, &unused);
    BlockVector probe = BlockVector::Zero(size), dummy;
    if (!SolveBlock(v, probe, options_.min_reciprocal_condition, &dummy)) {
      cs.flagged = true;
      continue;
    }
    const BlockMatrix q = s2 * InverseBlock(v);
    if (pose) {
      PoseSigmas(pose_[j], q.topLeftCorner<6, 6>(), &cs.sigma_center,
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

const Solution& SeparateAdjuster::Solve(Network* network) { return Solve(network, {}); }

const Solution& SeparateAdjuster::Solve(Network* network, std::span<const uint8_t> active) {
  Summary& summary = solution_.summary;
  summary.method = options_.method;
  summary.iterations = 0;
  summary.time_us = 0;
  summary.history.clear();
  summary.outliers = 0;
  for (ObservationSolution& o : solution_.observations) o = ObservationSolution{};
  for (PointSolution& p : solution_.points) p = PointSolution{};
  for (CameraSolution& c : solution_.cameras) c = CameraSolution{};
  LoadValues(*network);

  int used = n_observations_;
  int parameters = parameter_count_;
  if (options_.anderson_carry_history) {  // (RunIterations: no carry without it)
    const bool masked = active.size() == static_cast<size_t>(n_observations_);
    int changed = 0;
    for (int o = 0; o < n_observations_; ++o) {
      const uint8_t a = masked ? (active[o] != 0 ? 1 : 0) : 1;
      changed += a != last_active_[o] ? 1 : 0;
      last_active_[o] = a;
    }
    active_kept_ = 20 * changed <= n_observations_;
  }
  if (active.size() == static_cast<size_t>(n_observations_)) {
    std::fill(active_rays_.begin(), active_rays_.end(), 0);
    std::fill(active_camera_obs_.begin(), active_camera_obs_.end(), 0);
    for (int o = 0; o < n_observations_; ++o) {
      const Observation& obs = network->observations[o];
      if (active[o] != 0) {
        ++active_rays_[obs.point];
        ++active_camera_obs_[obs.camera];
        continue;
      }
      solution_.observations[o].used = false;
      packed_.SetUnused(o);
      --used;
    }
    for (int i = 0; i < n_points_; ++i) {
      if (active_rays_[i] == 0 && point_prior_[i] == 0) {
        parameters -= std::popcount(static_cast<unsigned>(point_adjusted_mask_[i]));
      }
    }
    for (int j = 0; j < n_cameras_; ++j) {
      if (active_camera_obs_[j] == 0) parameters -= camera_blocks_[j].size();
    }
  }
  for (int round = 0;; ++round) {
    scalar_observations_ = 2 * used + weighted_control_;
    RunIterations(*network);
    // phi at the solution, from its last pass (with the weighted control
    // terms; infinite when a point is behind a camera), and sigma0.
    const double phi = summary.phi;
    // Redundancy (as Redundancy()): 2 per used observation, 1 per weighted
    // control coordinate, minus the parameters, plus 7 for a free network.
    summary.redundancy = 2 * used + weighted_control_ - parameters + (free_network_ ? 7 : 0);
    summary.sigma0 = summary.redundancy > 0 ? std::sqrt(phi / summary.redundancy) : 0.0;
    summary.outliers = FinalResiduals(*network);
    if (!options_.drop_outliers || summary.outliers == 0 || round >= options_.max_outlier_rounds) {
      break;
    }
    for (int o = 0; o < n_observations_; ++o) {
      ObservationSolution& os = solution_.observations[o];
      if (!os.outlier || !os.used) continue;  // flags of earlier rounds stay
      os.used = false;
      packed_.SetUnused(o);
      --used;
    }
  }
  StoreValues(network);
  // All flagged observations: those dropped in earlier rounds count too.
  summary.outliers = 0;
  for (const ObservationSolution& o : solution_.observations) summary.outliers += o.outlier ? 1 : 0;
  summary.points_flagged = 0;
  for (int i = 0; i < n_points_; ++i) {
    PointSolution& p = solution_.points[i];
    if (point_adjusted_mask_[i] == 0) continue;  // never intersected
    p.flagged = packed_.PointFlagged(i);
    p.rays = packed_.PointRays(i);
    summary.points_flagged += p.flagged ? 1 : 0;
  }
  if (options_.compute_covariance) ComputeCovariances(*network);
  summary.cameras_flagged = 0;
  for (const CameraSolution& c : solution_.cameras) summary.cameras_flagged += c.flagged ? 1 : 0;
  return solution_;
}

Status SeparateAdjust(Network* network, const AdjustmentOptions& options, Solution* solution) {
  SeparateAdjuster adjuster(options);
  if (Status s = adjuster.Prepare(*network); !s.ok()) return s;
  *solution = adjuster.Solve(network);
  return Status::Ok();
}

}  // namespace sepadj
