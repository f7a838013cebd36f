#include "core/sim/network_sim.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <numbers>
#include <random>

#include "core/geometry/rotation.h"
#include "core/sim/rng.h"

namespace sepadj {
namespace {

constexpr double kDegToRad = std::numbers::pi / 180.0;
constexpr int kMinPointsPerCamera = 8;
constexpr int kMaxRedraws = 1000;
constexpr double kPartDepthFraction = 0.3;

Error Invalid(const std::string& what) { return Error{"simulation options: " + what}; }

std::string Num(double x) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%g", x);
  return buffer;
}

// cam_from_world of a camera at `center` looking at `target`, image y axis
// towards world -Z (down) as far as possible, then rolled about its axis.
Rigid3 LookAt(const Eigen::Vector3d& center, const Eigen::Vector3d& target, double roll_rad) {
  const Eigen::Vector3d z = (target - center).normalized();
  Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
  if (z.cross(up).norm() < 1e-6) up = Eigen::Vector3d::UnitY();  // looking straight down
  const Eigen::Vector3d x = z.cross(up).normalized();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Matrix3d r;
  r.row(0) = x.transpose();
  r.row(1) = y.transpose();
  r.row(2) = z.transpose();
  const double c = std::cos(roll_rad), s = std::sin(roll_rad);
  Eigen::Matrix3d roll;
  roll << c, s, 0, -s, c, 0, 0, 0, 1;
  Rigid3 pose;
  pose.rotation = roll * r;
  pose.translation = -(pose.rotation * center);
  return pose;
}

double CameraAzimuth(const SimOptions& o, int i) {
  return 2.0 * std::numbers::pi * i / o.cameras + std::numbers::pi / 4;
}

// |a - b| on the circle, in 0..pi.
double AngleDistance(double a, double b) {
  return std::abs(std::remainder(a - b, 2.0 * std::numbers::pi));
}

// Weakly linked groups: cameras contiguous in azimuth.
int CameraGroup(const SimOptions& o, int i) { return i * o.camera_groups / o.cameras; }

// Mean azimuth of each group's cameras (increasing with the group: no wrap
// inside a group).
std::vector<double> GroupAzimuths(const SimOptions& o) {
  std::vector<double> sum(o.camera_groups, 0.0);
  std::vector<int> count(o.camera_groups, 0);
  for (int i = 0; i < o.cameras; ++i) {
    sum[CameraGroup(o, i)] += CameraAzimuth(o, i);
    ++count[CameraGroup(o, i)];
  }
  for (int g = 0; g < o.camera_groups; ++g) sum[g] /= count[g];
  return sum;
}

// The group whose region holds a target: the nearest mean azimuth.
int RegionOf(const std::vector<double>& group_azimuth, const Eigen::Vector3d& xyz) {
  if (group_azimuth.size() == 1) return 0;
  const double azimuth = std::atan2(xyz.y(), xyz.x());
  int best = 0;
  for (int g = 1; g < static_cast<int>(group_azimuth.size()); ++g) {
    if (AngleDistance(azimuth, group_azimuth[g]) < AngleDistance(azimuth, group_azimuth[best])) {
      best = g;
    }
  }
  return best;
}

Rigid3 TruePose(const SimOptions& o, int i) {
  const int n = o.cameras;
  const double alternate = (n >= 5) ? ((i % 2 == 0) ? -1.0 : 1.0) : 0.0;
  double elevation_deg = 0, roll_deg = 0;
  switch (o.layout) {
    case SimLayout::kRing:
      elevation_deg = 20;
      break;
    case SimLayout::kConvergent:
      elevation_deg = 45 + 10 * alternate;
      roll_deg = (i % 2 == 0) ? 0 : 90;
      break;
    case SimLayout::kOverhead:
      elevation_deg = 66 + 6 * alternate;
      break;
  }
  const double azimuth = CameraAzimuth(o, i);
  const double e = elevation_deg * kDegToRad;
  const Eigen::Vector3d center =
      o.distance * Eigen::Vector3d(std::cos(e) * std::cos(azimuth), std::cos(e) * std::sin(azimuth),
                                   std::sin(e));
  return LookAt(center, Eigen::Vector3d::Zero(), roll_deg * kDegToRad);
}

// Focal length in pixels that makes the object cover the same part of the
// image as 2400 px does for 1000 mm at 3000 mm in a 2048 px image.
double NominalFocalPx(const SimOptions& o) {
  return 2400.0 * (std::min(o.width, o.height) / 2048.0) * (o.distance / 3000.0) /
         (o.object_size / 1000.0);
}

Intrinsics MakeIntrinsics(const SimOptions& o, Rng* rng) {
  Intrinsics k;
  k.model = o.model;
  const double f = NominalFocalPx(o) * (1.0 + rng->Uniform(-0.01, 0.01));
  auto vary = [rng](double x) { return x * (1.0 + rng->Uniform(-0.2, 0.2)); };
  if (o.model == CameraModel::kOpenCv) {
    using namespace opencv_index;
    k[kFx] = f;
    k[kFy] = f;
    k[kCx] = (o.width - 1) / 2.0 + rng->Uniform(-8.0, 8.0);
    k[kCy] = (o.height - 1) / 2.0 + rng->Uniform(-8.0, 8.0);
    if (o.distortion) {
      k[kK1] = vary(-0.1);
      k[kK2] = vary(0.05);
      k[kK3] = vary(-0.01);
      k[kP1] = rng->Uniform(-2e-4, 2e-4);
      k[kP2] = rng->Uniform(-2e-4, 2e-4);
    }
  } else {
    using namespace photogrammetric_index;
    const double s = 0.0055;
    k.pixel_size_mm = Eigen::Vector2d(s, s);
    k[kC] = f * s;
    // xp, yp are measured from the centre of the top-left pixel.
    k[kXp] = (o.width - 1) / 2.0 * s + rng->Uniform(-0.04, 0.04);
    k[kYp] = (o.height - 1) / 2.0 * s + rng->Uniform(-0.04, 0.04);
    if (o.distortion) {
      k[kK1] = vary(1.5e-4);
      k[kK2] = vary(-3e-7);
      k[kK3] = vary(5e-10);
      k[kP1] = rng->Uniform(-3e-5, 3e-5);
      k[kP2] = rng->Uniform(-3e-5, 3e-5);
      k[kB1] = rng->Uniform(-2e-5, 2e-5);
      k[kB2] = rng->Uniform(-2e-5, 2e-5);
    }
  }
  return k;
}

// The pinhole (undistorted) pixel of a camera-frame point: a guard against
// distortion polynomials that fold points far outside the field of view
// back into the image.
Eigen::Vector2d PinholePx(const Intrinsics& k, const Eigen::Vector3d& p) {
  if (k.model == CameraModel::kOpenCv) {
    using namespace opencv_index;
    return {k[kFx] * p.x() / p.z() + k[kCx], k[kFy] * p.y() / p.z() + k[kCy]};
  }
  using namespace photogrammetric_index;
  return {(k[kC] * p.x() / p.z() + k[kXp]) / k.pixel_size_mm[0],
          (k[kC] * p.y() / p.z() + k[kYp]) / k.pixel_size_mm[1]};
}

// The exact image of a point in a camera, if it is in front and inside.
std::optional<Eigen::Vector2d> Image(const Camera& camera, const Eigen::Vector3d& point) {
  const Eigen::Vector3d p = camera.cam_from_world * point;
  if (!(p.z() > 0)) return std::nullopt;
  const Eigen::Vector2d pinhole = PinholePx(camera.intrinsics, p);
  const double mu = 0.2 * camera.width, mv = 0.2 * camera.height;
  if (pinhole.x() < -mu || pinhole.x() > camera.width - 1 + mu || pinhole.y() < -mv ||
      pinhole.y() > camera.height - 1 + mv) {
    return std::nullopt;
  }
  std::optional<Eigen::Vector2d> uv = Project(camera.intrinsics, p);
  if (!uv || !uv->allFinite()) return std::nullopt;
  if (uv->x() < 0 || uv->x() > camera.width - 1 || uv->y() < 0 || uv->y() > camera.height - 1) {
    return std::nullopt;
  }
  return uv;
}

// Farthest-point sampling: well spread, starting from the point farthest
// from the centroid.
std::vector<int> SpreadPoints(const std::vector<Eigen::Vector3d>& xyz, int count) {
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (const auto& p : xyz) centroid += p;
  centroid /= static_cast<double>(xyz.size());
  std::vector<double> min_distance(xyz.size());
  for (size_t j = 0; j < xyz.size(); ++j) min_distance[j] = (xyz[j] - centroid).norm();
  std::vector<int> chosen;
  while (static_cast<int>(chosen.size()) < count) {
    const int next = static_cast<int>(std::max_element(min_distance.begin(), min_distance.end()) -
                                      min_distance.begin());
    chosen.push_back(next);
    for (size_t j = 0; j < xyz.size(); ++j) {
      min_distance[j] = std::min(min_distance[j], (xyz[j] - xyz[next]).norm());
    }
  }
  return chosen;
}

bool NonCollinear(const std::vector<Eigen::Vector3d>& xyz, const std::vector<int>& indices) {
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (int j : indices) mean += xyz[j];
  mean /= static_cast<double>(indices.size());
  Eigen::Matrix3d scatter = Eigen::Matrix3d::Zero();
  for (int j : indices) scatter += (xyz[j] - mean) * (xyz[j] - mean).transpose();
  const Eigen::Vector3d eigenvalues =
      Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(scatter, Eigen::EigenvaluesOnly)
          .eigenvalues();  // ascending
  return eigenvalues[1] > 1e-4 * eigenvalues[2];
}

bool InFrontOfAll(const Network& network, const std::vector<int>& cameras,
                  const Eigen::Vector3d& point) {
  for (int c : cameras) {
    if (!((network.cameras[c].cam_from_world * point).z() > 0)) return false;
  }
  return true;
}

// sigma * N(0, 1)^3 as its own rounded value: inlined into `x + ...` the
// compiler may fuse the multiply and the add (FMA) or not, depending on
// what else SimulateNetwork holds, and a seed would no longer give the same
// network after an unrelated change (the camera groups did that, here).
[[gnu::noinline]] Eigen::Vector3d StartError(Rng* rng, double sigma) { return rng->Normal3(sigma); }

// Link targets of consecutive groups: the nearest to their bisector that
// two cameras of each group can see. No random numbers drawn. Kept out of
// SimulateNetwork (noinline) so that its code, and so the rounding of its
// expressions, stays as it was for one group.
[[gnu::noinline]] Status ChooseLinkTargets(
    const SimOptions& o, const std::vector<Camera>& cameras,
    const std::vector<Eigen::Vector3d>& xyz, const std::vector<int>& region,
    const std::vector<double>& group_azimuth,
    std::vector<std::vector<std::pair<int, Eigen::Vector2d>>>* visible,
    std::vector<int>* link_pair) {
  for (int g = 0; g + 1 < o.camera_groups; ++g) {
    const double bisector = 0.5 * (group_azimuth[g] + group_azimuth[g + 1]);
    std::vector<std::pair<double, int>> candidates;
    for (int j = 0; j < o.points; ++j) {
      if ((*link_pair)[j] >= 0 || (region[j] != g && region[j] != g + 1)) continue;
      candidates.emplace_back(AngleDistance(std::atan2(xyz[j].y(), xyz[j].x()), bisector), j);
    }
    std::sort(candidates.begin(), candidates.end());
    int found = 0;
    for (const auto& [distance, j] : candidates) {
      if (found == o.group_link_points) break;
      std::vector<std::pair<int, Eigen::Vector2d>> both;
      int in_g = 0, in_next = 0;
      for (int c = 0; c < o.cameras; ++c) {
        const int cg = CameraGroup(o, c);
        if (cg != g && cg != g + 1) continue;
        if (auto uv = Image(cameras[c], xyz[j])) {
          both.emplace_back(c, *uv);
          (cg == g ? in_g : in_next) += 1;
        }
      }
      if (in_g < 2 || in_next < 2) continue;
      (*visible)[j] = std::move(both);
      (*link_pair)[j] = g;
      ++found;
    }
    if (found < o.group_link_points) {
      return Error{"simulation: only " + std::to_string(found) + " targets near camera groups " +
                   std::to_string(g) + " and " + std::to_string(g + 1) +
                   " can be seen by two cameras of each; lower group_link_points"};
    }
  }
  return Status::Ok();
}

// A link target keeps >= 2 rays in each of its two groups.
[[gnu::noinline]] void KeepLinkRays(const SimOptions& o, int pair,
                                    const std::vector<std::pair<int, Eigen::Vector2d>>& visible,
                                    std::vector<char>* kept, Rng* rng) {
  for (const int g : {pair, pair + 1}) {
    int in_group = 0;
    std::vector<int> dropped;
    for (size_t k = 0; k < visible.size(); ++k) {
      if (CameraGroup(o, visible[k].first) != g) continue;
      if ((*kept)[k]) {
        ++in_group;
      } else {
        dropped.push_back(static_cast<int>(k));
      }
    }
    if (in_group >= 2) continue;
    rng->Shuffle(&dropped);
    for (size_t d = 0; in_group < 2; ++d, ++in_group) (*kept)[dropped[d]] = 1;
  }
}

// Control points all in one group's region, none a link target.
[[gnu::noinline]] Status ChooseGroupControl(const SimOptions& o,
                                            const std::vector<Eigen::Vector3d>& xyz,
                                            const std::vector<int>& region,
                                            const std::vector<int>& link_pair,
                                            std::vector<char>* is_control) {
  std::vector<int> index;
  std::vector<Eigen::Vector3d> own;
  for (int j = 0; j < o.points; ++j) {
    if (region[j] != o.control_group || link_pair[j] >= 0) continue;
    index.push_back(j);
    own.push_back(xyz[j]);
  }
  if (static_cast<int>(own.size()) < o.control_points) {
    return Error{"simulation: the region of camera group " + std::to_string(o.control_group) +
                 " holds " + std::to_string(own.size()) + " targets, fewer than " +
                 std::to_string(o.control_points) + " control points"};
  }
  const std::vector<int> control = SpreadPoints(own, o.control_points);
  if (!NonCollinear(own, control)) {
    return Error{"simulation: the control points came out collinear; change the seed"};
  }
  for (int k : control) (*is_control)[index[k]] = 1;
  return Status::Ok();
}

}  // namespace

