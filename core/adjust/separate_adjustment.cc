#include "core/adjust/separate_adjustment.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <array>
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

SeparateAdjuster::SeparateAdjuster(const AdjustmentOptions& options) : options_(options) {}

Status SeparateAdjuster::SetOptions(const AdjustmentOptions& options) {
  if (Status s = options.Validate(); !s.ok()) return s;
  if (options.method == Method::kBundle) {
    return Error{"SeparateAdjuster: method must be separate or accelerated"};
  }
  options_ = options;
  return Status::Ok();
}

Status SeparateAdjuster::Prepare(const Network& network) {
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
          "SeparateAdjuster: observation refers to a camera or point "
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
      return Error{"SeparateAdjuster: camera " + c.id + " adjusts too many intrinsics"};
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

void SeparateAdjuster::IntersectPoints(Network* network, SweepFigures* figures) {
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

void SeparateAdjuster::ResectCameras(Network* network, SweepFigures* figures) {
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

void SeparateAdjuster::AdjustGroups(Network* network, SweepFigures* figures) {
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

SeparateAdjuster::SweepFigures SeparateAdjuster::Sweep(Network* network) {
  SweepFigures figures;
  IntersectPoints(network, &figures);
  ResectCameras(network, &figures);
  AdjustGroups(network, &figures);
  return figures;
}

// --- Similarity correction ---------------------------------------------------

bool SeparateAdjuster::SimilarityCorrection(Network* network, SweepFigures* figures) {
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

double SeparateAdjuster::Phi(const Network& network) const {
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

void SeparateAdjuster::PackState(const Network& network, Eigen::VectorXd* x) const {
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

void SeparateAdjuster::UnpackState(const Eigen::VectorXd& x, Network* network) const {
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

void SeparateAdjuster::ResetAnderson(const Network& network) {
  history_ = 0;
  history_head_ = 0;
  for (int j = 0; j < n_cameras_; ++j) {
    reference_rotation_[j] = network.cameras[j].cam_from_world.rotation;
  }
}

bool SeparateAdjuster::AndersonExtrapolate(const Eigen::VectorXd& x, const Eigen::VectorXd& g,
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

void SeparateAdjuster::RunIterations(Network* network) {
  Summary& summary = solution_.summary;
  const auto start = Clock::now();
  const bool accelerated = options_.method == Method::kAccelerated;
  const bool anderson = accelerated && options_.anderson_depth > 0;
  double phi = Phi(*network);
  if (summary.history.empty()) summary.initial_phi = phi;
  if (anderson) ResetAnderson(*network);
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
        (decrease >= 0 && decrease <= options_.phi_tolerance * (phi_new + decrease))) {
      summary.termination = Termination::kConverged;
      summary.converged = true;
      break;
    }
  }
  summary.phi = phi;
  summary.time_us += Micros(start, Clock::now());
}

int SeparateAdjuster::FlagOutliers(const Network& network) {
  const double sigma0 = solution_.summary.sigma0;
  int flagged = 0;
  for (int o = 0; o < n_observations_; ++o) {
    ObservationSolution& s = solution_.observations[o];
    if (!s.used) continue;
    const Eigen::Vector2d normalised =
        s.residual_px.cwiseQuotient(network.observations[o].sigma_px) / std::max(sigma0, 1e-300);
    s.outlier = normalised.cwiseAbs().maxCoeff() > options_.outlier_threshold;
    flagged += s.outlier ? 1 : 0;
  }
  return flagged;
}

void SeparateAdjuster::ComputeCovariances(const Network& network) {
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

const Solution& SeparateAdjuster::Solve(Network* network) {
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
  summary.points_flagged = 0;
  for (const PointSolution& p : solution_.points) summary.points_flagged += p.flagged ? 1 : 0;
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
