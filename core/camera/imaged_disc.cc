#include "core/camera/imaged_disc.h"

#include <Eigen/Geometry>
#include <array>
#include <cmath>
#include <numbers>

namespace sepadj {
namespace {

constexpr int kMaxStackPoints = 4096;

// Two unit vectors that complete the unit normal to a right-handed frame.
void RimAxes(const Eigen::Vector3d& normal, Eigen::Vector3d* e1, Eigen::Vector3d* e2) {
  const Eigen::Vector3d n = normal.normalized();
  const Eigen::Vector3d helper =
      std::abs(n.x()) < 0.9 ? Eigen::Vector3d::UnitX() : Eigen::Vector3d::UnitY();
  *e1 = n.cross(helper).normalized();
  *e2 = n.cross(*e1);
}

}  // namespace

bool ImageDiscRim(const Intrinsics& intrinsics, const Rigid3& cam_from_world,
                  const DiscTarget& disc, std::span<Eigen::Vector2d> rim_px) {
  if (!(disc.diameter > 0) || !(disc.normal_in_world.norm() > 0)) return false;
  Eigen::Vector3d e1, e2;
  RimAxes(disc.normal_in_world, &e1, &e2);
  const double radius = disc.diameter / 2;
  const double step = 2 * std::numbers::pi / static_cast<double>(rim_px.size());
  for (size_t i = 0; i < rim_px.size(); ++i) {
    const double t = step * static_cast<double>(i);
    const Eigen::Vector3d x = disc.center_in_world + radius * (std::cos(t) * e1 + std::sin(t) * e2);
    const std::optional<Eigen::Vector2d> uv = Project(intrinsics, cam_from_world * x);
    if (!uv) return false;
    rim_px[i] = *uv;
  }
  return true;
}

std::optional<RegionMoments> PolygonMoments(std::span<const Eigen::Vector2d> polygon) {
  // Green's theorem on each edge (x_i, y_i) -> (x_j, y_j), cross = x_i y_j - x_j y_i:
  //   2A = sum cross,  6A cx = sum (x_i + x_j) cross,  12 A <x^2> = sum (x_i^2 + x_i x_j + x_j^2)
  //   cross, 24 A <xy> = sum (x_i y_j + 2 x_i y_i + 2 x_j y_j + x_j y_i) cross.
  // Coordinates are taken relative to the first vertex so that the sums do
  // not cancel for a small polygon far from the origin.
  if (polygon.size() < 3) return std::nullopt;
  const Eigen::Vector2d origin = polygon[0];
  double a2 = 0, sx = 0, sy = 0, sxx = 0, syy = 0, sxy = 0;
  const size_t n = polygon.size();
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector2d p = polygon[i] - origin;
    const Eigen::Vector2d q = polygon[(i + 1) % n] - origin;
    const double cross = p.x() * q.y() - q.x() * p.y();
    a2 += cross;
    sx += (p.x() + q.x()) * cross;
    sy += (p.y() + q.y()) * cross;
    sxx += (p.x() * p.x() + p.x() * q.x() + q.x() * q.x()) * cross;
    syy += (p.y() * p.y() + p.y() * q.y() + q.y() * q.y()) * cross;
    sxy += (p.x() * q.y() + 2 * p.x() * p.y() + 2 * q.x() * q.y() + q.x() * p.y()) * cross;
  }
  if (!(std::abs(a2) > 0)) return std::nullopt;
  const double area = a2 / 2;
  RegionMoments m;
  m.area = std::abs(area);
  const Eigen::Vector2d c(sx / (6 * area), sy / (6 * area));
  m.centroid = c + origin;
  m.second_moments(0, 0) = sxx / (12 * area) - c.x() * c.x();
  m.second_moments(1, 1) = syy / (12 * area) - c.y() * c.y();
  m.second_moments(0, 1) = m.second_moments(1, 0) = sxy / (24 * area) - c.x() * c.y();
  return m;
}

std::optional<ImagedDisc> ImageDisc(const Intrinsics& intrinsics, const Rigid3& cam_from_world,
                                    const DiscTarget& disc, int boundary_points) {
  if (boundary_points < 8 || boundary_points > kMaxStackPoints) return std::nullopt;
  std::array<Eigen::Vector2d, kMaxStackPoints> rim;
  const std::span<Eigen::Vector2d> rim_px(rim.data(), static_cast<size_t>(boundary_points));
  const std::optional<Eigen::Vector2d> center =
      Project(intrinsics, cam_from_world * disc.center_in_world);
  if (!center || !ImageDiscRim(intrinsics, cam_from_world, disc, rim_px)) return std::nullopt;
  const std::optional<RegionMoments> m = PolygonMoments(rim_px);
  if (!m) return std::nullopt;
  // The polygon's area falls short of the region's by O(n^-2) (the segments
  // between chords and rim); the centroid and moments converge at the same
  // rate, which at the default is far below anything a test resolves.
  ImagedDisc out;
  out.projected_center_px = *center;
  out.region_centroid_px = m->centroid;
  out.area_px2 = m->area;
  out.second_moments_px2 = m->second_moments;
  return out;
}

}  // namespace sepadj
