// The separate adjustment (Wang & Clarke, Optical Metrology Centre, City
// University London) and its accelerated variant.
//
// The unknowns of a network split into blocks that the normal equations of
// the bundle adjustment couple only through the observations:
//
//            points (3 each)        cameras (6 + k each)   groups (k)
//          +--------------------+----------------------+----------+
//          | U_1                |                      |          |   dX_1
//          |     U_2            |        W             |    Y     |   dX_2
//          |         ...        |                      |          |   ...
//          +--------------------+----------------------+----------+
//          |                    | V_1                  |          |   dP_1
//   N  =   |       W^T          |     V_2              |    Z     |   ...
//          |                    |         ...          |          |
//          +--------------------+----------------------+----------+
//          |       Y^T          |       Z^T            |   G_g    |   dK_g
//          +--------------------+----------------------+----------+
//
// U_i = sum_j A_ij^T W_ij A_ij (3x3, over the cameras j that see point i,
// A_ij = d r_ij / d X_i), V_j = sum_i B_ij^T W_ij B_ij (6x6 for a pose,
// up to 16x16 with the camera's own interior parameters, B_ij =
// d r_ij / d (dw, dt, k)), G_g the shared interior parameters of an
// intrinsics group. One *sweep* solves the diagonal blocks in turn, each
// with the others held at their latest values (block Gauss-Seidel, with a
// fresh linearisation per block):
//
//   1. intersection  dX_i = -U_i^-1 sum_j A_ij^T W_ij r_ij      every point
//   2. resection     dP_j = -V_j^-1 sum_i B_ij^T W_ij r_ij      every camera
//   3. groups        dK_g = -G_g^-1 sum_{ij in g} C_ij^T W_ij r_ij
//
// (the paper's eq. 4.4-4.11). Its fixed point is the minimum of phi, the
// same as the bundle adjustment's: at the fixed point every block gradient
// vanishes, so the whole gradient does. The cost of a sweep is linear in
// the number of observations and the largest matrix is 16x16.
//
// Datum: control coordinates with sigma 0 and fixed cameras are not
// unknowns; weighted control coordinates add (x - x_c)^2 / sigma^2 to phi
// (and 1/sigma^2 to U_i). A free network needs no constraint: each block is
// regular, and position, orientation and scale stay where the starting
// values put them.
//
// The plain alternation converges linearly and slowly when the datum must
// travel through the network (DESIGN.md). The accelerated method (method
// kAccelerated) adds, per sweep:
//   a. a global similarity correction: one 7-parameter similarity S applied
//      to all adjustable points and cameras together. The image residuals
//      between an adjustable camera and an adjustable point are invariant
//      under S, so its 7x7 normal system involves only the observations that
//      touch the datum (fixed control coordinates, fixed cameras, weighted
//      control misclosures): a Helmert fit onto the control, linearised.
//      With weakly linked camera groups (Prepare: cameras joined where two
//      share >= 20 % of the smaller one's points, union-find, a camera left
//      alone joined to the one it shares most with; 2..16 groups), one
//      similarity S_g per group instead: S_g moves the group's
//      adjustable cameras and the points most of whose rays are the group's,
//      except the link points (seen from two groups or more; at most 64 of
//      them), which get their own correction d_p instead. An observation of
//      camera c (group a) of point p (group b) changes by
//      A_cp (M_p H_b(X_p) s_b - H_a(X_p) s_a) (A_cp = d r / d X_world, M_p
//      the coordinates of p that move, s_-1 = 0 for a fixed camera), or by
//      A_cp (M_p d_p - H_a(X_p) s_a) for a link point, so only the
//      observations between groups, those of the link points and those that
//      touch the datum enter the system (with the weighted-control terms).
//      Each d_p couples only with the groups that see p and is eliminated
//      (its 3x3 block: N - C D^-1 C^T); the 7G x 7G system that is left is
//      solved at once, every group's similarity relative to the datum and
//      to the others, and the link points follow. A free network holds
//      group 0 (the 7 common freedoms). The relative similarity of groups
//      that share a few points is the slow mode of the alternation there
//      (2 x 4 cameras x 100 points, 5 link points: bench/README.md); with
//      the link points moved rigidly with one of their groups, the
//      correction left the other group's rays pulling them, and the
//      BM_Sweeps group rows took 1.5x as many sweeps warm, 1.4x cold
//      (means).
//   b. Anderson acceleration (type II, depth m) of the map
//      x -> similarity(sweep(x)): the next iterate is the combination of the
//      last m+1 mapped states that minimises the linearised fixed-point
//      residual, in the metric of the diagonal of the normal matrix. When
//      phi rises the extrapolation is discarded for the plain mapped state
//      and the history is cleared.
//   c. from a start far from the solution (phi > 100 per scalar
//      observation), without interior unknowns: the first sweep is a
//      resection from the starting points when the Gauss-Newton models at
//      the start predict a larger decrease of phi for it (sum_j g_j^T
//      V_j^-1 g_j over the pose blocks, at the starting points) than for the
//      intersection from the starting cameras (sum_i b_i^T U_i^-1 b_i, from
//      the first pass). Cameras wrong by degrees bend the first
//      intersection: with partial visibility a point seen by 2-3 of them
//      follows their errors, the resection then holds them there, and the
//      alternation needs several sweeps to undo it (8 cameras x 1000
//      points, visibility 0.5, cold: 13-15 sweeps to 1e-6 of the optimum,
//      11-12 with the resection first). Near the solution (the real-time
//      warm start) the intersection goes first as before: there both
//      orders are in the linear regime and starting with the resection
//      measured up to 2 sweeps worse. When the points are the worse start
//      (cameras known, points rough) the models choose the intersection.
// All leave the fixed point unchanged: at the minimum the similarity
// correction is zero and Anderson's residual f = G(x) - x is zero; the
// first block's order only changes the start of the iteration.
//
// Precision: the point covariance is sigma0^2 U_i^-1 and the camera's is
// sigma0^2 V_j^-1: each block's own normal matrix, i.e. the precision with
// every other block known (the paper's eq. 4.12-4.17). It omits the
// correlation between blocks and so underestimates the full covariance,
// most for points seen by few cameras and for weak datums; use the bundle
// adjustment where the full covariance matters.
//
// Implementation (sweep_kernel.h has the details and the reasons). Prepare()
// packs the observations point-major into SIMD groups of points (one point
// per lane, slots of one camera per group so camera parameters are
// broadcast) with weights and per-camera compact parameters; the used flag
// is a lane mask of the packed slots, so outlier removal clears bits and
// never re-allocates. One sweep is then a single pass over the packed
// observations: each point's residuals and 3x3 system at its current
// value, its closed-form solve, and at once its resection terms into the
// 6x6 systems of the pose-only cameras (a camera does not change during the
// intersection, a point is final once solved), followed by one 6x6 solve
// per camera; cameras with interior unknowns and the intrinsics groups take
// a generic path over the same packed state. The residuals that the pass
// computes first are those of the state it starts from, so the pass that
// begins sweep k+1 also yields phi(x_k): the driver runs the pass right
// after sweep k, takes phi from it, and keeps the half-done sweep k+1
// (points written to a second buffer) only if it goes on. So phi costs no
// pass of its own in the plain method. The accelerated method runs the pass
// at the Anderson candidate (its phi decides the safeguard, and it is the
// next sweep's start when accepted); when the safeguard rejects the
// candidate, a second pass from the plain mapped state is run: the one
// extra residual pass the method needs, exactly where the straightforward
// implementation evaluates phi twice. The reported phi, history,
// convergence test and time budget (checked before each iteration, as
// before) keep their meaning; the residuals, point covariances and the
// final phi come from the last pass, at the final state. Results agree
// with the straightforward implementation (kept as the test's reference)
// to rounding.
//
// Real-time use: construct once, Prepare() for a network structure (it
// allocates), then Solve() as often as needed — with the previous frame's
// solution in the network as the warm start. Solve() allocates no heap
// memory (Prepare() again when the structure changes; Prepare() allocates).
// Single-threaded; an adjuster must not be shared between threads.
#pragma once

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/Eigenvalues>
#include <array>
#include <cstdint>
#include <span>
#include <vector>