Status SimOptions::Validate() const {
  auto range = [](const char* name, double value, double lo, double hi) -> Status {
    if (!(value >= lo && value <= hi)) {
      return Invalid(std::string(name) + " must be in " + Num(lo) + ".." + Num(hi) + " (got " +
                     Num(value) + ")");
    }
    return Status::Ok();
  };
  auto positive = [](const char* name, double value) -> Status {
    if (!(value > 0) || !std::isfinite(value)) {
      return Invalid(std::string(name) + " must be positive (got " + Num(value) + ")");
    }
    return Status::Ok();
  };
  for (const Status& s : {range("cameras", cameras, 2, 16), range("points", points, 10, 10000),
                          range("width", width, 64, 20000), range("height", height, 64, 20000),
                          positive("object_size", object_size), positive("distance", distance)}) {
    if (!s.ok()) return s;
  }
  if (!(distance > object_size)) {
    return Invalid("distance must be larger than object_size (got " + Num(distance) +
                   " <= " + Num(object_size) + "): the cameras would stand inside the object");
  }
  if (!(visibility > 0 && visibility <= 1)) {
    return Invalid("visibility must be in (0, 1] (got " + Num(visibility) + ")");
  }
  for (const Status& s :
       {range("image_noise_px", image_noise_px, 0, 100), positive("sigma_px", sigma_px),
        range("start_point_error", start_point_error, 0, object_size),
        range("start_position_error", start_position_error, 0, distance / 10),
        range("start_angle_error_deg", start_angle_error_deg, 0, 10),
        range("gross_error_fraction", gross_error_fraction, 0, 0.5)}) {
    if (!s.ok()) return s;
  }
  if (gross_error_fraction > 0) {
    if (Status s = positive("gross_error_px", gross_error_px); !s.ok()) return s;
  }
  if (datum == SimDatum::kFixedControl || datum == SimDatum::kWeightedControl) {
    if (control_points < 3 || control_points > points) {
      return Invalid("control_points must be in 3..points (" + std::to_string(points) +
                     ") for a control datum (got " + std::to_string(control_points) +
                     "): fewer than 3 leave the datum undefined");
    }
  }
  if (datum == SimDatum::kWeightedControl) {
    if (Status s = positive("control_sigma", control_sigma); !s.ok()) return s;
  }
  if (camera_groups < 1 || camera_groups > cameras / 2) {
    return Invalid("camera_groups must be in 1..cameras / 2 (" + std::to_string(cameras / 2) +
                   ") (got " + std::to_string(camera_groups) +
                   "): each group needs at least 2 cameras");
  }
  if (camera_groups > 1) {
    if (group_link_points < 3) {
      return Invalid("group_link_points must be at least 3 with camera_groups > 1 (got " +
                     std::to_string(group_link_points) +
                     "): fewer targets seen by two groups leave the relative position, "
                     "orientation and scale of the groups free (an under-defined datum)");
    }
    if ((camera_groups - 1) * group_link_points > points / 4) {
      return Invalid("(camera_groups - 1) * group_link_points must be at most points / 4 (" +
                     std::to_string(points / 4) + ") (got " +
                     std::to_string((camera_groups - 1) * group_link_points) +
                     "): the groups would not be weakly linked");
    }
  }
  if (control_group < -1 || control_group >= camera_groups) {
    return Invalid("control_group must be -1 (the whole field) or a group in 0.." +
                   std::to_string(camera_groups - 1) + " (got " + std::to_string(control_group) +
                   ")");
  }
  if (datum == SimDatum::kFixedCameras && (fixed_cameras < 2 || fixed_cameras > cameras)) {
    return Invalid("fixed_cameras must be in 2..cameras (" + std::to_string(cameras) +
                   ") for the fixed-cameras datum (got " + std::to_string(fixed_cameras) +
                   "): one fixed camera leaves the scale free");
  }
  for (size_t i = 0; i < adjust_intrinsics.size(); ++i) {
    const std::string& name = adjust_intrinsics[i];
    if (!IntrinsicIndex(model, name)) {
      std::string valid;
      for (std::string_view n : IntrinsicNames(model)) {
        valid += (valid.empty() ? "" : ", ") + std::string(n);
      }
      return Invalid("adjust_intrinsics: \"" + name + "\" is not an intrinsic of the " +
                     std::string(ModelName(model)) + " model (valid: " + valid + ")");
    }
    for (size_t j = 0; j < i; ++j) {
      if (adjust_intrinsics[j] == name) {
        return Invalid("adjust_intrinsics: \"" + name + "\" is given twice");
      }
    }
  }
  return Status::Ok();
}

