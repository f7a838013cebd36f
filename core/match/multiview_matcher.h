// Correspondence of new targets: from the detections no known target
// claimed, in every camera with its intrinsics and current pose, finds the
// 3D targets seen in two or more cameras and which detection is which.
//
//   1. Every detection is undistorted to normalised image coordinates
//      (Undistort: Gauss-Newton on the camera model's residual, so both
//      models of core/camera/camera_model.h work).
//   2. For every camera pair (a, b) and every detection of a, the partners
//      in b are the detections within epipolar_gate_px (in b's pixels) of
//      its epipolar line whose two rays meet in front of both cameras.
//      Every such pair is a hypothesis.
//   3. A hypothesis is triangulated (midpoint of the two rays, then
//      Gauss-Newton on the pixel residuals of all its views, weighted by
//      the detections' sigma) and verified in every camera: a camera is a
//      view of it when exactly one detection lies within
//      reprojection_gate_px of its image (two: that camera is left out; in
//      a seed camera that drops the hypothesis). Then triangulated again
//      from all views.
//   4. Acceptance, over all hypotheses at once (identical view sets found
//      from several seed pairs count once): a hypothesis is accepted when,
//      at every one of its detections, it has more views than every other
//      hypothesis using that detection. So a pair with a second plausible
//      partner along the same epipolar line is accepted only when a third
//      view resolves it (the right partner has more views), otherwise both
//      are left out; no detection serves two targets. Never guessed.
//
// Gates: the epipolar distance and the reprojection residual of a correct
// pair are ~ sigma_px (a few 0.01 px) plus the pose uncertainty (a few
// 0.01 px once the network has oriented the cameras); the defaults (1 px)
// leave a wide margin while keeping the chance that a random detection
// falls on a line band small (2 gate x line length / image area).
//
// Complexity per call, C cameras with D candidate detections each and H
// hypotheses: O(C^2 D^2) for the epipolar tests (a product and a
// comparison each), O(C D log D) to index each camera's detections by u,
// O(H C (log D + k)) for the verification (k: the detections within the
// gate's width in u), O(H C log H) for the acceptance. The caller keeps D
// small by giving only the detections the known-target matcher left unused.
//
// Real-time path: Match() allocates nothing once the matcher is sized
// (cameras, max detections per camera, max hypotheses, max targets); when
// the hypotheses overflow, nothing is accepted in that call (accepting
// from an incomplete set could miss a rival) and summary().overflow says so.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <optional>
#include <span>
#include <vector>

#include "core/camera/camera_model.h"
#include "core/common/result.h"
#include "core/geometry/rigid.h"

namespace sepadj {

// Normalised image coordinates (x/z, y/z in the OpenCV camera frame) of the
// pixel `uv`: the inverse of Project() up to 1e-9 px. Nothing when the
// iteration does not converge.
std::optional<Eigen::Vector2d> Undistort(const Intrinsics& k, const Eigen::Vector2d& uv);
// The focal length in pixels (fx; c / pixel size for the photogrammetric
// model): converts normalised distances to pixels.
double FocalPx(const Intrinsics& k);

struct MultiViewOptions {
  double epipolar_gate_px = 1.0;      // > 0
  double reprojection_gate_px = 1.0;  // > 0
  int min_views = 2;                  // >= 2
  double min_depth = 0;               // points in front: z > min_depth in every view
  Status Validate() const;
};

// One camera as the matcher sees it. uv / sigma_px: its candidate
// detections (sigma_px may be empty: 1 px then).
struct MultiViewCamera {
  const Intrinsics* intrinsics = nullptr;
  Rigid3 cam_from_world;
  int width = 0, height = 0;
  bool usable = true;  // false: the camera takes no part (bumped, absent)
  std::span<const Eigen::Vector2d> uv;
  std::span<const Eigen::Vector2d> sigma_px;
};

struct MultiViewSummary {
  int hypotheses = 0;  // distinct view sets after verification
  int accepted = 0;
  int rejected = 0;  // lost to a rival with as many or more views, or too few views
  bool overflow = false;
};

class MultiViewMatcher {
 public:
  MultiViewMatcher() = default;  // sized for nothing; use Create
  static Result<MultiViewMatcher> Create(const MultiViewOptions& options, int cameras,
                                         int max_detections, int max_hypotheses, int max_targets);

  // Error when more cameras or detections are given than the matcher was
  // sized for. At most max_targets targets are accepted (the first in
  // camera / detection order).
  Status Match(std::span<const MultiViewCamera> cameras);

  int targets() const { return accepted_count_; }
  const Eigen::Vector3d& target_xyz(int t) const { return hyp_xyz_[accepted_[t]]; }
  int target_views(int t) const { return hyp_views_[accepted_[t]]; }
  // The detection of target t in camera j, or -1.
  int detection(int t, int j) const { return hyp_det_[accepted_[t] * cameras_ + j]; }
  const MultiViewSummary& summary() const { return summary_; }

 private:
  MultiViewMatcher(const MultiViewOptions& options, int cameras, int max_detections,
                   int max_hypotheses, int max_targets);
  // Triangulates hypothesis h from its views (Gauss-Newton from xyz).
  bool Refine(std::span<const MultiViewCamera> cameras, const int* det, Eigen::Vector3d* xyz) const;
  // Views of a point: per camera the unique detection within the gate, or
  // -1 (-2: more than one). Returns the number of views.
  int Verify(std::span<const MultiViewCamera> cameras, const Eigen::Vector3d& xyz, int* det) const;

  MultiViewOptions options_;
  int cameras_ = 0, max_detections_ = 0, max_hypotheses_ = 0, max_targets_ = 0;
  // Per camera x detection.
  std::vector<Eigen::Vector2d> normalised_;
  std::vector<unsigned char> normalised_ok_;
  std::vector<int> best_views_;  // the most views of a hypothesis using it
  std::vector<int> best_count_;  // distinct hypotheses with that many views
  std::vector<int> last_hyp_;    // the last hypothesis with it as a view, or -1
  std::vector<double> focal_;    // per camera
  // Per camera x detection: its finite detections by increasing u (index,
  // u), for the verification's window; by_u_count_ per camera.
  std::vector<int> by_u_;
  std::vector<double> by_u_value_;
  std::vector<int> by_u_count_;
  // Hypotheses: views (camera-major detection indices), point, view count.
  std::vector<int> hyp_det_;
  std::vector<Eigen::Vector3d> hyp_xyz_;
  std::vector<int> hyp_views_;
  std::vector<int> order_;
  std::vector<int> scratch_det_;
  std::vector<int> accepted_;
  int accepted_count_ = 0;
  MultiViewSummary summary_;
};

}  // namespace sepadj