#include "core/adjust/adjustment.h"
#include "core/adjust/summary.h"
#include "core/adjust/sweep_kernel.h"
#include "core/adjust/symmetric_eigen.h"
#include "core/common/result.h"
#include "core/network/network.h"

namespace sepadj {

class SeparateAdjuster {
 public:
  explicit SeparateAdjuster(const AdjustmentOptions& options = {});

  // Options can change between solves (e.g. the budget); method must be
  // kSeparate or kAccelerated.
  Status SetOptions(const AdjustmentOptions& options);
  const AdjustmentOptions& options() const { return options_; }
  // The time budget of the next solves (options().time_budget_us; 0:
  // none), for a caller that splits one frame's budget over several
  // solves. No allocation; SetOptions sets it again.
  void SetTimeBudget(double us) { options_.time_budget_us = us; }

  // Builds the observation index of `network`'s structure (which cameras see
  // which points, groups, unknowns, the observations' sigma_px) and sizes
  // all workspaces. Values (poses, coordinates, intrinsics, uv, sigma_px,
  // control values) may change freely between Prepare and Solve; the
  // structure may not.
  Status Prepare(const Network& network);

  // Adjusts `network` in place from its current values. The returned
  // solution stays valid until the next call. Outlier re-solves
  // (options.drop_outliers) run inside.
  const Solution& Solve(Network* network);

