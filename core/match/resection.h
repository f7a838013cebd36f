// Robust resection of a camera whose pose is lost (bumped, moved): its
// pose from the control targets and one frame's detections, without
// knowing which detection is which.
//
//   1. The control is projected with the old pose. A bump of a fraction of
//      a degree shifts the whole image by tens of pixels (beyond a tracking
//      gate) and turns it a little: every control projection x every
//      detection votes for its 2D offset (bins of bin_px within
//      +-max_offset_px); the peak is the image shift.
//   2. Each control projection, shifted, takes its nearest detection
//      within offset_gate_px when that one is unique (rotation about the
//      axis makes the shift vary over the image; the gate covers it).
//   3. cv::solvePnPRansac on those pairs (normalised, undistorted
//      coordinates: both camera models), then cv::solvePnPRefineLM on the
//      inliers.
//   4. Re-match with the normal gate from the new pose (unique nearest
//      within gate_px), refine again on them; the result carries the
//      number of control matched and their RMS residual in pixels, which
//      the caller judges.
//
// Allocates (OpenCV): run it off the real-time path.
#pragma once

#include <Eigen/Core>
#include <span>

#include "core/camera/camera_model.h"
#include "core/geometry/rigid.h"

namespace sepadj {

struct ResectionOptions {
  double max_offset_px = 200;
  double bin_px = 4;
  double offset_gate_px = 15;
  double ransac_px = 2;
  double gate_px = 2;
  int min_points = 6;
};

struct ResectionResult {
  bool ok = false;
  Rigid3 cam_from_world;
  Eigen::Vector2d offset_px = Eigen::Vector2d::Zero();  // the voted image shift
  int candidates = 0;                                   // pairs from the offset
  int inliers = 0;                                      // RANSAC inliers
  int matched = 0;    // control matched with the normal gate at the end
  double rms_px = 0;  // of those
};

ResectionResult RobustResection(const Intrinsics& k, int width, int height, const Rigid3& start,
                                std::span<const Eigen::Vector3d> control,
                                std::span<const Eigen::Vector2d> detections,
                                const ResectionOptions& options);

}  // namespace sepadj