Result<SimulatedNetwork> SimulateNetwork(const SimOptions& o) {
  if (Status s = o.Validate(); !s.ok()) return Error{s.message()};
  Rng rng(o.seed);
  SimulatedNetwork out;
  Network& truth = out.truth;

  // Cameras at their true poses.
  std::vector<int> adjust_indices;
  for (const std::string& name : o.adjust_intrinsics) {
    adjust_indices.push_back(*IntrinsicIndex(o.model, name));
  }
  const Intrinsics shared = MakeIntrinsics(o, &rng);
  for (int i = 0; i < o.cameras; ++i) {
    Camera camera;
    camera.id = "cam" + std::to_string(i);
    camera.width = o.width;
    camera.height = o.height;
    camera.intrinsics = o.shared_intrinsics ? shared : MakeIntrinsics(o, &rng);
    camera.cam_from_world = TruePose(o, i);
    camera.fixed = o.datum == SimDatum::kFixedCameras && i < o.fixed_cameras;
    camera.adjust_intrinsics = adjust_indices;
    if (o.shared_intrinsics) camera.intrinsics_group = "g0";
    truth.cameras.push_back(std::move(camera));
  }

  // Targets in the part's volume, each redrawn until two cameras (of its
  // region's group) can see it.
  const double half = o.object_size / 2, half_depth = kPartDepthFraction * half;
  const int n_groups = o.camera_groups;
  const std::vector<double> group_azimuth = GroupAzimuths(o);
  std::vector<Eigen::Vector3d> xyz(o.points);
  std::vector<int> region(o.points, 0);
  // visible[j]: (camera, exact uv) of the cameras that can see point j.
  std::vector<std::vector<std::pair<int, Eigen::Vector2d>>> visible(o.points);
  for (int j = 0; j < o.points; ++j) {
    for (int attempt = 0;; ++attempt) {
      if (attempt == kMaxRedraws) {
        return Error{"simulation: cannot place target " + std::to_string(j + 1) +
                     " where two cameras see it; increase distance or the image size"};
      }
      const double z = rng.Uniform(-half_depth, half_depth);  // (z, y, x: rng.h)
      const double y = rng.Uniform(-half, half);
      const double x = rng.Uniform(-half, half);
      xyz[j] = Eigen::Vector3d(x, y, z);
      region[j] = RegionOf(group_azimuth, xyz[j]);
      visible[j].clear();
      for (int c = 0; c < o.cameras; ++c) {
        if (CameraGroup(o, c) != region[j]) continue;
        if (auto uv = Image(truth.cameras[c], xyz[j])) visible[j].emplace_back(c, *uv);
      }
      if (visible[j].size() >= 2) break;
    }
  }

  std::vector<int> link_pair(o.points, -1);  // g: links groups g and g + 1
  if (n_groups > 1) {
    if (Status st =
            ChooseLinkTargets(o, truth.cameras, xyz, region, group_azimuth, &visible, &link_pair);
        !st.ok()) {
      return Error{st.message()};
    }
  }

  // Partial visibility, topped up to >= 2 cameras per point and
  // >= kMinPointsPerCamera points per camera.
  std::vector<std::vector<char>> kept(o.points);
  std::vector<int> per_camera(o.cameras, 0), seeable(o.cameras, 0);
  for (int j = 0; j < o.points; ++j) {
    kept[j].assign(visible[j].size(), 0);
    int count = 0;
    for (size_t k = 0; k < visible[j].size(); ++k) {
      kept[j][k] = rng.Bernoulli(o.visibility) ? 1 : 0;
      count += kept[j][k];
    }
    if (count < 2) {
      std::vector<int> dropped;
      for (size_t k = 0; k < visible[j].size(); ++k) {
        if (!kept[j][k]) dropped.push_back(static_cast<int>(k));
      }
      rng.Shuffle(&dropped);
      for (size_t d = 0; count < 2; ++d, ++count) kept[j][dropped[d]] = 1;
    }
    if (link_pair[j] >= 0) KeepLinkRays(o, link_pair[j], visible[j], &kept[j], &rng);
    for (size_t k = 0; k < visible[j].size(); ++k) {
      ++seeable[visible[j][k].first];
      if (kept[j][k]) ++per_camera[visible[j][k].first];
    }
  }
  for (int c = 0; c < o.cameras; ++c) {
    const int wanted = std::min(kMinPointsPerCamera, seeable[c]);
    if (per_camera[c] >= wanted) continue;
    std::vector<std::pair<int, int>> dropped;  // (point, entry)
    for (int j = 0; j < o.points; ++j) {
      for (size_t k = 0; k < visible[j].size(); ++k) {
        if (visible[j][k].first == c && !kept[j][k]) dropped.emplace_back(j, static_cast<int>(k));
      }
    }
    rng.Shuffle(&dropped);
    for (size_t d = 0; per_camera[c] < wanted; ++d, ++per_camera[c]) {
      kept[dropped[d].first][dropped[d].second] = 1;
    }
  }

  // Points, control by farthest-point sampling.
  std::vector<char> is_control(o.points, 0);
  const bool control_datum =
      o.datum == SimDatum::kFixedControl || o.datum == SimDatum::kWeightedControl;
  if (control_datum && (n_groups == 1 || o.control_group < 0)) {
    const std::vector<int> control = SpreadPoints(xyz, o.control_points);
    if (!NonCollinear(xyz, control)) {
      return Error{"simulation: the control points came out collinear; change the seed"};
    }
    for (int j : control) is_control[j] = 1;
  } else if (control_datum) {
    if (Status st = ChooseGroupControl(o, xyz, region, link_pair, &is_control); !st.ok()) {
      return Error{st.message()};
    }
  }
  const double control_sigma = o.datum == SimDatum::kWeightedControl ? o.control_sigma : 0.0;
  for (int j = 0; j < o.points; ++j) {
    Point point;
    point.id = j + 1;
    point.xyz = xyz[j];
    point.is_control = is_control[j];
    if (point.is_control) {
      point.control.xyz = xyz[j];
      point.control.sigma = Eigen::Vector3d::Constant(control_sigma);
    }
    truth.points.push_back(point);
  }

  // Observations, image by image.
  std::vector<std::vector<int>> cameras_of_point(o.points);
  for (int c = 0; c < o.cameras; ++c) {
    for (int j = 0; j < o.points; ++j) {
      for (size_t k = 0; k < visible[j].size(); ++k) {
        if (visible[j][k].first != c || !kept[j][k]) continue;
        Observation obs;
        obs.camera = c;
        obs.point = j;
        obs.uv = visible[j][k].second;
        obs.sigma_px = Eigen::Vector2d::Constant(o.sigma_px);
        truth.observations.push_back(obs);
        cameras_of_point[j].push_back(c);
      }
    }
  }

  // Start values, noise and gross errors.
  Network& net = out.network;
  net = truth;
  if (o.datum == SimDatum::kWeightedControl) {
    for (Point& point : net.points) {
      if (!point.is_control) continue;
      point.control.xyz += rng.Normal3(o.control_sigma);
      point.xyz = point.control.xyz;
    }
  }
  std::vector<std::vector<int>> points_of_camera(o.cameras);
  for (const Observation& obs : truth.observations)
    points_of_camera[obs.camera].push_back(obs.point);
  for (int c = 0; c < o.cameras; ++c) {
    Camera& camera = net.cameras[c];
    // An exact start keeps the pose bit for bit (t = -R C would round).
    if (camera.fixed || (o.start_angle_error_deg == 0 && o.start_position_error == 0)) continue;
    const Rigid3& true_pose = truth.cameras[c].cam_from_world;
    for (int attempt = 0;; ++attempt) {
      if (attempt == kMaxRedraws) {
        return Error{"simulation: start errors put points behind camera " + camera.id};
      }
      const Eigen::Vector3d rotation = rng.Normal3(o.start_angle_error_deg * kDegToRad);
      const Eigen::Vector3d center = true_pose.Center() + rng.Normal3(o.start_position_error);
      camera.cam_from_world.rotation = RotationFromVector(rotation) * true_pose.rotation;
      camera.cam_from_world.translation = -(camera.cam_from_world.rotation * center);
      bool in_front = true;
      for (int j : points_of_camera[c]) {
        in_front = in_front && (camera.cam_from_world * xyz[j]).z() > 0;
      }
      if (in_front) break;
    }
  }
  for (int j = 0; j < o.points; ++j) {
    Point& point = net.points[j];
    if (point.is_control) continue;
    for (int attempt = 0;; ++attempt) {
      if (attempt == kMaxRedraws) {
        return Error{"simulation: start errors put target " + std::to_string(point.id) +
                     " behind a camera"};
      }
      point.xyz = xyz[j] + StartError(&rng, o.start_point_error);
      if (InFrontOfAll(net, cameras_of_point[j], point.xyz)) break;
    }
  }
  for (Observation& obs : net.observations) {
    const double du = rng.Normal(), dv = rng.Normal();
    obs.uv += o.image_noise_px * Eigen::Vector2d(du, dv);
  }
  const size_t n_obs = net.observations.size();
  const auto n_gross =
      static_cast<size_t>(std::llround(o.gross_error_fraction * static_cast<double>(n_obs)));
  out.gross_error.assign(n_obs, false);
  std::vector<int> order(n_obs);
  for (size_t i = 0; i < n_obs; ++i) order[i] = static_cast<int>(i);
  nlohmann::json gross_indices = nlohmann::json::array();
  for (size_t g = 0; g < n_gross; ++g) {  // partial Fisher-Yates
    std::swap(order[g], order[g + rng.Below(n_obs - g)]);
    const double angle = rng.Uniform(0.0, 2.0 * std::numbers::pi);
    net.observations[order[g]].uv +=
        o.gross_error_px * Eigen::Vector2d(std::cos(angle), std::sin(angle));
    out.gross_error[order[g]] = true;
  }
  for (size_t i = 0; i < n_obs; ++i) {
    if (out.gross_error[i]) gross_indices.push_back(i);
  }

  net.meta = {{"kind", "simulated"}, {"seed", o.seed}, {"options", SimOptionsToJson(o)}};
  truth.meta = {{"kind", "truth"}, {"seed", o.seed}, {"gross_error_observations", gross_indices}};
  return out;
}