  // The same with only the observations o whose active[o] is nonzero
  // (active.size() == observations, else as Solve(network)): the others
  // are as if absent from the structure (not used, outside phi and the
  // redundancy). This is how a live network whose structure holds every
  // camera-target pair solves the frame sets in which only some are seen,
  // without a Prepare. A point or camera left without active observations
  // is not counted as an unknown (a point with a weighted-control prior
  // still is: the prior observes it) and is reported flagged, with 0 rays
  // for a point. It is not solved: the plain method leaves its value; the
  // accelerated one carries it along with the whole network's moves (the
  // similarity correction, Anderson's combination).
  const Solution& Solve(Network* network, std::span<const uint8_t> active);

  // Weakly linked camera groups that Prepare found (1: one group, the
  // global similarity correction).
  int camera_link_groups() const { return link_groups_; }

 private:
  struct CameraBlock {
    bool pose_adjusted = false;
    int n_own = 0;  // own (not shared) adjusted interior parameters
    std::array<int, kMaxIntrinsics> own{};
    int group = -1;        // index into groups_, -1: no shared unknowns
    int state_offset = 0;  // Anderson state: pose (6), then own intrinsics
    int size() const { return (pose_adjusted ? 6 : 0) + n_own; }
    // Pose-only block: its 6x6 system is accumulated by the pass.
    bool accumulated() const { return pose_adjusted && n_own == 0; }
  };
  // Cameras with own interior unknowns: while the start is far from the
  // solution they are resected for their pose only (RunIterations).
  bool any_own_intrinsics_ = false;
  bool hold_intrinsics_ = false;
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

  // Values of the network <-> the packed state used during a solve.
  void LoadValues(const Network& network);
  void StoreValues(Network* network) const;
  void RefreshCamera(int camera);
  // The fused pass (sweep_kernel.h) from the current state: returns phi of
  // the current state and stages the next sweep (not its resection systems
  // when `last`: the caller stops after it).
  sweep::PassResult Pass(bool last);
  // Applies a block solution (pose (dw, dt) when adjusted, then own
  // intrinsics) to camera j.
  void UpdateCamera(int j, const double* delta, SweepFigures* figures);
  // The rest of a sweep once the staged intersection is committed.
  void ResectCameras(const Network& network, SweepFigures* figures);
  void AdjustGroups(const Network& network, SweepFigures* figures);
  bool AdjustGroupJointly(const Network& network, const GroupBlock& g, SweepFigures* figures);
  void CameraNormals(const Network& network, int j, bool pose, const int* intrinsics, int count,
                     Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 6 + kMaxIntrinsics,
                                   6 + kMaxIntrinsics>* n,
                     Eigen::Matrix<double, Eigen::Dynamic, 1, 0, 6 + kMaxIntrinsics, 1>* b) const;
  // Residual of observation o at the packed state (generic path).
  bool Residual(const Network& network, int o, Eigen::Vector3d* point_in_cam, Eigen::Vector2d* r,
                Eigen::Matrix<double, 2, 3>* dp, IntrinsicsJacobian* dk) const;
  // The accelerated method's similarity correction; returns false when the
  // datum is free (nothing to correct).
  bool SimilarityCorrection(const Network& network, SweepFigures* figures);
  // The same with one similarity per weakly linked camera group.
  bool GroupSimilarityCorrection(const Network& network, SweepFigures* figures);
  // Finds the weakly linked camera groups of `network` (Prepare).
  void FindLinkGroups(const Network& network);
  // phi of the observations in link_obs_ and of the moving control priors
  // at the current state; observations behind their camera counted apart.
  struct LinkPhi {
    double phi = 0;
    int behind = 0;
  };
  LinkPhi ComputeLinkPhi(const Network& network) const;
  void RunIterations(const Network& network);
  // Accelerated method, at the start of a solve (after its first pass):
  // whether to begin with a resection from the starting points
  // (AdjustmentOptions::resection_first_from_far_start). When true, the
  // accumulators hold the cameras' systems at the starting points; when
  // false, those at the staged points, as the pass left them.
  bool ResectionFirstPays(double phi);
  // The residuals at the final state and the outlier flags (sigma0 set);
  // returns how many observations are flagged.
  int FinalResiduals(const Network& network);
  void ComputeCovariances(const Network& network);

  // Anderson state: packing of the unknowns into one vector.
  void PackState(Eigen::VectorXd* x) const;
  void UnpackState(const Eigen::VectorXd& x);
  void ResetAnderson();
  // Anderson's start in RunIterations: the carried history, else empty.
  void StartAnderson();
  bool AndersonExtrapolate(const Eigen::VectorXd& x, const Eigen::VectorXd& g,
                           Eigen::VectorXd* next);

