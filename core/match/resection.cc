#include "core/match/resection.h"

#include <algorithm>
#include <cmath>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <optional>
#include <vector>

#include "core/match/multiview_matcher.h"

namespace sepadj {
namespace {

// Per control point: the unique detection within `gate` of its projection
// shifted by `offset`, or -1.
std::vector<int> NearestUnique(std::span<const std::optional<Eigen::Vector2d>> projected,
                               std::span<const Eigen::Vector2d> detections,
                               const Eigen::Vector2d& offset, double gate) {
  std::vector<int> match(projected.size(), -1);
  std::vector<int> claims(detections.size(), 0);
  for (size_t i = 0; i < projected.size(); ++i) {
    if (!projected[i]) continue;
    const Eigen::Vector2d p = *projected[i] + offset;
    int best = -1, count = 0;
    for (size_t d = 0; d < detections.size(); ++d) {
      if ((detections[d] - p).squaredNorm() <= gate * gate) {
        best = static_cast<int>(d);
        ++count;
      }
    }
    if (count == 1) {
      match[i] = best;
      ++claims[best];
    }
  }
  for (int& m : match) {
    if (m >= 0 && claims[m] > 1) m = -1;  // two control points the blob could be
  }
  return match;
}

std::vector<std::optional<Eigen::Vector2d>> ProjectAll(const Intrinsics& k, int width, int height,
                                                       const Rigid3& pose,
                                                       std::span<const Eigen::Vector3d> control) {
  std::vector<std::optional<Eigen::Vector2d>> out(control.size());
  for (size_t i = 0; i < control.size(); ++i) {
    const Eigen::Vector3d pc = pose * control[i];
    if (!(pc.z() > 0)) continue;
    const std::optional<Eigen::Vector2d> uv = Project(k, pc);
    if (uv && uv->x() > -0.5 && uv->y() > -0.5 && uv->x() < width - 0.5 && uv->y() < height - 0.5) {
      out[i] = uv;
    }
  }
  return out;
}

Rigid3 FromCv(const cv::Mat& rvec, const cv::Mat& tvec) {
  cv::Mat r;
  cv::Rodrigues(rvec, r);
  Rigid3 pose;
  for (int a = 0; a < 3; ++a) {
    for (int b = 0; b < 3; ++b) pose.rotation(a, b) = r.at<double>(a, b);
    pose.translation[a] = tvec.at<double>(a);
  }
  return pose;
}

void ToCv(const Rigid3& pose, cv::Mat* rvec, cv::Mat* tvec) {
  cv::Mat r(3, 3, CV_64F);
  for (int a = 0; a < 3; ++a) {
    for (int b = 0; b < 3; ++b) r.at<double>(a, b) = pose.rotation(a, b);
  }
  cv::Rodrigues(r, *rvec);
  *tvec =
      (cv::Mat_<double>(3, 1) << pose.translation.x(), pose.translation.y(), pose.translation.z());
}

}  // namespace

ResectionResult RobustResection(const Intrinsics& k, int width, int height, const Rigid3& start,
                                std::span<const Eigen::Vector3d> control,
                                std::span<const Eigen::Vector2d> detections,
                                const ResectionOptions& o) {
  ResectionResult result;
  result.cam_from_world = start;
  const std::vector<std::optional<Eigen::Vector2d>> projected =
      ProjectAll(k, width, height, start, control);
  // 1. The image shift by votes.
  const int half = static_cast<int>(std::ceil(o.max_offset_px / o.bin_px));
  const int side = 2 * half + 1;
  std::vector<int> votes(static_cast<size_t>(side) * side, 0);
  for (const std::optional<Eigen::Vector2d>& p : projected) {
    if (!p) continue;
    for (const Eigen::Vector2d& d : detections) {
      const Eigen::Vector2d off = d - *p;
      const int bu = static_cast<int>(std::lround(off.x() / o.bin_px)) + half;
      const int bv = static_cast<int>(std::lround(off.y() / o.bin_px)) + half;
      if (bu < 0 || bv < 0 || bu >= side || bv >= side) continue;
      ++votes[bv * side + bu];
    }
  }
  int best = -1, best_u = 0, best_v = 0;
  for (int bv = 1; bv + 1 < side; ++bv) {
    for (int bu = 1; bu + 1 < side; ++bu) {
      int sum = 0;
      for (int dv = -1; dv <= 1; ++dv) {
        for (int du = -1; du <= 1; ++du) sum += votes[(bv + dv) * side + bu + du];
      }
      if (sum > best) {
        best = sum;
        best_u = bu;
        best_v = bv;
      }
    }
  }
  if (best <= 0) return result;
  result.offset_px = Eigen::Vector2d(best_u - half, best_v - half) * o.bin_px;

  // 2. Pairs with the shift.
  const std::vector<int> pairs =
      NearestUnique(projected, detections, result.offset_px, o.offset_gate_px);
  std::vector<cv::Point3d> object;
  std::vector<cv::Point2d> image;
  for (size_t i = 0; i < pairs.size(); ++i) {
    if (pairs[i] < 0) continue;
    const std::optional<Eigen::Vector2d> x = Undistort(k, detections[pairs[i]]);
    if (!x) continue;
    object.emplace_back(control[i].x(), control[i].y(), control[i].z());
    image.emplace_back(x->x(), x->y());
  }
  result.candidates = static_cast<int>(object.size());
  if (result.candidates < o.min_points) return result;

  // 3. RANSAC and refinement (normalised coordinates: identity camera).
  const double f = FocalPx(k);
  const cv::Mat identity = cv::Mat::eye(3, 3, CV_64F);
  cv::Mat rvec, tvec;
  ToCv(start, &rvec, &tvec);
  std::vector<int> inliers;
  const bool found = cv::solvePnPRansac(object, image, identity, cv::noArray(), rvec, tvec, true,
                                        500, static_cast<float>(o.ransac_px / f), 0.999, inliers,
                                        cv::SOLVEPNP_ITERATIVE);
  if (!found || static_cast<int>(inliers.size()) < o.min_points) return result;
  result.inliers = static_cast<int>(inliers.size());
  std::vector<cv::Point3d> in_object;
  std::vector<cv::Point2d> in_image;
  for (int i : inliers) {
    in_object.push_back(object[i]);
    in_image.push_back(image[i]);
  }
  cv::solvePnPRefineLM(in_object, in_image, identity, cv::noArray(), rvec, tvec);
  Rigid3 pose = FromCv(rvec, tvec);

  // 4. Re-match with the normal gate; refine on all of them.
  for (int pass = 0; pass < 2; ++pass) {
    const std::vector<std::optional<Eigen::Vector2d>> now =
        ProjectAll(k, width, height, pose, control);
    const std::vector<int> m = NearestUnique(now, detections, Eigen::Vector2d::Zero(), o.gate_px);
    in_object.clear();
    in_image.clear();
    double sum_sq = 0;
    int n = 0;
    for (size_t i = 0; i < m.size(); ++i) {
      if (m[i] < 0) continue;
      const std::optional<Eigen::Vector2d> x = Undistort(k, detections[m[i]]);
      if (!x) continue;
      sum_sq += (detections[m[i]] - *now[i]).squaredNorm();
      ++n;
      in_object.emplace_back(control[i].x(), control[i].y(), control[i].z());
      in_image.emplace_back(x->x(), x->y());
    }
    result.matched = n;
    result.rms_px = n > 0 ? std::sqrt(sum_sq / (2.0 * n)) : 0;
    if (n < o.min_points) return result;
    if (pass == 1) break;
    cv::solvePnPRefineLM(in_object, in_image, identity, cv::noArray(), rvec, tvec);
    pose = FromCv(rvec, tvec);
  }
  result.cam_from_world = pose;
  result.ok = true;
  return result;
}

}  // namespace sepadj
