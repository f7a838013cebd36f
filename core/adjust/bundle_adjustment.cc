#include "core/adjust/bundle_adjustment.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/QR>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>
#include <map>
#include <string>
#include <vector>

#include "core/adjust/pose_covariance.h"
#include "core/geometry/rotation.h"

namespace sepadj {
namespace {

using Clock = std::chrono::steady_clock;

constexpr int kMaxCameraColumns = 6 + kMaxIntrinsics;
using Matrix23 = Eigen::Matrix<double, 2, 3>;
using Matrix2C = Eigen::Matrix<double, 2, kMaxCameraColumns>;
using MatrixC3 = Eigen::Matrix<double, kMaxCameraColumns, 3>;
using Matrix37 = Eigen::Matrix<double, 3, 7>;
using Matrix67 = Eigen::Matrix<double, 6, 7>;
using Matrix7 = Eigen::Matrix<double, 7, 7>;
using Vector7 = Eigen::Matrix<double, 7, 1>;
using Vector6 = Eigen::Matrix<double, 6, 1>;
using BlockMatrix =
    Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxCameraColumns, kMaxCameraColumns>;

// LM: first damping when a Gauss-Newton step fails, and how often to retry.
constexpr double kInitialMu = 1e-4;
constexpr double kMaxMu = 1e10;
constexpr int kMaxAttempts = 16;
// A step below this many standard deviations of every unknown cannot change
// phi any more (its effect is below the round-off of phi).
constexpr double kTinyScaledStep = 1e-10;
// A predicted decrease below this fraction of phi is below the round-off of
// summing phi over the observations: no step can show it, so a failed step
// there is the minimum (phi_tolerance 0 means "to the minimum", not "never").
constexpr double kPhiRoundOff = 1e-13;

double Micros(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::micro>(b - a).count();
}

// The conditioning test of the separate adjustment, so that both methods
// flag the same blocks: Jacobi scaling, then the LDLT pivot ratio.
template <class Matrix>
bool WellConditioned(const Matrix& n, double min_rcond) {
  if (n.rows() == 0) return true;
  Eigen::Matrix<double, Matrix::RowsAtCompileTime, 1, 0, Matrix::MaxRowsAtCompileTime, 1> d =
      n.diagonal();
  for (int i = 0; i < d.size(); ++i) {
    if (!(d[i] > 0) || !std::isfinite(d[i])) return false;
    d[i] = 1.0 / std::sqrt(d[i]);
  }
  const Matrix scaled = d.asDiagonal() * n * d.asDiagonal();
  Eigen::LDLT<Matrix> ldlt(scaled);
  if (ldlt.info() != Eigen::Success) return false;
  const auto pivots = ldlt.vectorD();
  return pivots.minCoeff() > min_rcond * pivots.maxCoeff();
}

// Infinitesimal similarity in the scaled parameters a = (dT, L dtheta, L ds)
// about `center` (see the header). The point rows are also the inner-
// constraint rows of a point or a camera centre.
struct SimilarityFrame {
  Eigen::Vector3d center = Eigen::Vector3d::Zero();
  double length = 1.0;
};

Matrix37 PointSimilarity(const SimilarityFrame& f, const Eigen::Vector3d& x) {
  const Eigen::Vector3d d = (x - f.center) / f.length;
  Matrix37 g;
  g.leftCols<3>().setIdentity();
  g.middleCols<3>(3) = -Skew(d);
  g.col(6) = d;
  return g;
}

// Rows (dw, dt) of the pose of a camera: the pose change that keeps every
// image unchanged when the world undergoes the similarity.
Matrix67 PoseSimilarity(const SimilarityFrame& f, const Rigid3& pose) {
  const Eigen::Matrix3d& r = pose.rotation;
  const Eigen::Vector3d q = (r * f.center + pose.translation) / f.length;
  Matrix67 g = Matrix67::Zero();
  g.block<3, 3>(0, 3) = -r / f.length;
  g.block<3, 3>(3, 0) = -r;
  g.block<3, 3>(3, 3) = -Skew(q) * r;
  g.block<3, 1>(3, 6) = q;
  return g;
}

struct IntrinsicsBlock {
  int offset = 0;  // in the reduced vector
  int n = 0;
  std::array<int, kMaxIntrinsics> index{};  // into Intrinsics::values
  std::vector<int> cameras;                 // members (one unless a group)
};

// One image observation, linearised.
struct ObservationLinearisation {
  Matrix2C jc = Matrix2C::Zero();    // d r / d camera-side unknowns, ncols valid
  Matrix23 jp = Matrix23::Zero();    // d r / d point, zero for fixed coordinates
  MatrixC3 wjcp = MatrixC3::Zero();  // jc^T W jp: this observation's part of W
  MatrixC3 e = MatrixC3::Zero();     // wjcp V_i^-1 (current damping)
  Eigen::Vector2d r = Eigen::Vector2d::Zero();
  Eigen::Vector2d w = Eigen::Vector2d::Zero();
  std::array<int, kMaxCameraColumns> col{};  // reduced index of each jc column
  int ncols = 0;
  bool evaluated = false;  // used and the residual could be computed
  bool active = false;     // in the normal equations
};

struct PointLinearisation {
  Eigen::Matrix3d v = Eigen::Matrix3d::Identity();      // undamped V_i
  Eigen::Matrix3d v_inv = Eigen::Matrix3d::Identity();  // of the damped V_i
  Eigen::Vector3d b = Eigen::Vector3d::Zero();
  Eigen::Vector3d dx = Eigen::Vector3d::Zero();
  bool active = false;  // has unknowns and is not flagged
};

struct SavedState {
  std::vector<Eigen::Vector3d> xyz;
  std::vector<Rigid3> pose;
  std::vector<Intrinsics> intrinsics;
};

std::string Vec3String(const Eigen::Vector3d& v) {
  char buf[96];
  std::snprintf(buf, sizeof buf, "(%.2f, %.2f, %.2f)", v.x(), v.y(), v.z());
  return buf;
}

// Two uses: BundleAdjust (solves, writes the network) and
// ComputeFullCovariance (reads the network only; out_ is null). Both end in
// the same ComputeCovariance().
class BundleSolver {
 public:
  // Solve: `network` is the start and receives the solution.
  BundleSolver(Network* network, const AdjustmentOptions& options, Solution* solution)
      : net_(*network), out_(network), opt_(options), sol_(*solution), who_("bundle adjustment") {}
  // Covariance only: `network` is not changed.
  BundleSolver(const Network& network, const AdjustmentOptions& options, Solution* solution)
      : net_(network), out_(nullptr), opt_(options), sol_(*solution), who_("full covariance") {}

  // Solve: structure, the datum reference at the start, a fresh solution.
  Status Prepare();
  Status Solve(Clock::time_point start);
  // Covariance only: structure, the datum reference at the current values,
  // the solution's used observations, flags and sigma0 as they are.
  Status FullCovariance();

