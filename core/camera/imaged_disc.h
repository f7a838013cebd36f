// The image of a flat circular target (a retro-reflective disc) through a
// camera model of camera_model.h, and the eccentricity error.
//
// A disc of centre C, unit normal n and diameter d (network unit, world
// frame) is imaged as the region bounded by the projection of its rim
//   X(t) = C + d/2 (cos t e1 + sin t e2),  e1, e2 orthonormal, _|_ n.
// Without distortion that region is exactly an ellipse; its centre is NOT the
// projection of C (perspective moves it towards the far side of the disc by
// the "eccentricity error", growing with the disc's size and obliquity). A
// centroiding method measures the centre of the imaged region, so a test of
// a centroid must compare against the region centroid, and the adjustment
// wants the projection of C: the difference is known from the geometry and
// can be removed once the target's normal is known (EccentricityCorrection).
//
// The region's moments come from the rim sampled at `boundary_points`
// equal steps of t (a polygon; Green's theorem): the error is
// O(boundary_points^-2) and at the default below 1e-5 px for targets up to
// 100 px across. Units: pixels, the spec's convention (centre of the
// top-left pixel at (0, 0)).
//
// Allocation-free; cost ~ boundary_points projections (about 50 ns each),
// so the default costs some 20-50 us: fine for ground truth and for
// per-target corrections off the tightest loop.
#pragma once

#include <Eigen/Core>
#include <optional>
#include <span>

#include "core/camera/camera_model.h"
#include "core/geometry/rigid.h"

namespace sepadj {

struct DiscTarget {
  Eigen::Vector3d center_in_world = Eigen::Vector3d::Zero();
  Eigen::Vector3d normal_in_world = Eigen::Vector3d::UnitZ();  // need not be unit length
  double diameter = 0;                                         // network unit, > 0
};

struct ImagedDisc {
  Eigen::Vector2d projected_center_px = Eigen::Vector2d::Zero();  // Project(C)
  Eigen::Vector2d region_centroid_px = Eigen::Vector2d::Zero();   // centre of the imaged region
  double area_px2 = 0;
  // Central second moments of the region, area-normalised (px^2): for an
  // ellipse of semi-axes a, b the eigenvalues are a^2/4, b^2/4.
  Eigen::Matrix2d second_moments_px2 = Eigen::Matrix2d::Zero();
  // Region centroid minus projected centre: what a perfect centroid measures
  // in excess of the projection of C.
  Eigen::Vector2d EccentricityPx() const { return region_centroid_px - projected_center_px; }
};

// Rim points as imaged (counter-clockwise in t); false when a rim point is
// behind the camera or its projection fails.
bool ImageDiscRim(const Intrinsics& intrinsics, const Rigid3& cam_from_world,
                  const DiscTarget& disc, std::span<Eigen::Vector2d> rim_px);

// The imaged region of `disc`; nothing when the disc is (partly) behind the
// camera, seen edge-on, or a projection fails.
std::optional<ImagedDisc> ImageDisc(const Intrinsics& intrinsics, const Rigid3& cam_from_world,
                                    const DiscTarget& disc, int boundary_points = 512);

// Area, centroid and central second moments of a simple polygon (either
// orientation). Nothing for a degenerate (zero-area) polygon.
struct RegionMoments {
  double area = 0;
  Eigen::Vector2d centroid = Eigen::Vector2d::Zero();
  Eigen::Matrix2d second_moments = Eigen::Matrix2d::Zero();
};
std::optional<RegionMoments> PolygonMoments(std::span<const Eigen::Vector2d> polygon);

}  // namespace sepadj
