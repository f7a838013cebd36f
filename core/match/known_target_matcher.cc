#include "core/match/known_target_matcher.h"

#include <algorithm>
#include <cmath>
#include <optional>
#include <string>

namespace sepadj {

Status MatchOptions::Validate() const {
  if (!(gate_px > 0)) return Error{"match options: gate_px must be > 0"};
  return Status::Ok();
}

Result<KnownTargetMatcher> KnownTargetMatcher::Create(const MatchOptions& options, int max_targets,
                                                      int max_detections) {
  if (Status s = options.Validate(); !s.ok()) return Error{s.message()};
  if (max_targets < 0 || max_detections < 0) {
    return Error{"match: capacities must be >= 0"};
  }
  return KnownTargetMatcher(options, max_targets, max_detections);
}

KnownTargetMatcher::KnownTargetMatcher(const MatchOptions& options, int max_targets,
                                       int max_detections)
    : options_(options), max_targets_(max_targets), max_detections_(max_detections) {
  projected_.resize(max_targets);
  in_image_.resize(max_targets);
  best_.resize(max_targets);
  best_distance_.resize(max_targets);
  targets_by_u_.resize(max_targets);
  order_.resize(max_detections);
  claims_.resize(max_detections);
  near_.resize(max_detections);
  matches_.resize(max_targets);
}

namespace {

// First position in `sorted` (indices into points, ascending u) whose u is
// >= u.
int LowerBound(std::span<const int> sorted, std::span<const Eigen::Vector2d> points, double u) {
  return static_cast<int>(
      std::lower_bound(sorted.begin(), sorted.end(), u,
                       [&points](int i, double value) { return points[i].x() < value; }) -
      sorted.begin());
}

}  // namespace

Status KnownTargetMatcher::Match(const Intrinsics& intrinsics, const Rigid3& cam_from_world,
                                 int width, int height, std::span<const KnownTarget> targets,
                                 std::span<const Eigen::Vector2d> detections) {
  if (static_cast<int>(targets.size()) > max_targets_ ||
      static_cast<int>(detections.size()) > max_detections_) {
    return Error{"match: " + std::to_string(targets.size()) + " targets and " +
                 std::to_string(detections.size()) + " detections; the matcher was sized for " +
                 std::to_string(max_targets_) + " and " + std::to_string(max_detections_)};
  }
  summary_ = MatchSummary{};
  match_count_ = 0;
  const int nt = static_cast<int>(targets.size()), nd = static_cast<int>(detections.size());
  const double gate = options_.gate_px;
  int projected = 0;
  for (int t = 0; t < nt; ++t) {
    const std::optional<Eigen::Vector2d> uv =
        Project(intrinsics, cam_from_world * targets[t].point_in_world);
    in_image_[t] = uv && uv->x() > -0.5 - gate && uv->y() > -0.5 - gate &&
                   uv->x() < width - 0.5 + gate && uv->y() < height - 0.5 + gate;
    if (in_image_[t]) {
      projected_[t] = *uv;
      targets_by_u_[projected++] = t;
    }
  }
  summary_.projected = projected;
  const std::span<const Eigen::Vector2d> points(projected_.data(), static_cast<size_t>(nt));
  const std::span<int> targets_sorted(targets_by_u_.data(), static_cast<size_t>(projected));
  std::sort(targets_sorted.begin(), targets_sorted.end(),
            [&points](int a, int b) { return points[a].x() < points[b].x(); });
  for (int d = 0; d < nd; ++d) {
    order_[d] = d;
    claims_[d] = 0;
  }
  const std::span<int> detections_sorted(order_.data(), static_cast<size_t>(nd));
  std::sort(detections_sorted.begin(), detections_sorted.end(),
            [&detections](int a, int b) { return detections[a].x() < detections[b].x(); });
  for (int d = 0; d < nd; ++d) {
    near_[d] = 0;
    for (int i = LowerBound(targets_sorted, points, detections[d].x() - gate);
         i < projected && projected_[targets_sorted[i]].x() <= detections[d].x() + gate; ++i) {
      if ((projected_[targets_sorted[i]] - detections[d]).norm() < gate) {
        near_[d] = 1;
        break;
      }
    }
  }
  // Nearest and second-nearest candidate of each target.
  for (int k = 0; k < projected; ++k) {
    const int t = targets_sorted[k];
    const Eigen::Vector2d& p = projected_[t];
    double d1 = 1e300, d2 = 1e300;
    int best = -1;
    for (int i = LowerBound(detections_sorted, detections, p.x() - gate);
         i < nd && detections[detections_sorted[i]].x() <= p.x() + gate; ++i) {
      const int d = detections_sorted[i];
      const double dist = (detections[d] - p).norm();
      if (dist < d1) {
        d2 = d1;
        d1 = dist;
        best = d;
      } else if (dist < d2) {
        d2 = dist;
      }
    }
    if (d1 > gate) best = -1;
    best_[t] = -1;
    if (best < 0) {
      ++summary_.unmatched;
      continue;
    }
    if (d2 <= gate) {  // two blobs the target could be
      ++summary_.ambiguous;
      continue;
    }
    best_[t] = best;
    best_distance_[t] = d1;
    ++claims_[best];
  }
  for (int k = 0; k < projected; ++k) {
    const int t = targets_sorted[k];
    const int d = best_[t];
    if (d < 0) continue;
    bool ambiguous = claims_[d] > 1;
    // Another target the blob could be: its projection within the gate.
    const double reach = gate;
    for (int i = LowerBound(targets_sorted, points, detections[d].x() - reach);
         !ambiguous && i < projected &&
         projected_[targets_sorted[i]].x() <= detections[d].x() + reach;
         ++i) {
      const int other = targets_sorted[i];
      ambiguous = other != t && (projected_[other] - detections[d]).norm() < reach;
    }
    if (ambiguous) {
      ++summary_.ambiguous;
      continue;
    }
    matches_[match_count_++] = TargetMatch{t, d, best_distance_[t]};
  }
  summary_.matched = match_count_;
  summary_.unused_detections = nd - match_count_;
  return Status::Ok();
}

}  // namespace sepadj
