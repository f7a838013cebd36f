#include "core/match/multiview_matcher.h"

#include <Eigen/Cholesky>
#include <Eigen/Geometry>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <string>

namespace sepadj {

std::optional<Eigen::Vector2d> Undistort(const Intrinsics& k, const Eigen::Vector2d& uv) {
  Eigen::Vector2d x = Eigen::Vector2d::Zero();
  if (k.model == CameraModel::kOpenCv) {
    x = Eigen::Vector2d((uv.x() - k[opencv_index::kCx]) / k[opencv_index::kFx],
                        (uv.y() - k[opencv_index::kCy]) / k[opencv_index::kFy]);
  }
  for (int it = 0; it < 30; ++it) {
    Eigen::Vector2d r;
    Eigen::Matrix<double, 2, 3> dp;
    if (!ObservationResidual(k, Eigen::Vector3d(x.x(), x.y(), 1.0), uv, &r, &dp, nullptr)) {
      return std::nullopt;
    }
    if (!r.allFinite()) return std::nullopt;
    if (r.norm() < 1e-9) return x;
    const Eigen::Matrix2d j = dp.leftCols<2>();
    if (!(std::abs(j.determinant()) > 0)) return std::nullopt;
    x -= j.inverse() * r;  // r(x + dx) ~ r + J dx = 0
  }
  return std::nullopt;
}

double FocalPx(const Intrinsics& k) {
  return k.model == CameraModel::kOpenCv ? k[opencv_index::kFx]
                                         : k[photogrammetric_index::kC] / k.pixel_size_mm[0];
}

Status MultiViewOptions::Validate() const {
  if (!(epipolar_gate_px > 0)) return Error{"multi-view options: epipolar_gate_px must be > 0"};
  if (!(reprojection_gate_px > 0)) {
    return Error{"multi-view options: reprojection_gate_px must be > 0"};
  }
  if (min_views < 2) return Error{"multi-view options: min_views must be >= 2"};
  if (!(min_depth >= 0)) return Error{"multi-view options: min_depth must be >= 0"};
  return Status::Ok();
}

Result<MultiViewMatcher> MultiViewMatcher::Create(const MultiViewOptions& options, int cameras,
                                                  int max_detections, int max_hypotheses,
                                                  int max_targets) {
  if (Status s = options.Validate(); !s.ok()) return Error{s.message()};
  if (cameras < 0 || max_detections < 0 || max_hypotheses < 0 || max_targets < 0) {
    return Error{"multi-view match: capacities must be >= 0"};
  }
  return MultiViewMatcher(options, cameras, max_detections, max_hypotheses, max_targets);
}

MultiViewMatcher::MultiViewMatcher(const MultiViewOptions& options, int cameras, int max_detections,
                                   int max_hypotheses, int max_targets)
    : options_(options),
      cameras_(cameras),
      max_detections_(max_detections),
      max_hypotheses_(max_hypotheses),
      max_targets_(max_targets) {
  const size_t cd = static_cast<size_t>(cameras) * max_detections;
  normalised_.resize(cd);
  normalised_ok_.resize(cd);
  best_views_.resize(cd);
  best_count_.resize(cd);
  last_hyp_.resize(cd);
  focal_.resize(cameras);
  by_u_.resize(cd);
  by_u_value_.resize(cd);
  by_u_count_.resize(cameras);
  hyp_det_.resize(static_cast<size_t>(max_hypotheses) * cameras);
  hyp_xyz_.resize(max_hypotheses);
  hyp_views_.resize(max_hypotheses);
  order_.resize(max_hypotheses);
  scratch_det_.resize(cameras);
  accepted_.resize(max_targets);
}

int MultiViewMatcher::Verify(std::span<const MultiViewCamera> cameras, const Eigen::Vector3d& xyz,
                             int* det) const {
  const double gate = options_.reprojection_gate_px;
  int views = 0;
  for (int j = 0; j < static_cast<int>(cameras.size()); ++j) {
    det[j] = -1;
    const MultiViewCamera& c = cameras[j];
    if (!c.usable) continue;
    const Eigen::Vector3d pc = c.cam_from_world * xyz;
    if (!(pc.z() > options_.min_depth)) continue;
    const std::optional<Eigen::Vector2d> uv = Project(*c.intrinsics, pc);
    if (!uv) continue;
    // The detections whose u is within the gate (widened by a hair, so that
    // no detection the exact test below accepts is left out by rounding),
    // then the exact test: the same views as a test of every detection.
    const double* first = by_u_value_.data() + static_cast<size_t>(j) * max_detections_;
    const double* last = first + by_u_count_[j];
    const double reach = gate * (1 + 1e-9);
    int found = -1, count = 0;
    for (const double* q = std::lower_bound(first, last, uv->x() - reach);
         q != last && *q <= uv->x() + reach; ++q) {
      const int d = by_u_[static_cast<size_t>(j) * max_detections_ + (q - first)];
      if ((c.uv[d] - *uv).squaredNorm() <= gate * gate) {
        found = d;
        ++count;
      }
    }
    if (count == 1) {
      det[j] = found;
      ++views;
    } else if (count > 1) {
      det[j] = -2;
    }
  }
  return views;
}

bool MultiViewMatcher::Refine(std::span<const MultiViewCamera> cameras, const int* det,
                              Eigen::Vector3d* xyz) const {
  Eigen::Vector3d x = *xyz;
  for (int it = 0; it < 3; ++it) {
    Eigen::Matrix3d n = Eigen::Matrix3d::Zero();
    Eigen::Vector3d g = Eigen::Vector3d::Zero();
    for (int j = 0; j < static_cast<int>(cameras.size()); ++j) {
      if (det[j] < 0) continue;
      const MultiViewCamera& c = cameras[j];
      const Eigen::Vector3d pc = c.cam_from_world * x;
      Eigen::Vector2d r;
      Eigen::Matrix<double, 2, 3> dp;
      if (!ObservationResidual(*c.intrinsics, pc, c.uv[det[j]], &r, &dp, nullptr)) return false;
      Eigen::Vector2d w = Eigen::Vector2d::Ones();
      if (!c.sigma_px.empty()) w = c.sigma_px[det[j]].cwiseMax(1e-6).cwiseInverse().cwiseAbs2();
      const Eigen::Matrix<double, 2, 3> jac = dp * c.cam_from_world.rotation;
      n += jac.transpose() * w.asDiagonal() * jac;
      g += jac.transpose() * w.asDiagonal() * r;
    }
    const Eigen::LDLT<Eigen::Matrix3d> ldlt(n);
    if (ldlt.info() != Eigen::Success) return false;
    const Eigen::Vector3d delta = -ldlt.solve(g);
    if (!delta.allFinite()) return false;
    x += delta;
  }
  *xyz = x;
  return true;
}

namespace {

Eigen::Matrix3d Skew(const Eigen::Vector3d& t) {
  Eigen::Matrix3d s;
  s << 0, -t.z(), t.y(), t.z(), 0, -t.x(), -t.y(), t.x(), 0;
  return s;
}

}  // namespace

Status MultiViewMatcher::Match(std::span<const MultiViewCamera> cameras) {
  const int nc = static_cast<int>(cameras.size());
  if (nc > cameras_) {
    return Error{"multi-view match: " + std::to_string(nc) + " cameras; sized for " +
                 std::to_string(cameras_)};
  }
  for (const MultiViewCamera& c : cameras) {
    if (static_cast<int>(c.uv.size()) > max_detections_ ||
        (!c.sigma_px.empty() && c.sigma_px.size() != c.uv.size()) ||
        (c.usable && c.intrinsics == nullptr)) {
      return Error{"multi-view match: " + std::to_string(c.uv.size()) +
                   " detections in a camera (or sigma / intrinsics missing); sized for " +
                   std::to_string(max_detections_)};
    }
  }
  summary_ = MultiViewSummary{};
  accepted_count_ = 0;
  const int md = max_detections_;
  for (int j = 0; j < nc; ++j) {
    const MultiViewCamera& c = cameras[j];
    if (!c.usable) continue;
    focal_[j] = FocalPx(*c.intrinsics);
    for (int d = 0; d < static_cast<int>(c.uv.size()); ++d) {
      const std::optional<Eigen::Vector2d> x = Undistort(*c.intrinsics, c.uv[d]);
      normalised_ok_[j * md + d] = x ? 1 : 0;
      if (x) normalised_[j * md + d] = *x;
      last_hyp_[j * md + d] = -1;
    }
    // The verification's index: finite detections by u (a non-finite one
    // is within no gate).
    int* index = by_u_.data() + static_cast<size_t>(j) * md;
    int n = 0;
    for (int d = 0; d < static_cast<int>(c.uv.size()); ++d) {
      if (c.uv[d].allFinite()) index[n++] = d;
    }
    std::sort(index, index + n, [&c](int x, int y) { return c.uv[x].x() < c.uv[y].x(); });
    for (int k = 0; k < n; ++k) by_u_value_[static_cast<size_t>(j) * md + k] = c.uv[index[k]].x();
    by_u_count_[j] = n;
  }

  // Hypotheses from every camera pair.
  int nh = 0;
  const double epi_gate = options_.epipolar_gate_px;
  for (int a = 0; a < nc && !summary_.overflow; ++a) {
    const MultiViewCamera& ca = cameras[a];
    if (!ca.usable) continue;
    const Eigen::Vector3d center_a = ca.cam_from_world.Center();
    for (int b = a + 1; b < nc && !summary_.overflow; ++b) {
      const MultiViewCamera& cb = cameras[b];
      if (!cb.usable) continue;
      const Eigen::Matrix3d r_ba =
          cb.cam_from_world.rotation * ca.cam_from_world.rotation.transpose();
      const Eigen::Vector3d t_ba =
          cb.cam_from_world.translation - r_ba * ca.cam_from_world.translation;
      const Eigen::Matrix3d e = Skew(t_ba) * r_ba;  // x_b^T E x_a = 0
      const Eigen::Vector3d center_b = cb.cam_from_world.Center();
      const Eigen::Vector3d w0 = center_a - center_b;
      for (int da = 0; da < static_cast<int>(ca.uv.size()) && !summary_.overflow; ++da) {
        if (!normalised_ok_[a * md + da]) continue;
        const Eigen::Vector3d xa = normalised_[a * md + da].homogeneous();
        const Eigen::Vector3d line = e * xa;
        const double ln = std::hypot(line.x(), line.y());
        if (!(ln > 0)) continue;
        // |line . xb| / ln * f_b > gate, with no division per partner.
        const double epi_limit = epi_gate * ln / focal_[b];
        const Eigen::Vector3d va = ca.cam_from_world.rotation.transpose() * xa;
        for (int db = 0; db < static_cast<int>(cb.uv.size()); ++db) {
          if (!normalised_ok_[b * md + db]) continue;
          const Eigen::Vector3d xb = normalised_[b * md + db].homogeneous();
          if (!(std::abs(line.dot(xb)) <= epi_limit)) continue;
          // Found already from another seed pair?
          const int last = last_hyp_[a * md + da];
          if (last >= 0 && hyp_det_[last * nc + b] == db) continue;
          // Midpoint of the two rays; both depths (z, as xa.z = xb.z = 1)
          // must be positive.
          const Eigen::Vector3d vb = cb.cam_from_world.rotation.transpose() * xb;
          const double aa = va.dot(va), ab = va.dot(vb), bb = vb.dot(vb);
          const double d = va.dot(w0), f = vb.dot(w0);
          const double den = aa * bb - ab * ab;
          if (!(den > 1e-12 * aa * bb)) continue;  // parallel rays
          const double s = (ab * f - bb * d) / den, u = (aa * f - ab * d) / den;
          if (!(s > options_.min_depth) || !(u > options_.min_depth)) continue;
          Eigen::Vector3d x = 0.5 * (center_a + s * va + center_b + u * vb);
          if (nh == max_hypotheses_) {
            summary_.overflow = true;
            break;
          }
          int* det = &hyp_det_[static_cast<size_t>(nh) * nc];
          for (int j = 0; j < nc; ++j) det[j] = -1;
          det[a] = da;
          det[b] = db;
          if (!Refine(cameras, det, &x)) continue;
          Verify(cameras, x, det);
          if (det[a] != da || det[b] != db) continue;
          if (!Refine(cameras, det, &x)) continue;
          const int views = Verify(cameras, x, det);
          if (det[a] != da || det[b] != db || views < 2) continue;
          int used = 0;
          for (int j = 0; j < nc; ++j) {
            if (det[j] == -2) det[j] = -1;
            if (det[j] >= 0) {
              last_hyp_[j * md + det[j]] = nh;
              ++used;
            }
          }
          hyp_xyz_[nh] = x;
          hyp_views_[nh] = used;
          ++nh;
        }
      }
    }
  }
  if (summary_.overflow) return Status::Ok();

  // Acceptance: distinct view sets; each must have strictly the most views
  // at every one of its detections.
  for (int h = 0; h < nh; ++h) order_[h] = h;
  const int* dets = hyp_det_.data();
  std::sort(order_.begin(), order_.begin() + nh, [dets, nc](int x, int y) {
    return std::lexicographical_compare(dets + x * nc, dets + (x + 1) * nc, dets + y * nc,
                                        dets + (y + 1) * nc);
  });
  int distinct = 0;
  for (int k = 0; k < nh; ++k) {
    const int h = order_[k];
    if (k > 0 && std::equal(dets + h * nc, dets + (h + 1) * nc, dets + order_[distinct - 1] * nc)) {
      continue;
    }
    order_[distinct++] = h;
  }
  summary_.hypotheses = distinct;
  for (int j = 0; j < nc; ++j) {
    for (int d = 0; d < static_cast<int>(cameras[j].uv.size()); ++d) {
      best_views_[j * md + d] = 0;
      best_count_[j * md + d] = 0;
    }
  }
  for (int k = 0; k < distinct; ++k) {
    const int h = order_[k];
    for (int j = 0; j < nc; ++j) {
      const int d = dets[h * nc + j];
      if (d < 0) continue;
      int& best = best_views_[j * md + d];
      if (hyp_views_[h] > best) {
        best = hyp_views_[h];
        best_count_[j * md + d] = 1;
      } else if (hyp_views_[h] == best) {
        ++best_count_[j * md + d];
      }
    }
  }
  for (int k = 0; k < distinct; ++k) {
    const int h = order_[k];
    bool ok = hyp_views_[h] >= options_.min_views;
    for (int j = 0; ok && j < nc; ++j) {
      const int d = dets[h * nc + j];
      ok = d < 0 || (best_views_[j * md + d] == hyp_views_[h] && best_count_[j * md + d] == 1);
    }
    if (!ok || accepted_count_ == max_targets_) {
      ++summary_.rejected;
      continue;
    }
    accepted_[accepted_count_++] = h;
  }
  summary_.accepted = accepted_count_;
  return Status::Ok();
}

}  // namespace sepadj
