#include "core/geometry/helmert.h"

#include <Eigen/LU>
#include <Eigen/SVD>
#include <cmath>
#include <string>

namespace sepadj {

Result<Similarity3> FitHelmert(std::span<const Eigen::Vector3d> a,
                               std::span<const Eigen::Vector3d> b, std::span<const double> weights,
                               const HelmertOptions& options) {
  if (a.size() != b.size()) {
    return Error{"Helmert fit: " + std::to_string(a.size()) + " source and " +
                 std::to_string(b.size()) + " target points; they must pair up"};
  }
  if (!weights.empty() && weights.size() != a.size()) {
    return Error{"Helmert fit: " + std::to_string(weights.size()) + " weights for " +
                 std::to_string(a.size()) + " points"};
  }
  for (size_t i = 0; i < weights.size(); ++i) {
    if (!(weights[i] >= 0) || !std::isfinite(weights[i])) {
      return Error{"Helmert fit: weight " + std::to_string(i) + " is negative or not finite"};
    }
  }
  Similarity3 s;
  if (TryFitHelmert(a, b, weights, options, &s)) return s;
  double sum_w = 0;
  for (size_t i = 0; i < a.size(); ++i) sum_w += weights.empty() ? 1.0 : weights[i];
  if (!(sum_w > 0)) return Error{"Helmert fit: no point has a positive weight"};
  return Error{
      "Helmert fit: the points are collinear or coincide; at least "
      "three non-collinear points are needed"};
}

bool TryFitHelmert(std::span<const Eigen::Vector3d> a, std::span<const Eigen::Vector3d> b,
                   std::span<const double> weights, const HelmertOptions& options,
                   Similarity3* out) noexcept {
  if (a.size() != b.size() || (!weights.empty() && weights.size() != a.size())) return false;
  const auto w = [&](size_t i) { return weights.empty() ? 1.0 : weights[i]; };
  double sum_w = 0;
  Eigen::Vector3d mean_a = Eigen::Vector3d::Zero(), mean_b = Eigen::Vector3d::Zero();
  for (size_t i = 0; i < a.size(); ++i) {
    if (!(w(i) >= 0) || !std::isfinite(w(i))) return false;
    sum_w += w(i);
    mean_a += w(i) * a[i];
    mean_b += w(i) * b[i];
  }
  if (!(sum_w > 0)) return false;
  mean_a /= sum_w;
  mean_b /= sum_w;

  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();  // sum w (b - mb)(a - ma)^T
  double var_a = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    const Eigen::Vector3d da = a[i] - mean_a, db = b[i] - mean_b;
    cov.noalias() += w(i) * db * da.transpose();
    var_a += w(i) * da.squaredNorm();
  }
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(cov, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Vector3d sv = svd.singularValues();
  // Rank 2 suffices for a unique rotation (the third axis follows); rank 1
  // means the points are collinear, and the rotation about that line is free.
  if (!(sv[1] > 1e-12 * sv[0]) || !(sv[0] > 0)) return false;
  Eigen::Matrix3d d = Eigen::Matrix3d::Identity();
  if ((svd.matrixU() * svd.matrixV().transpose()).determinant() < 0) d(2, 2) = -1;
  out->rotation = svd.matrixU() * d * svd.matrixV().transpose();
  out->scale = options.estimate_scale ? (sv.asDiagonal() * d).trace() / var_a : 1.0;
  out->translation = mean_b - out->scale * out->rotation * mean_a;
  return true;
}

}  // namespace sepadj