 private:
  Status PrepareStructure();
  void SetDatumReference();
  Termination RunIterations(Clock::time_point start, Status* error);
  void Linearise();
  void BuildReduced(double mu);
  bool Factor();
  void BackSubstitute();
  void ProjectToInnerConstraints();
  double PredictedDecrease() const;
  double ActivePhi(double total_phi) const;
  double ScaledStep() const;
  void Save();
  void Restore();
  bool ApplyStep(double* max_correction);
  // The full-network covariance at the current values (header): returns
  // false, writing nothing, when the reduced system cannot be factored.
  bool ComputeCovariance(double sigma0);
  void CountFlags();
  int FlagOutliers(double sigma0);
  std::string DescribeSingularity() const;
  void UpdateFreeNetworkTerms();

  const Network& net_;
  Network* out_;  // null: covariance only, never written
  const AdjustmentOptions& opt_;
  Solution& sol_;
  std::string who_;  // prefix of the error messages
  int n_cameras_ = 0, n_points_ = 0, n_observations_ = 0;
  bool free_ = false;

  // Structure.
  std::vector<int> pose_offset_;      // per camera, -1: fixed
  std::vector<int> block_of_camera_;  // per camera, -1: no interior unknowns
  std::vector<IntrinsicsBlock> blocks_;
  int n_reduced_ = 0;
  std::vector<unsigned char> mask_;  // per point, bit a: coordinate a adjusted
  std::vector<int> point_obs_begin_, point_obs_;
  std::vector<int> camera_obs_begin_, camera_obs_;
  SimilarityFrame frame_;
  // x0 of the inner constraints: the start (solve) or the current values
  // (covariance only).
  std::vector<Eigen::Vector3d> point0_, center0_;
  // Flags the caller's solution already has (covariance only): kept.
  std::vector<unsigned char> keep_camera_flag_, keep_point_flag_;

  // Linearisation.
  std::vector<ObservationLinearisation> obs_;
  std::vector<PointLinearisation> pts_;
  std::vector<unsigned char> camera_flagged_, point_flagged_;
  std::vector<unsigned char> reduced_active_;
  Eigen::MatrixXd u_;
  Eigen::VectorXd bc_;
  bool first_linearisation_ = true;

  // Free network, at the current linearisation.
  std::vector<Matrix67> pose_g_;      // G, pose rows (zero if inactive)
  std::vector<Matrix67> pose_gsel_;   // G_sel, pose rows: dt rows -R G_X(C0)
  Matrix7 m7_ = Matrix7::Identity();  // G_sel^T G
  Vector7 drift_ = Vector7::Zero();   // G_sel^T (x - x0)
  Eigen::MatrixXd reduced_g_;         // camera rows of G (n_reduced x 7)

  // Reduced system.
  Eigen::MatrixXd s_;  // Jacobi-scaled after Factor()
  Eigen::VectorXd rhs_, dy_, scale_;
  Eigen::LLT<Eigen::MatrixXd> llt_;

