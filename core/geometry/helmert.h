// Weighted least-squares similarity (Helmert, 7 parameters) between two
// point sets: finds S = b_from_a minimising
//
//   sum_i w_i * || b_i - (s * R * a_i + t) ||^2
//
// in closed form (Umeyama 1991, "Least-squares estimation of transformation
// parameters between two point patterns", with weights). Needs at least
// three non-collinear points with positive weight; returns an Error that
// says so otherwise (a message: not for the real-time path, which has
// TryFitHelmert).
#pragma once

#include <Eigen/Core>
#include <span>

#include "core/common/result.h"
#include "core/geometry/rigid.h"

namespace sepadj {

struct HelmertOptions {
  bool estimate_scale = true;  // false: rigid fit (scale held at 1)
};

// `weights` may be empty (all 1).
Result<Similarity3> FitHelmert(std::span<const Eigen::Vector3d> a,
                               std::span<const Eigen::Vector3d> b,
                               std::span<const double> weights = {},
                               const HelmertOptions& options = {});

// The same fit for the real-time path: false (and *out untouched) where
// FitHelmert gives an Error; allocates nothing.
bool TryFitHelmert(std::span<const Eigen::Vector3d> a, std::span<const Eigen::Vector3d> b,
                   std::span<const double> weights, const HelmertOptions& options,
                   Similarity3* out) noexcept;

}  // namespace sepadj