  AdjustmentOptions options_;
  Solution solution_;

  // Structure (Prepare).
  int n_cameras_ = 0;
  int n_points_ = 0;
  int n_observations_ = 0;
  bool free_network_ = false;
  int parameter_count_ = 0;
  int weighted_control_ = 0;           // weighted control coordinates
  int scalar_observations_ = 0;        // of the solve: 2 per used observation + weighted control
  std::vector<int> control_points_;    // indices of the control points
  std::vector<int> camera_obs_begin_;  // CSR: observations of camera j
  std::vector<int> camera_obs_;
  std::vector<Eigen::Vector2d> weight_;  // 1 / sigma^2 per observation
  // Solve(network, active): active rays per point, observations per camera;
  // per point whether a weighted-control prior observes it.
  std::vector<int> active_rays_, active_camera_obs_;
  std::vector<unsigned char> point_prior_;
  std::vector<CameraBlock> camera_blocks_;
  std::vector<GroupBlock> groups_;
  std::vector<int> group_cameras_;                  // members of each group, CSR by GroupBlock
  std::vector<unsigned char> point_adjusted_mask_;  // bit a: coordinate a adjusted
  std::vector<unsigned char> similarity_mask_;      // coordinates the similarity moves
  // Similarity correction: the observations that are not invariant under a
  // common similarity (point order), and the weighted control points moved.
  std::vector<unsigned char> camera_moves_;  // pose adjusted (similarity correction)
  SymmetricEigen similarity_eig_;            // its near-singular case; sized in Prepare
  // Joint group step (AdjustGroups), per camera: -A^-1 b and A^-1 C of its
  // pose block A, coupling C with the shared block; whether it was
  // eliminated.
  std::vector<Eigen::Matrix<double, Eigen::Dynamic, 1, 0, 6 + kMaxIntrinsics, 1>> group_delta0_;
  std::vector<
      Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 6 + kMaxIntrinsics, kMaxIntrinsics>>
      group_ainv_c_;
  std::vector<unsigned char> group_eliminated_;
  std::vector<int> moving_control_points_;
  // Weakly linked camera groups (GroupSimilarityCorrection), from Prepare.
  int link_groups_ = 1;                 // 1: the global similarity correction
  std::vector<int> camera_link_group_;  // per camera; -1: fixed (does not move)
  std::vector<int> point_link_group_;   // per point: the group of most of its rays
  std::vector<int> point_link_index_;   // per point: its index in the link, or -1
  std::vector<int> link_obs_;           // observations a group similarity changes
  int link_dim_ = 0;                    // unknowns: 7 per group (less group 0 when free)
  // The groups' system (N, b; reduced in place by the link points, then
  // Jacobi-scaled by d; its solution s) and its coupling C to the link
  // points' corrections (their 3x3 blocks D, D^-1, right-hand sides e and
  // corrections).
  Eigen::MatrixXd link_n_, link_c_;
  Eigen::VectorXd link_b_, link_s_, link_d_;
  std::vector<Eigen::Matrix3d> link_point_n_, link_dinv_;
  std::vector<Eigen::Vector3d> link_point_b_, link_point_s_;
  std::vector<uint32_t> link_point_groups_;  // bit g: its C has rows in group column 7 g
  Eigen::LDLT<Eigen::MatrixXd> link_ldlt_;
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> link_eig_;
  std::vector<Eigen::Vector3d> link_centre_;
  std::vector<int> link_count_;
  std::vector<Eigen::Vector3d> link_xyz_backup_;  // the state before the correction
  std::vector<Rigid3> link_pose_backup_;

  // Packed state of a solve.
  sweep::PackedNetwork packed_;
  std::vector<Rigid3> pose_;
  std::vector<Intrinsics> intrinsics_;
  std::vector<sweep::CameraParams> params_;
  sweep::PassResult pass_;  // of the last pass

  // Anderson workspace.
  int state_size_ = 0;
  int history_ = 0;  // number of stored (f, g) pairs
  int history_head_ = 0;
  // The history at the end of the last solve may start the next one
  // (anderson_carry_history); carried_: the next extrapolation joins it.
  bool carry_ready_ = false;
  bool carried_ = false;
  // The observations active in the last solve; a solve whose active set
  // differs in more than 5 % of them starts with an empty history.
  std::vector<uint8_t> last_active_;
  bool active_kept_ = false;
  Eigen::VectorXd x_, g_, next_, metric_;
  Eigen::MatrixXd f_hist_, g_hist_;  // state_size x (depth + 1), ring buffer
  std::vector<Eigen::Matrix3d> reference_rotation_;
};

// Convenience: Prepare + Solve on a copy-free network, for offline use.
Status SeparateAdjust(Network* network, const AdjustmentOptions& options, Solution* solution);

}  // namespace sepadj