Status ApplyStartPreset(std::string_view name, SimOptions* options) {
  if (name == "exact") {
    options->start_point_error = 0;
    options->start_position_error = 0;
    options->start_angle_error_deg = 0;
  } else if (name == "warm") {
    options->start_point_error = 0.05;
    options->start_position_error = 0.05;
    options->start_angle_error_deg = 0.002;
  } else if (name == "cold") {
    options->start_point_error = 20;
    options->start_position_error = 50;
    options->start_angle_error_deg = 2;
  } else {
    return Error{"unknown start preset \"" + std::string(name) + "\" (valid: exact, warm, cold)"};
  }
  return Status::Ok();
}

std::string_view LayoutName(SimLayout layout) {
  switch (layout) {
    case SimLayout::kRing:
      return "ring";
    case SimLayout::kConvergent:
      return "convergent";
    case SimLayout::kOverhead:
      return "overhead";
  }
  return "?";
}

std::optional<SimLayout> LayoutFromName(std::string_view name) {
  for (SimLayout l : {SimLayout::kRing, SimLayout::kConvergent, SimLayout::kOverhead}) {
    if (LayoutName(l) == name) return l;
  }
  return std::nullopt;
}

std::string_view DatumName(SimDatum datum) {
  switch (datum) {
    case SimDatum::kFree:
      return "free";
    case SimDatum::kFixedControl:
      return "fixed-control";
    case SimDatum::kWeightedControl:
      return "weighted-control";
    case SimDatum::kFixedCameras:
      return "fixed-cameras";
  }
  return "?";
}