  SavedState saved_;
  std::vector<int> local_;  // scratch: the observations of one point
};

Status BundleSolver::PrepareStructure() {
  n_cameras_ = static_cast<int>(net_.cameras.size());
  n_points_ = static_cast<int>(net_.points.size());
  n_observations_ = static_cast<int>(net_.observations.size());
  free_ = IsFreeNetwork(net_);

  point_obs_begin_.assign(n_points_ + 1, 0);
  camera_obs_begin_.assign(n_cameras_ + 1, 0);
  for (int k = 0; k < n_observations_; ++k) {
    const Observation& o = net_.observations[k];
    if (o.camera < 0 || o.camera >= n_cameras_ || o.point < 0 || o.point >= n_points_) {
      return Error{who_ + ": observation " + std::to_string(k) +
                   " refers to a camera or point out of range (validate the network first)"};
    }
    ++point_obs_begin_[o.point + 1];
    ++camera_obs_begin_[o.camera + 1];
  }
  for (int i = 0; i < n_points_; ++i) point_obs_begin_[i + 1] += point_obs_begin_[i];
  for (int j = 0; j < n_cameras_; ++j) camera_obs_begin_[j + 1] += camera_obs_begin_[j];
  point_obs_.resize(n_observations_);
  camera_obs_.resize(n_observations_);
  int most_rays = 0;
  for (int i = 0; i < n_points_; ++i) {
    most_rays = std::max(most_rays, point_obs_begin_[i + 1] - point_obs_begin_[i]);
  }
  local_.assign(most_rays, 0);
  {
    std::vector<int> pfill(point_obs_begin_.begin(), point_obs_begin_.end() - 1);
    std::vector<int> cfill(camera_obs_begin_.begin(), camera_obs_begin_.end() - 1);
    for (int k = 0; k < n_observations_; ++k) {
      point_obs_[pfill[net_.observations[k].point]++] = k;
      camera_obs_[cfill[net_.observations[k].camera]++] = k;
    }
  }

  // Reduced layout: poses, then one interior block per camera or group.
  pose_offset_.assign(n_cameras_, -1);
  block_of_camera_.assign(n_cameras_, -1);
  blocks_.clear();
  int offset = 0;
  for (int j = 0; j < n_cameras_; ++j) {
    if (!net_.cameras[j].fixed) {
      pose_offset_[j] = offset;
      offset += 6;
    }
  }
  std::map<std::string, int> group_block;
  for (int j = 0; j < n_cameras_; ++j) {
    const Camera& c = net_.cameras[j];
    if (c.adjust_intrinsics.empty()) {
      if (!c.intrinsics_group.empty() && group_block.count(c.intrinsics_group) != 0) {
        return Error{who_ + ": camera " + c.id + " is in intrinsics group " + c.intrinsics_group +
                     " but adjusts no intrinsics; the group's members must adjust the same"};
      }
      continue;
    }
    if (c.adjust_intrinsics.size() > static_cast<size_t>(kMaxIntrinsics)) {
      return Error{who_ + ": camera " + c.id + " adjusts too many intrinsics"};
    }
    for (int idx : c.adjust_intrinsics) {
      if (idx < 0 || idx >= IntrinsicCount(c.intrinsics.model)) {
        return Error{who_ + ": camera " + c.id + " adjusts intrinsic index " + std::to_string(idx) +
                     ", which its model does not have"};
      }
    }
    if (!c.intrinsics_group.empty()) {
      auto it = group_block.find(c.intrinsics_group);
      if (it != group_block.end()) {
        IntrinsicsBlock& b = blocks_[it->second];
        const Camera& first = net_.cameras[b.cameras.front()];
        if (first.intrinsics.model != c.intrinsics.model ||
            first.adjust_intrinsics != c.adjust_intrinsics) {
          return Error{who_ + ": cameras " + first.id + " and " + c.id + " of intrinsics group " +
                       c.intrinsics_group +
                       " differ in model or adjust_intrinsics; a group is one camera"};
        }
        b.cameras.push_back(j);
        block_of_camera_[j] = it->second;
        continue;
      }
      group_block[c.intrinsics_group] = static_cast<int>(blocks_.size());
    }
    IntrinsicsBlock b;
    b.offset = offset;
    b.n = static_cast<int>(c.adjust_intrinsics.size());
    std::copy(c.adjust_intrinsics.begin(), c.adjust_intrinsics.end(), b.index.begin());
    b.cameras.push_back(j);
    offset += b.n;
    block_of_camera_[j] = static_cast<int>(blocks_.size());
    blocks_.push_back(std::move(b));
  }
  n_reduced_ = offset;

  mask_.resize(n_points_);
  for (int i = 0; i < n_points_; ++i) {
    unsigned char m = 0;
    for (int a = 0; a < 3; ++a) m |= net_.points[i].IsAdjusted(a) ? (1u << a) : 0u;
    mask_[i] = m;
  }

  obs_.assign(n_observations_, ObservationLinearisation{});
  pts_.assign(n_points_, PointLinearisation{});
  camera_flagged_.assign(n_cameras_, 0);
  point_flagged_.assign(n_points_, 0);
  keep_camera_flag_.assign(n_cameras_, 0);
  keep_point_flag_.assign(n_points_, 0);
  reduced_active_.assign(n_reduced_, 0);
  u_.setZero(n_reduced_, n_reduced_);
  bc_.setZero(n_reduced_);
  s_.setZero(n_reduced_, n_reduced_);
  rhs_.setZero(n_reduced_);
  dy_.setZero(n_reduced_);
  scale_.setOnes(n_reduced_);
  pose_g_.assign(n_cameras_, Matrix67::Zero());
  pose_gsel_.assign(n_cameras_, Matrix67::Zero());
  reduced_g_.setZero(n_reduced_, 7);
  return Status::Ok();
}

void BundleSolver::SetDatumReference() {
  // x0 of the inner constraints, and the similarity frame: centroid and
  // spread of the points and centres at the network's current values.
  point0_.resize(n_points_);
  center0_.resize(n_cameras_);
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  int count = 0;
  for (int i = 0; i < n_points_; ++i) {
    point0_[i] = net_.points[i].xyz;
    if (point0_[i].allFinite()) {
      sum += point0_[i];
      ++count;
    }
  }
  for (int j = 0; j < n_cameras_; ++j) {
    center0_[j] = net_.cameras[j].cam_from_world.Center();
    if (center0_[j].allFinite()) {
      sum += center0_[j];
      ++count;
    }
  }
  frame_.center = count > 0 ? Eigen::Vector3d(sum / count) : Eigen::Vector3d::Zero();
  double spread = 0;
  for (const auto* v : {&point0_, &center0_}) {
    for (const Eigen::Vector3d& x : *v) {
      if (x.allFinite()) spread += (x - frame_.center).squaredNorm();
    }
  }
  frame_.length = count > 0 && spread > 0 ? std::sqrt(spread / count) : 1.0;
}

Status BundleSolver::Prepare() {
  if (Status s = PrepareStructure(); !s.ok()) return s;
  // A group is one physical camera: start every member from the first one's
  // interior values (the file contract says they are equal).
  for (const IntrinsicsBlock& b : blocks_) {
    const Intrinsics first = out_->cameras[b.cameras.front()].intrinsics;
    for (int j : b.cameras) {
      for (int q = 0; q < b.n; ++q) out_->cameras[j].intrinsics[b.index[q]] = first[b.index[q]];
    }
  }
  SetDatumReference();  // the start

  // Solution, and the observations that cannot be used at all.
  sol_.points.assign(n_points_, PointSolution{});
  sol_.cameras.assign(n_cameras_, CameraSolution{});
  sol_.observations.assign(n_observations_, ObservationSolution{});
  for (int k = 0; k < n_observations_; ++k) {
    const Observation& o = net_.observations[k];
    const Camera& cam = net_.cameras[o.camera];
    Eigen::Vector2d r;
    const bool valid =
        o.uv.allFinite() && o.sigma_px.allFinite() && (o.sigma_px.array() > 0).all() &&
        ObservationResidual(cam.intrinsics, cam.cam_from_world * net_.points[o.point].xyz, o.uv, &r,
                            nullptr, nullptr) &&
        r.allFinite();
    sol_.observations[k].used = valid;
    if (valid) sol_.observations[k].residual_px = r;
  }
  return Status::Ok();
}

Status BundleSolver::FullCovariance() {
  if (sol_.observations.size() != net_.observations.size()) {
    return Error{who_ + ": the solution has " + std::to_string(sol_.observations.size()) +
                 " observations, the network " + std::to_string(net_.observations.size()) +
                 " (the solution must be the network's)"};
  }
  const double sigma0 = sol_.summary.sigma0;
  if (!(sigma0 >= 0) || !std::isfinite(sigma0)) {
    return Error{who_ + ": summary.sigma0 must be finite and >= 0"};
  }
  if (Status s = PrepareStructure(); !s.ok()) return s;
  SetDatumReference();  // the current values
  if (sol_.points.size() == net_.points.size()) {
    for (int i = 0; i < n_points_; ++i) keep_point_flag_[i] = sol_.points[i].flagged ? 1 : 0;
  }
  if (sol_.cameras.size() == net_.cameras.size()) {
    for (int j = 0; j < n_cameras_; ++j) keep_camera_flag_[j] = sol_.cameras[j].flagged ? 1 : 0;
  }
  if (!ComputeCovariance(sigma0)) return Error{DescribeSingularity()};
  CountFlags();
  return Status::Ok();
}

void BundleSolver::Linearise() {
  const double min_rcond = opt_.min_reciprocal_condition;
  for (int k = 0; k < n_observations_; ++k) {
    ObservationLinearisation& l = obs_[k];
    l.evaluated = l.active = false;
    if (!sol_.observations[k].used) continue;
    const Observation& o = net_.observations[k];
    // (BundleAdjust marks these unused; a caller's solution might not.)
    if (!o.sigma_px.allFinite() || !(o.sigma_px.array() > 0).all()) continue;
    const Camera& cam = net_.cameras[o.camera];
    const Eigen::Vector3d xc = cam.cam_from_world * net_.points[o.point].xyz;
    Matrix23 dp;
    IntrinsicsJacobian dk;
    if (!ObservationResidual(cam.intrinsics, xc, o.uv, &l.r, &dp, &dk) || !l.r.allFinite()) {
      continue;
    }
    l.evaluated = true;
    l.w = o.sigma_px.array().square().inverse();
    l.jp.noalias() = dp * cam.cam_from_world.rotation;
    for (int a = 0; a < 3; ++a) {
      if (!(mask_[o.point] & (1u << a))) l.jp.col(a).setZero();
    }
    int n = 0;
    if (pose_offset_[o.camera] >= 0) {
      l.jc.leftCols<3>().noalias() = -dp * Skew(xc);
      l.jc.middleCols<3>(3) = dp;
      for (int q = 0; q < 6; ++q) l.col[q] = pose_offset_[o.camera] + q;
      n = 6;
    }
    if (block_of_camera_[o.camera] >= 0) {
      const IntrinsicsBlock& b = blocks_[block_of_camera_[o.camera]];
      for (int q = 0; q < b.n; ++q, ++n) {
        l.jc.col(n) = dk.col(b.index[q]);
        l.col[n] = b.offset + q;
      }
    }
    l.ncols = n;
  }

  // Cameras: the block of each camera's own unknowns from its own
  // observations (the separate adjustment's resection block). A flag the
  // caller's solution has is kept (covariance only).
  for (int j = 0; j < n_cameras_; ++j) {
    camera_flagged_[j] = keep_camera_flag_[j];
    const int n = (pose_offset_[j] >= 0 ? 6 : 0) +
                  (block_of_camera_[j] >= 0 ? blocks_[block_of_camera_[j]].n : 0);
    if (n == 0 || camera_flagged_[j]) continue;
    BlockMatrix a = BlockMatrix::Zero(n, n);
    int seen = 0;
    for (int p = camera_obs_begin_[j]; p < camera_obs_begin_[j + 1]; ++p) {
      const ObservationLinearisation& l = obs_[camera_obs_[p]];
      if (!l.evaluated) continue;
      const auto jc = l.jc.leftCols(n);
      a.noalias() += jc.transpose() * l.w.asDiagonal() * jc;
      ++seen;
    }
    camera_flagged_[j] = seen == 0 || !WellConditioned(a, min_rcond);
  }

  // Points: V_i from the observations of unflagged cameras (and control).
  for (int i = 0; i < n_points_; ++i) {
    PointLinearisation& p = pts_[i];
    p.active = false;
    point_flagged_[i] = keep_point_flag_[i];
    if (mask_[i] == 0 || point_flagged_[i]) continue;
    Eigen::Matrix3d v = Eigen::Matrix3d::Zero();
    Eigen::Vector3d b = Eigen::Vector3d::Zero();
    for (int q = point_obs_begin_[i]; q < point_obs_begin_[i + 1]; ++q) {
      const int k = point_obs_[q];
      const ObservationLinearisation& l = obs_[k];
      if (!l.evaluated || camera_flagged_[net_.observations[k].camera]) continue;
      const Matrix23 wjp = l.w.asDiagonal() * l.jp;
      v.noalias() += l.jp.transpose() * wjp;
      b.noalias() -= wjp.transpose() * l.r;
    }
    const Point& point = net_.points[i];
    if (point.is_control) {
      for (int a = 0; a < 3; ++a) {
        if (point.control.IsFixed(a)) continue;
        const double w = 1.0 / (point.control.sigma[a] * point.control.sigma[a]);
        v(a, a) += w;
        b[a] -= w * (point.xyz[a] - point.control.xyz[a]);
      }
    }
    for (int a = 0; a < 3; ++a) {
      if (mask_[i] & (1u << a)) continue;
      v.row(a).setZero();
      v.col(a).setZero();
      v(a, a) = 1.0;
      b[a] = 0.0;
    }
    if (!WellConditioned(v, min_rcond)) {
      point_flagged_[i] = 1;
      continue;
    }
    p.v = v;
    p.b = b;
    p.active = true;
  }

  // The normal equations hold the observations of unflagged cameras and of
  // unflagged points that are either solved or fixed (a flagged point is left
  // out: held at its value it would act as a control point).
  std::fill(reduced_active_.begin(), reduced_active_.end(), 0);
  u_.setZero();
  bc_.setZero();
  std::vector<int> active_per_camera(n_cameras_, 0);
  for (int k = 0; k < n_observations_; ++k) {
    ObservationLinearisation& l = obs_[k];
    const Observation& o = net_.observations[k];
    l.active = l.evaluated && !camera_flagged_[o.camera] && !point_flagged_[o.point] &&
               (mask_[o.point] == 0 || pts_[o.point].active);
    if (!l.active) continue;
    ++active_per_camera[o.camera];
    const int n = l.ncols;
    const auto jc = l.jc.leftCols(n);
    const Eigen::Matrix<double, Eigen::Dynamic, 2, 0, kMaxCameraColumns, 2> jcw =
        jc.transpose() * l.w.asDiagonal();
    l.wjcp.topRows(n).noalias() = jcw * l.jp;
    const BlockMatrix ujj = jcw * jc;
    const Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxCameraColumns, 1> bj = -(jcw * l.r);
    for (int a = 0; a < n; ++a) {
      reduced_active_[l.col[a]] = 1;
      bc_[l.col[a]] += bj[a];
      for (int c = 0; c < n; ++c) u_(l.col[a], l.col[c]) += ujj(a, c);
    }
  }
  for (int j = 0; j < n_cameras_; ++j) {
    const bool has_unknowns = pose_offset_[j] >= 0 || block_of_camera_[j] >= 0;
    if (has_unknowns && active_per_camera[j] == 0) camera_flagged_[j] = 1;
  }
  if (free_) UpdateFreeNetworkTerms();
}

void BundleSolver::UpdateFreeNetworkTerms() {
  // G at the current values, G_sel at the start (the datum's reference).
  m7_.setZero();
  drift_.setZero();
  reduced_g_.setZero();
  for (int i = 0; i < n_points_; ++i) {
    if (!pts_[i].active) continue;
    const Point& p = net_.points[i];
    const Matrix37 gsel = PointSimilarity(frame_, point0_[i]);
    m7_.noalias() += gsel.transpose() * PointSimilarity(frame_, p.xyz);
    drift_.noalias() += gsel.transpose() * (p.xyz - point0_[i]);
  }
  for (int j = 0; j < n_cameras_; ++j) {
    pose_g_[j].setZero();
    pose_gsel_[j].setZero();
    if (pose_offset_[j] < 0 || camera_flagged_[j]) continue;
    const Rigid3& pose = net_.cameras[j].cam_from_world;
    const Matrix37 gc0 = PointSimilarity(frame_, center0_[j]);
    pose_g_[j] = PoseSimilarity(frame_, pose);
    // dC = -R^T dt, so G_X(C0)^T dC = (-R G_X(C0))^T dt.
    pose_gsel_[j].bottomRows<3>().noalias() = -pose.rotation * gc0;
    m7_.noalias() += pose_gsel_[j].transpose() * pose_g_[j];
    drift_.noalias() += gc0.transpose() * (pose.Center() - center0_[j]);
    reduced_g_.middleRows<6>(pose_offset_[j]) = pose_g_[j];
  }
}

void BundleSolver::BuildReduced(double mu) {
  s_ = u_;
  if (mu > 0) s_.diagonal() += mu * u_.diagonal();
  rhs_ = bc_;
  std::vector<int>& local = local_;
  for (int i = 0; i < n_points_; ++i) {
    PointLinearisation& p = pts_[i];
    if (!p.active) continue;
    Eigen::Matrix3d v = p.v;
    if (mu > 0) {
      for (int a = 0; a < 3; ++a) {
        if (mask_[i] & (1u << a)) v(a, a) *= 1.0 + mu;
      }
    }
    // v is positive definite (WellConditioned accepted it).
    p.v_inv = v.llt().solve(Eigen::Matrix3d::Identity());
    int m = 0;
    for (int q = point_obs_begin_[i]; q < point_obs_begin_[i + 1]; ++q) {
      const int k = point_obs_[q];
      ObservationLinearisation& l = obs_[k];
      if (!l.active || l.ncols == 0) continue;
      l.e.topRows(l.ncols).noalias() = l.wjcp.topRows(l.ncols) * p.v_inv;
      const Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxCameraColumns, 1> eb =
          l.e.topRows(l.ncols) * p.b;
      for (int a = 0; a < l.ncols; ++a) rhs_[l.col[a]] -= eb[a];
      local[m++] = k;
    }
    for (int x = 0; x < m; ++x) {
      const ObservationLinearisation& lk = obs_[local[x]];
      for (int y = 0; y < m; ++y) {
        const ObservationLinearisation& ll = obs_[local[y]];
        const BlockMatrix prod = lk.e.topRows(lk.ncols) * ll.wjcp.topRows(ll.ncols).transpose();
        for (int a = 0; a < lk.ncols; ++a) {
          for (int c = 0; c < ll.ncols; ++c) s_(lk.col[a], ll.col[c]) -= prod(a, c);
        }
      }
    }
  }
  for (int c = 0; c < n_reduced_; ++c) {
    if (reduced_active_[c]) continue;
    s_.row(c).setZero();
    s_.col(c).setZero();
    s_(c, c) = 1.0;
    rhs_[c] = 0.0;
  }
}

bool BundleSolver::Factor() {
  if (n_reduced_ == 0) return true;
  for (int c = 0; c < n_reduced_; ++c) {
    const double d = s_(c, c);
    if (!(d > 0) || !std::isfinite(d)) return false;
    scale_[c] = 1.0 / std::sqrt(d);
  }
  s_.array().colwise() *= scale_.array();
  s_.array().rowwise() *= scale_.transpose().array();
  if (free_) {
    // Regulariser B B^T on the camera block, B the camera rows of the null
    // space, orthonormal in the scaled space (eigenvalue 1 like diag(S)).
    const Eigen::MatrixXd bz = scale_.cwiseInverse().asDiagonal() * reduced_g_;
    Eigen::HouseholderQR<Eigen::MatrixXd> qr(bz);
    const Eigen::VectorXd rdiag = qr.matrixQR().diagonal().head(std::min<int>(7, n_reduced_));
    if (n_reduced_ < 7 || !(rdiag.cwiseAbs().minCoeff() > 1e-10 * rdiag.cwiseAbs().maxCoeff())) {
      return false;  // fewer than two cameras carry the datum
    }
    const Eigen::MatrixXd q = qr.householderQ() * Eigen::MatrixXd::Identity(n_reduced_, 7);
    s_.noalias() += q * q.transpose();
  }
  llt_.compute(s_);
  if (llt_.info() != Eigen::Success) return false;
  // Hager's estimate, not the pivot ratio: a datum defect leaves pivots of
  // 1e-10 after the cancellation in S, but an rcond near round-off.
  const double rcond = llt_.rcond();
  return std::isfinite(rcond) && rcond > opt_.min_reciprocal_condition;
}

void BundleSolver::BackSubstitute() {
  if (n_reduced_ > 0) {
    dy_ = scale_.asDiagonal() * llt_.solve(scale_.asDiagonal() * rhs_);
  }
  for (int i = 0; i < n_points_; ++i) {
    PointLinearisation& p = pts_[i];
    p.dx.setZero();
    if (!p.active) continue;
    Eigen::Vector3d b = p.b;
    for (int q = point_obs_begin_[i]; q < point_obs_begin_[i + 1]; ++q) {
      const ObservationLinearisation& l = obs_[point_obs_[q]];
      if (!l.active) continue;
      for (int a = 0; a < l.ncols; ++a) b.noalias() -= l.wjcp.row(a).transpose() * dy_[l.col[a]];
    }
    p.dx.noalias() = p.v_inv * b;
  }
}

void BundleSolver::ProjectToInnerConstraints() {
  // h <- h - G a with G_sel^T (x + h - x0) = 0 (header, step 2).
  Vector7 s = drift_;
  for (int i = 0; i < n_points_; ++i) {
    if (pts_[i].active) s.noalias() += PointSimilarity(frame_, point0_[i]).transpose() * pts_[i].dx;
  }
  for (int j = 0; j < n_cameras_; ++j) {
    if (pose_offset_[j] < 0 || camera_flagged_[j]) continue;
    s.noalias() += pose_gsel_[j].transpose() * dy_.segment<6>(pose_offset_[j]);
  }
  const Vector7 a = m7_.ldlt().solve(s);
  for (int i = 0; i < n_points_; ++i) {
    if (pts_[i].active) pts_[i].dx.noalias() -= PointSimilarity(frame_, net_.points[i].xyz) * a;
  }
  for (int j = 0; j < n_cameras_; ++j) {
    if (pose_offset_[j] < 0 || camera_flagged_[j]) continue;
    dy_.segment<6>(pose_offset_[j]).noalias() -= pose_g_[j] * a;
  }
}

double BundleSolver::PredictedDecrease() const {
  // phi(h) ~ phi - 2 h^T b + h^T N h with the undamped N.
  double hb = n_reduced_ > 0 ? dy_.dot(bc_) : 0.0;
  double hnh = 0;
  for (int i = 0; i < n_points_; ++i) {
    const PointLinearisation& p = pts_[i];
    if (!p.active) continue;
    hb += p.dx.dot(p.b);
    const Point& point = net_.points[i];
    if (point.is_control) {
      for (int a = 0; a < 3; ++a) {
        if (!point.control.IsFixed(a)) {
          hnh += p.dx[a] * p.dx[a] / (point.control.sigma[a] * point.control.sigma[a]);
        }
      }
    }
  }
  for (int k = 0; k < n_observations_; ++k) {
    const ObservationLinearisation& l = obs_[k];
    if (!l.active) continue;
    Eigen::Vector2d jh = Eigen::Vector2d::Zero();
    for (int a = 0; a < l.ncols; ++a) jh.noalias() += l.jc.col(a) * dy_[l.col[a]];
    const int i = net_.observations[k].point;
    if (pts_[i].active) jh.noalias() += l.jp * pts_[i].dx;
    hnh += (jh.array().square() * l.w.array()).sum();
  }
  return 2.0 * hb - hnh;
}

double BundleSolver::ActivePhi(double total_phi) const {
  // phi of what the normal equations model: the observations that are in
  // them (residual_px from the last ComputePhi) and the control of solved
  // points. The frozen residuals of a flagged point or camera change with
  // the others' steps to first order; left in, they would veto good steps.
  if (!std::isfinite(total_phi)) return total_phi;
  double phi = 0;
  for (int k = 0; k < n_observations_; ++k) {
    if (!obs_[k].active) continue;
    phi += (sol_.observations[k].residual_px.cwiseQuotient(net_.observations[k].sigma_px))
               .squaredNorm();
  }
  for (int i = 0; i < n_points_; ++i) {
    const Point& p = net_.points[i];
    if (pts_[i].active && p.is_control) phi += p.control.Phi(p.xyz);
  }
  return phi;
}

double BundleSolver::ScaledStep() const {
  // Each unknown's step in units of its own (conditional) standard deviation.
  double m = 0;
  for (int c = 0; c < n_reduced_; ++c) {
    if (reduced_active_[c]) m = std::max(m, std::abs(dy_[c]) / scale_[c]);
  }
  for (int i = 0; i < n_points_; ++i) {
    const PointLinearisation& p = pts_[i];
    if (!p.active) continue;
    for (int a = 0; a < 3; ++a) m = std::max(m, std::abs(p.dx[a]) * std::sqrt(p.v(a, a)));
  }
  return m;
}

void BundleSolver::Save() {
  saved_.xyz.resize(n_points_);
  saved_.pose.resize(n_cameras_);
  saved_.intrinsics.resize(n_cameras_);
  for (int i = 0; i < n_points_; ++i) saved_.xyz[i] = net_.points[i].xyz;
  for (int j = 0; j < n_cameras_; ++j) {
    saved_.pose[j] = net_.cameras[j].cam_from_world;
    saved_.intrinsics[j] = net_.cameras[j].intrinsics;
  }
}

void BundleSolver::Restore() {
  Network& out = *out_;
  for (int i = 0; i < n_points_; ++i) out.points[i].xyz = saved_.xyz[i];
  for (int j = 0; j < n_cameras_; ++j) {
    out.cameras[j].cam_from_world = saved_.pose[j];
    out.cameras[j].intrinsics = saved_.intrinsics[j];
  }
}

bool BundleSolver::ApplyStep(double* max_correction) {
  // Validate everything before writing anything.
  if (n_reduced_ > 0 && !dy_.allFinite()) return false;
  for (int i = 0; i < n_points_; ++i) {
    if (pts_[i].active && !(net_.points[i].xyz + pts_[i].dx).allFinite()) return false;
  }
  for (const IntrinsicsBlock& b : blocks_) {
    const Intrinsics& k = net_.cameras[b.cameras.front()].intrinsics;
    for (int q = 0; q < b.n; ++q) {
      const double value = k[b.index[q]] + dy_[b.offset + q];
      if (!std::isfinite(value)) return false;
      if (IntrinsicMustBePositive(k.model, b.index[q]) && !(value > 0)) return false;
    }
  }
  std::vector<Rigid3> poses(n_cameras_);
  for (int j = 0; j < n_cameras_; ++j) {
    poses[j] = net_.cameras[j].cam_from_world;
    if (pose_offset_[j] < 0 || camera_flagged_[j]) continue;
    const Vector6 d = dy_.segment<6>(pose_offset_[j]);
    const Eigen::Matrix3d e = RotationFromVector(d.head<3>());
    poses[j].rotation = e * poses[j].rotation;
    poses[j].translation = e * poses[j].translation + d.tail<3>();
    if (!poses[j].rotation.allFinite() || !poses[j].translation.allFinite()) return false;
  }

  Network& out = *out_;
  double moved = 0;
  for (int i = 0; i < n_points_; ++i) {
    if (!pts_[i].active) continue;
    out.points[i].xyz += pts_[i].dx;
    moved = std::max(moved, pts_[i].dx.cwiseAbs().maxCoeff());
  }
  for (int j = 0; j < n_cameras_; ++j) {
    Rigid3& pose = out.cameras[j].cam_from_world;
    if (pose_offset_[j] >= 0 && !camera_flagged_[j]) {
      moved = std::max(moved, (poses[j].Center() - pose.Center()).cwiseAbs().maxCoeff());
      pose = poses[j];
    }
  }
  for (const IntrinsicsBlock& b : blocks_) {
    const Intrinsics first = net_.cameras[b.cameras.front()].intrinsics;
    for (int j : b.cameras) {
      for (int q = 0; q < b.n; ++q) {
        out.cameras[j].intrinsics[b.index[q]] = first[b.index[q]] + dy_[b.offset + q];
      }
    }
  }
  *max_correction = moved;
  return true;
}

std::string BundleSolver::DescribeSingularity() const {
  // s_ holds the scaled, undamped reduced matrix. Its null vector, fitted by
  // the similarity directions, names the free component of the datum.
  const std::string head = who_ + ": the normal equations are singular: ";
  if (n_reduced_ == 0) return head + "no camera unknowns";
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(s_);
  if (es.info() != Eigen::Success) return head + "(eigen decomposition failed)";
  const Eigen::VectorXd z = es.eigenvectors().col(0);
  Eigen::MatrixXd gz = Eigen::MatrixXd::Zero(n_reduced_, 7);
  for (int j = 0; j < n_cameras_; ++j) {
    if (pose_offset_[j] < 0 || camera_flagged_[j]) continue;
    gz.middleRows<6>(pose_offset_[j]) =
        scale_.segment<6>(pose_offset_[j]).cwiseInverse().asDiagonal() *
        PoseSimilarity(frame_, net_.cameras[j].cam_from_world);
  }
  const Vector7 a = gz.colPivHouseholderQr().solve(z);
  const double misfit = (z - gz * a).norm();
  if (misfit < 0.1) {
    const double at = a.head<3>().norm(), ar = a.segment<3>(3).norm(), as = std::abs(a[6]);
    const double big = std::max({at, ar, as});
    std::string what;
    if (as > 1e-3 * big) {
      what = "the scale is not defined";
    } else if (ar > 1e-3 * big) {
      what = "a rotation about the direction " + Vec3String(a.segment<3>(3).normalized()) +
             " is not defined";
    } else {
      what = "a translation along " + Vec3String(a.head<3>().normalized()) + " is not defined";
    }
    return head + what +
           " by the datum (fix more cameras or add control points: e.g. one fixed camera "
           "leaves the scale free, two control points a rotation about their line)";
  }
  int worst = 0;
  double worst_value = -1;
  for (int j = 0; j < n_cameras_; ++j) {
    double v = 0;
    if (pose_offset_[j] >= 0) v += z.segment<6>(pose_offset_[j]).squaredNorm();
    if (block_of_camera_[j] >= 0) {
      const IntrinsicsBlock& b = blocks_[block_of_camera_[j]];
      v += z.segment(b.offset, b.n).squaredNorm();
    }
    if (v > worst_value) {
      worst_value = v;
      worst = j;
    }
  }
  return head + "the pose or interior parameters of camera " + net_.cameras[worst].id +
         " are not determined by the observations (too few or badly spread points, or an "
         "adjusted interior parameter the geometry cannot separate)";
}

Termination BundleSolver::RunIterations(Clock::time_point start, Status* error) {
  Summary& summary = sol_.summary;
  if (!std::isfinite(ComputePhi(net_, &sol_.observations))) return Termination::kNumericalFailure;
  double mu = 0;
  double last_iteration_us = 0;
  for (int it = 1; it <= opt_.max_iterations; ++it) {
    const auto t0 = Clock::now();
    if (opt_.time_budget_us > 0 && it > 1 &&
        Micros(start, t0) + last_iteration_us > opt_.time_budget_us) {
      return Termination::kTimeBudget;
    }
    Linearise();
    const double phi = ActivePhi(ComputePhi(net_, &sol_.observations));
    bool accepted = false;
    double phi_new = phi, total_new = phi, max_correction = 0, pred = 0, scaled_step = 0;
    for (int attempt = 0; attempt < kMaxAttempts && mu <= kMaxMu; ++attempt) {
      BuildReduced(mu);
      if (!Factor()) {
        if (mu == 0 && first_linearisation_) {
          *error = Error{DescribeSingularity()};
          return Termination::kNumericalFailure;
        }
        mu = mu == 0 ? kInitialMu : mu * 10;
        continue;
      }
      first_linearisation_ = false;
      BackSubstitute();
      if (free_) ProjectToInnerConstraints();
      pred = PredictedDecrease();
      scaled_step = ScaledStep();
      Save();
      if (!ApplyStep(&max_correction)) {
        mu = mu == 0 ? kInitialMu : mu * 10;
        continue;
      }
      total_new = ComputePhi(net_, &sol_.observations);
      phi_new = ActivePhi(total_new);
      // A step whose predicted decrease is below the round-off of phi is
      // judged by the model, not by phi: phi cannot show it, and a point
      // there may still be up to ~1e-5 of its standard deviation from the
      // minimum (sqrt(2 pred) / sigma0). Taken (unless phi rose beyond its
      // round-off), it brings the state to the minimum: the next step is
      // below kTinyScaledStep, or phi no longer decreases.
      const double round_off = kPhiRoundOff * phi;
      if (std::isfinite(phi_new) &&
          (phi_new <= phi || (pred <= round_off && phi_new <= phi + round_off))) {
        accepted = true;
        break;
      }
      Restore();
      // At the minimum a step can only gain round-off: that is convergence,
      // not failure.
      if (pred <= std::max(opt_.phi_tolerance, kPhiRoundOff) * phi ||
          scaled_step < kTinyScaledStep) {
        ComputePhi(net_, &sol_.observations);
        return Termination::kConverged;
      }
      mu = mu == 0 ? kInitialMu : mu * 10;
    }
    if (!accepted) {
      ComputePhi(net_, &sol_.observations);
      return Termination::kNumericalFailure;
    }
    ++summary.iterations;
    summary.history.push_back({summary.iterations, max_correction, total_new});
    const double decrease = phi - phi_new;
    const double rel = phi > 0 ? decrease / phi : 0.0;
    const double rho = pred > 0 ? decrease / pred : 1.0;
    if (rho > 0.75) {
      mu = mu / 10 < 1e-9 ? 0.0 : mu / 10;
    } else if (rho < 0.25) {
      mu = std::max(2 * mu, kInitialMu);
    }
    last_iteration_us = Micros(t0, Clock::now());
    if (rel < opt_.phi_tolerance || phi_new == 0 || scaled_step < kTinyScaledStep) {
      return Termination::kConverged;
    }
  }
  return Termination::kIterationBudget;
}

int BundleSolver::FlagOutliers(double sigma0) {
  int flagged = 0;
  for (int k = 0; k < n_observations_; ++k) {
    ObservationSolution& s = sol_.observations[k];
    if (!s.used) continue;
    const Eigen::Vector2d normalised =
        s.residual_px.cwiseQuotient(net_.observations[k].sigma_px).cwiseAbs();
    s.outlier = sigma0 > 0 && normalised.maxCoeff() / sigma0 > opt_.outlier_threshold;
    flagged += s.outlier ? 1 : 0;
  }
  return flagged;
}

bool BundleSolver::ComputeCovariance(double sigma0) {
  // The one covariance code of BundleAdjust and ComputeFullCovariance: the
  // undamped normal equations at the current values, with the flags, used
  // observations and x0 (point0_, center0_) the caller set up.
  const double s2 = sigma0 * sigma0;
  Linearise();
  BuildReduced(0.0);
  Eigen::MatrixXd q_yy = Eigen::MatrixXd::Zero(n_reduced_, n_reduced_);
  if (n_reduced_ > 0) {
    if (!Factor()) return false;
    q_yy = scale_.asDiagonal() *
           llt_.solve(Eigen::MatrixXd(Eigen::MatrixXd::Identity(n_reduced_, n_reduced_))) *
           scale_.asDiagonal();
  }
  // A caller's solution not sized to the network (covariance only) is.
  if (sol_.points.size() != net_.points.size()) sol_.points.assign(n_points_, PointSolution{});
  if (sol_.cameras.size() != net_.cameras.size()) sol_.cameras.assign(n_cameras_, CameraSolution{});

  // Free network: X = Q0 G_sel, T = G_sel^T X, H = G M7^-1 (header, step 3).
  Eigen::MatrixXd x_c;
  std::vector<Matrix37> x_p;
  Matrix7 t = Matrix7::Zero(), m7_inv = Matrix7::Zero();
  if (free_) {
    m7_inv = m7_.ldlt().solve(Matrix7::Identity());
    Eigen::MatrixXd rhs7 = Eigen::MatrixXd::Zero(n_reduced_, 7);
    for (int j = 0; j < n_cameras_; ++j) {
      if (pose_offset_[j] >= 0 && !camera_flagged_[j]) {
        rhs7.middleRows<6>(pose_offset_[j]) = pose_gsel_[j];
      }
    }
    for (int i = 0; i < n_points_; ++i) {
      if (!pts_[i].active) continue;
      const Matrix37 gsel = PointSimilarity(frame_, point0_[i]);
      for (int q = point_obs_begin_[i]; q < point_obs_begin_[i + 1]; ++q) {
        const ObservationLinearisation& l = obs_[point_obs_[q]];
        if (!l.active) continue;
        for (int a = 0; a < l.ncols; ++a) rhs7.row(l.col[a]).noalias() -= l.e.row(a) * gsel;
      }
    }
    x_c = q_yy * rhs7;
    x_p.assign(n_points_, Matrix37::Zero());
    for (int j = 0; j < n_cameras_; ++j) {
      if (pose_offset_[j] >= 0 && !camera_flagged_[j]) {
        t.noalias() += pose_gsel_[j].transpose() * x_c.middleRows<6>(pose_offset_[j]);
      }
    }
    for (int i = 0; i < n_points_; ++i) {
      if (!pts_[i].active) continue;
      const Matrix37 gsel = PointSimilarity(frame_, point0_[i]);
      Matrix37 x = pts_[i].v_inv * gsel;
      for (int q = point_obs_begin_[i]; q < point_obs_begin_[i + 1]; ++q) {
        const ObservationLinearisation& l = obs_[point_obs_[q]];
        if (!l.active) continue;
        for (int a = 0; a < l.ncols; ++a) x.noalias() -= l.e.row(a).transpose() * x_c.row(l.col[a]);
      }
      x_p[i] = x;
      t.noalias() += gsel.transpose() * x;
    }
  }

  // Points: Q_ii = V^-1 + sum_kl E_k^T Q_yy[k, l] E_l (E_k = W_k V^-1).
  std::vector<int>& local = local_;
  for (int i = 0; i < n_points_; ++i) {
    PointSolution& ps = sol_.points[i];
    ps.covariance.setZero();
    ps.flagged = point_flagged_[i] != 0;
    if (!pts_[i].active) continue;
    int m = 0;
    for (int q = point_obs_begin_[i]; q < point_obs_begin_[i + 1]; ++q) {
      const int k = point_obs_[q];
      if (obs_[k].active && obs_[k].ncols > 0) local[m++] = k;
    }
    Eigen::Matrix3d q = pts_[i].v_inv;
    for (int x = 0; x < m; ++x) {
      const ObservationLinearisation& lk = obs_[local[x]];
      for (int y = 0; y < m; ++y) {
        const ObservationLinearisation& ll = obs_[local[y]];
        BlockMatrix sub(lk.ncols, ll.ncols);
        for (int a = 0; a < lk.ncols; ++a) {
          for (int c = 0; c < ll.ncols; ++c) sub(a, c) = q_yy(lk.col[a], ll.col[c]);
        }
        q.noalias() += lk.e.topRows(lk.ncols).transpose() * sub * ll.e.topRows(ll.ncols);
      }
    }
    if (free_) {
      const Matrix37 h = PointSimilarity(frame_, net_.points[i].xyz) * m7_inv;
      q -= h * x_p[i].transpose() + x_p[i] * h.transpose();
      q.noalias() += h * t * h.transpose();
    }
    for (int a = 0; a < 3; ++a) {
      if (mask_[i] & (1u << a)) continue;
      q.row(a).setZero();
      q.col(a).setZero();
    }
    ps.covariance = s2 * 0.5 * (q + q.transpose());
  }

  if (free_ && n_reduced_ > 0) {
    const Eigen::MatrixXd h_c = reduced_g_ * m7_inv;
    const Eigen::MatrixXd hx = h_c * x_c.transpose();
    q_yy -= hx + hx.transpose();
    q_yy.noalias() += h_c * t * h_c.transpose();
  }
  for (int j = 0; j < n_cameras_; ++j) {
    CameraSolution& cs = sol_.cameras[j];
    cs = CameraSolution{};
    cs.flagged = camera_flagged_[j] != 0;
    if (cs.flagged) continue;
    if (pose_offset_[j] >= 0) {
      const Eigen::Matrix<double, 6, 6> cov =
          s2 * q_yy.block<6, 6>(pose_offset_[j], pose_offset_[j]);
      PoseSigmas(net_.cameras[j].cam_from_world, cov, &cs.sigma_center,
                 &cs.sigma_omega_phi_kappa_rad);
    }
    if (block_of_camera_[j] >= 0) {
      const IntrinsicsBlock& b = blocks_[block_of_camera_[j]];
      for (int q = 0; q < b.n; ++q) {
        cs.sigma_intrinsics[b.index[q]] =
            std::sqrt(std::max(s2 * q_yy(b.offset + q, b.offset + q), 0.0));
      }
    }
  }
  return true;
}

Status BundleSolver::Solve(Clock::time_point start) {
  Summary& summary = sol_.summary;
  summary = Summary{};
  summary.method = Method::kBundle;
  summary.history.reserve(static_cast<size_t>(opt_.max_iterations) *
                          (opt_.drop_outliers ? opt_.max_outlier_rounds + 1 : 1));
  summary.initial_phi = ComputePhi(net_, &sol_.observations);

  const bool has_unknowns = ParameterCount(net_) > 0;
  for (int round = 0;; ++round) {
    Termination termination = Termination::kConverged;
    if (has_unknowns) {
      Status error;
      termination = RunIterations(start, &error);
      if (!error.ok()) return error;
    }
    summary.termination = termination;
    summary.converged = termination == Termination::kConverged;
    summary.phi = ComputePhi(net_, &sol_.observations);
    summary.redundancy = Redundancy(net_, sol_.observations);
    summary.sigma0 = summary.redundancy > 0 && std::isfinite(summary.phi)
                         ? std::sqrt(summary.phi / summary.redundancy)
                         : 0.0;
    const int fresh = FlagOutliers(summary.sigma0);
    const bool out_of_time =
        opt_.time_budget_us > 0 && Micros(start, Clock::now()) >= opt_.time_budget_us;
    if (!opt_.drop_outliers || fresh == 0 || round >= opt_.max_outlier_rounds || out_of_time ||
        termination == Termination::kNumericalFailure) {
      break;
    }
    for (ObservationSolution& o : sol_.observations) {
      if (o.outlier) o.used = false;
    }
  }

  // Residuals of the dropped observations at the final values, for the report.
  for (int k = 0; k < n_observations_; ++k) {
    ObservationSolution& s = sol_.observations[k];
    if (s.used || !s.outlier) continue;
    const Observation& o = net_.observations[k];
    const Camera& cam = net_.cameras[o.camera];
    Eigen::Vector2d r;
    if (ObservationResidual(cam.intrinsics, cam.cam_from_world * net_.points[o.point].xyz, o.uv, &r,
                            nullptr, nullptr)) {
      s.residual_px = r;
    }
  }
  summary.outliers = 0;
  for (const ObservationSolution& o : sol_.observations) summary.outliers += o.outlier ? 1 : 0;

  if (opt_.compute_covariance && has_unknowns) {
    if (!ComputeCovariance(summary.sigma0)) {
      // Cannot happen after a successful solve; flag rather than invent.
      for (int j = 0; j < n_cameras_; ++j) {
        if (pose_offset_[j] >= 0 || block_of_camera_[j] >= 0) sol_.cameras[j].flagged = true;
      }
      for (int i = 0; i < n_points_; ++i) {
        if (mask_[i] != 0) sol_.points[i].flagged = true;
      }
    }
  } else {
    Linearise();
    for (int i = 0; i < n_points_; ++i) sol_.points[i].flagged = point_flagged_[i] != 0;
    for (int j = 0; j < n_cameras_; ++j) sol_.cameras[j].flagged = camera_flagged_[j] != 0;
  }
  for (int i = 0; i < n_points_; ++i) sol_.points[i].rays = 0;
  for (int k = 0; k < n_observations_; ++k) {
    if (sol_.observations[k].used && obs_[k].evaluated) {
      ++sol_.points[net_.observations[k].point].rays;
    }
  }
  CountFlags();
  return Status::Ok();
}

void BundleSolver::CountFlags() {
  Summary& summary = sol_.summary;
  summary.points_flagged = 0;
  for (const PointSolution& p : sol_.points) summary.points_flagged += p.flagged ? 1 : 0;
  summary.cameras_flagged = 0;
  for (const CameraSolution& c : sol_.cameras) summary.cameras_flagged += c.flagged ? 1 : 0;
}

}  // namespace

Status ComputeFullCovariance(const Network& network, Solution* solution) {
  if (solution == nullptr) return Error{"full covariance: solution must not be null"};
  // Only min_reciprocal_condition is read: the default, as in Adjust().
  const AdjustmentOptions options;
  BundleSolver solver(network, options, solution);
  return solver.FullCovariance();
}

Status BundleAdjust(Network* network, const AdjustmentOptions& options, Solution* solution) {
  const auto start = Clock::now();
  if (network == nullptr || solution == nullptr) {
    return Error{"bundle adjustment: network and solution must not be null"};
  }
  if (Status s = options.Validate(); !s.ok()) return s;
  // The network is changed only by accepted steps; on an error before the
  // first one, restore what Prepare() touched (group interior sync).
  const std::vector<Camera> cameras_before = network->cameras;
  BundleSolver solver(network, options, solution);
  Status status = solver.Prepare();
  if (status.ok()) status = solver.Solve(start);
  if (!status.ok()) {
    network->cameras = cameras_before;
    return status;
  }
  solution->summary.time_us = Micros(start, Clock::now());
  return Status::Ok();
}

}  // namespace sepadj
