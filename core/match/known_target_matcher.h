// Correspondence of known targets: gives each image observation of one
// camera the id of the known 3D target (control point, or target tracked
// from the previous frame) it belongs to, or none.
//
// Each target is projected with the camera's current pose and intrinsics
// (Project(), core/camera/camera_model.h); detections within gate_px of a
// projection are its candidates. gate_px must cover the prediction's
// uncertainty (pose, intrinsics, motion: ~3 sigma). A target is matched to
// its candidate when the match is unambiguous:
//   - it has one candidate only (two blobs the target could be),
//   - no other target's projection lies within gate_px of that detection
//     (two targets the blob could be), and
//   - no other target chose the same detection.
// A nearest-neighbour ratio is not enough: a pose error shifts all
// projections alike, and two targets closer than it are then swapped with
// a clear "nearest". Ambiguous targets are left out (counted), never
// guessed; so no detection serves two targets. Detections are found per target by a sweep over the
// detections sorted by u (O((targets + detections) log detections)).
//
// New targets are multiview_matcher.h's, the persistence of ids and the
// re-orientation of a bumped camera the pipeline's
// (core/pipeline/measurement_pipeline.h).
//
// Real-time path: Match() allocates nothing once the matcher is sized for
// max_targets and max_detections; one matcher per thread.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <span>
#include <vector>

#include "core/camera/camera_model.h"
#include "core/common/result.h"
#include "core/geometry/rigid.h"

namespace sepadj {

struct KnownTarget {
  int64_t id = 0;
  Eigen::Vector3d point_in_world = Eigen::Vector3d::Zero();
};

struct MatchOptions {
  double gate_px = 3.0;  // > 0: largest distance of a detection from a projection
  Status Validate() const;
};

struct TargetMatch {
  int target = 0;     // index into the targets given to Match()
  int detection = 0;  // index into the detections' uv
  double distance_px = 0;
};

struct MatchSummary {
  int projected = 0;  // targets in front of the camera and inside the image
  int matched = 0;
  int ambiguous = 0;  // targets left out because of an ambiguity
  int unmatched = 0;  // projected targets without a candidate
  int unused_detections = 0;
};

class KnownTargetMatcher {
 public:
  static Result<KnownTargetMatcher> Create(const MatchOptions& options, int max_targets,
                                           int max_detections);

  // Matches for one camera (image width x height). Error when more targets
  // or detections are given than the matcher was sized for.
  Status Match(const Intrinsics& intrinsics, const Rigid3& cam_from_world, int width, int height,
               std::span<const KnownTarget> targets, std::span<const Eigen::Vector2d> detections);

  std::span<const TargetMatch> matches() const {
    return {matches_.data(), static_cast<size_t>(match_count_)};
  }
  const MatchSummary& summary() const { return summary_; }
  // Per detection of the last Match: whether some target's projection lies
  // within gate_px of it (such a detection may be a known target left out
  // as ambiguous; a new-target search must not take it).
  bool near_projection(int detection) const { return near_[detection] != 0; }

 private:
  KnownTargetMatcher(const MatchOptions& options, int max_targets, int max_detections);

  MatchOptions options_;
  int max_targets_ = 0, max_detections_ = 0;
  std::vector<Eigen::Vector2d> projected_;
  std::vector<char> in_image_;
  std::vector<int> order_;  // detections sorted by u
  std::vector<int> best_;   // per target: nearest detection or -1
  std::vector<double> best_distance_;
  std::vector<int> claims_;          // per detection: targets choosing it
  std::vector<unsigned char> near_;  // per detection: a projection within the gate
  std::vector<int> targets_by_u_;    // projected targets sorted by u
  std::vector<TargetMatch> matches_;
  int match_count_ = 0;
  MatchSummary summary_;
};

}  // namespace sepadj