std::optional<SimDatum> DatumFromName(std::string_view name) {
  for (SimDatum d : {SimDatum::kFree, SimDatum::kFixedControl, SimDatum::kWeightedControl,
                     SimDatum::kFixedCameras}) {
    if (DatumName(d) == name) return d;
  }
  return std::nullopt;
}

nlohmann::json SimOptionsToJson(const SimOptions& o) {
  return {{"cameras", o.cameras},
          {"points", o.points},
          {"layout", std::string(LayoutName(o.layout))},
          {"model", std::string(ModelName(o.model))},
          {"distortion", o.distortion},
          {"width", o.width},
          {"height", o.height},
          {"object_size", o.object_size},
          {"distance", o.distance},
          {"visibility", o.visibility},
          {"image_noise_px", o.image_noise_px},
          {"sigma_px", o.sigma_px},
          {"datum", std::string(DatumName(o.datum))},
          {"control_points", o.control_points},
          {"control_sigma", o.control_sigma},
          {"fixed_cameras", o.fixed_cameras},
          {"start_point_error", o.start_point_error},
          {"start_position_error", o.start_position_error},
          {"start_angle_error_deg", o.start_angle_error_deg},
          {"gross_error_fraction", o.gross_error_fraction},
          {"gross_error_px", o.gross_error_px},
          {"adjust_intrinsics", o.adjust_intrinsics},
          {"shared_intrinsics", o.shared_intrinsics},
          {"camera_groups", o.camera_groups},
          {"group_link_points", o.group_link_points},
          {"control_group", o.control_group},
          {"seed", o.seed}};
}

}  // namespace sepadj
