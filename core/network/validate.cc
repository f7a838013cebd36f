#include "core/network/validate.h"

#include <Eigen/Geometry>
#include <Eigen/QR>
#include <Eigen/SVD>
#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <map>
#include <numeric>
#include <set>
#include <unordered_map>
#include <utility>

#include "core/adjust/adjustment.h"
#include "core/camera/camera_model.h"
#include "core/geometry/rotation.h"

namespace sepadj {
namespace internal {

std::string FormatNumber(double value) {
  char buffer[64];
  const auto [end, ec] = std::to_chars(buffer, buffer + sizeof(buffer), value);
  if (ec != std::errc()) return "?";
  return std::string(buffer, end);
}

std::string FormatProblems(const std::vector<Problem>& problems, const std::string& source_name) {
  if (problems.empty()) return "";
  const std::string source = source_name.empty() ? "network" : source_name;
  auto line = [&](const Problem& p) {
    std::string out = source;
    out += ": ";
    if (!p.path.empty()) {
      out += p.path;
      out += ": ";
    }
    out += p.message;
    return out;
  };
  if (problems.size() == 1) return line(problems[0]);
  std::string out = std::to_string(problems.size()) + " problems in " + source + ":";
  const size_t listed = std::min(problems.size(), static_cast<size_t>(kMaxListedProblems));
  for (size_t i = 0; i < listed; ++i) {
    out += '\n';
    out += line(problems[i]);
  }
  if (problems.size() > listed) {
    out += "\n... and " + std::to_string(problems.size() - listed) + " more problems (not listed)";
  }
  return out;
}

}  // namespace internal

namespace {

using internal::FormatNumber;
using internal::Problem;

class Problems {
 public:
  explicit Problems(std::vector<Problem>* out) : out_(out) {}
  void Add(std::string path, std::string message) {
    out_->push_back({std::move(path), std::move(message)});
  }
  size_t size() const { return out_->size(); }

 private:
  std::vector<Problem>* out_;
};

std::string Quoted(const std::string& s) { return "\"" + s + "\""; }
std::string Indexed(const char* array, size_t i) {
  return std::string(array) + "[" + std::to_string(i) + "]";
}
std::string CameraPath(size_t i) { return Indexed("cameras", i); }
std::string PointPath(size_t i) { return Indexed("points", i); }
std::string ObservationPath(size_t i) { return Indexed("observations", i); }

// `cameras[2] ("cam2")`, for messages that refer to another item.
std::string CameraRef(const Network& net, size_t i) {
  return CameraPath(i) + " (" + Quoted(net.cameras[i].id) + ")";
}

// Six significant digits, with values below `zero` printed as 0 (round-off
// of the SVD must not read "-3.1e-17").
std::string Short(double v, double zero = 0) {
  if (std::abs(v) <= zero) v = 0;
  char buffer[32];
  std::snprintf(buffer, sizeof(buffer), "%.6g", v);
  return buffer;
}

std::string FormatPoint(const Eigen::Vector3d& p, double zero) {
  std::string out = "(";
  out += Short(p.x(), zero);
  out += ", ";
  out += Short(p.y(), zero);
  out += ", ";
  out += Short(p.z(), zero);
  out += ")";
  return out;
}

// A unit direction, sign chosen so that its largest component is positive.
std::string FormatDirection(Eigen::Vector3d d) {
  d.normalize();
  Eigen::Index largest = 0;
  d.cwiseAbs().maxCoeff(&largest);
  if (d[largest] < 0) d = -d;
  char buffer[96];
  auto c = [&](int i) { return std::abs(d[i]) < 1e-9 ? 0.0 : d[i]; };
  std::snprintf(buffer, sizeof(buffer), "(%.4g, %.4g, %.4g)", c(0), c(1), c(2));
  return buffer;
}

std::string ListNames(const std::vector<std::string>& names, size_t max_listed) {
  std::string out;
  for (size_t i = 0; i < names.size() && i < max_listed; ++i) {
    if (i > 0) out += ", ";
    out += names[i];
  }
  if (names.size() > max_listed) {
    out += " and " + std::to_string(names.size() - max_listed) + " more";
  }
  return out;
}

bool Finite(const Eigen::MatrixXd& m) { return m.allFinite(); }

struct Skipper {
  const internal::SkipItems* skip;
  static bool At(const std::vector<bool>& v, size_t i) { return i < v.size() && v[i]; }
  bool Camera(size_t i) const { return skip != nullptr && At(skip->cameras, i); }
  bool Point(size_t i) const { return skip != nullptr && At(skip->points, i); }
  bool Observation(size_t i) const { return skip != nullptr && At(skip->observations, i); }
  bool CameraGroup(size_t i) const { return skip != nullptr && At(skip->camera_groups, i); }
  bool PointId(size_t i) const { return skip != nullptr && At(skip->point_ids, i); }
};

constexpr const char* kGroupHint =
    "the cameras of an intrinsics_group are one physical camera and share one "
    "set of intrinsics: give them the same model, width, height, intrinsics and "
    "adjust_intrinsics, or put them in different groups";

std::string AdjustedNames(const Camera& c) {
  std::vector<int> sorted = c.adjust_intrinsics;
  std::sort(sorted.begin(), sorted.end());
  const auto names = IntrinsicNames(c.intrinsics.model);
  std::string out = "[";
  for (size_t i = 0; i < sorted.size(); ++i) {
    if (i > 0) out += ", ";
    const int k = sorted[i];
    out +=
        (k >= 0 && k < static_cast<int>(names.size())) ? std::string(names[k]) : std::to_string(k);
  }
  return out + "]";
}

void CheckCameraFields(const Network& net, size_t i, Problems* out) {
  const Camera& c = net.cameras[i];
  const std::string path = CameraPath(i);
  if (c.width <= 0) {
    out->Add(path + ".width",
             "must be positive (got " + std::to_string(c.width) + "): the image width in pixels");
  }
  if (c.height <= 0) {
    out->Add(path + ".height",
             "must be positive (got " + std::to_string(c.height) + "): the image height in pixels");
  }
  const CameraModel model = c.intrinsics.model;
  const auto names = IntrinsicNames(model);
  const int count = IntrinsicCount(model);
  for (int k = 0; k < count; ++k) {
    const double v = c.intrinsics.values[k];
    const std::string key_path = path + ".intrinsics." + std::string(names[k]);
    if (!std::isfinite(v)) {
      out->Add(key_path, "must be a finite number (got " + FormatNumber(v) + ")");
    } else if (IntrinsicMustBePositive(model, k) && !(v > 0)) {
      out->Add(key_path, "must be positive (got " + FormatNumber(v) + "): " +
                             (model == CameraModel::kOpenCv
                                  ? "the focal length in pixels"
                                  : "the principal distance in mm (positive for a camera "
                                    "looking along -z of image space)"));
    }
  }
  const Eigen::Vector2d& pixel = c.intrinsics.pixel_size_mm;
  if (model == CameraModel::kPhotogrammetric) {
    for (int a = 0; a < 2; ++a) {
      if (!std::isfinite(pixel[a]) || !(pixel[a] > 0)) {
        out->Add(path + ".intrinsics.pixel_size_mm[" + std::to_string(a) + "]",
                 "must be positive (got " + FormatNumber(pixel[a]) +
                     "): the sensor's pixel pitch in mm, required by the photogrammetric model");
      }
    }
  } else if (!pixel.isZero()) {
    out->Add(path + ".intrinsics.pixel_size_mm",
             "the opencv model has no pixel size (its intrinsics are in pixels): "
             "leave it out, or use the photogrammetric model");
  }
  if (!Finite(c.cam_from_world.rotation) || !Finite(c.cam_from_world.translation)) {
    out->Add(path + ".pose", "must be finite numbers");
  } else {
    const Eigen::Matrix3d& r = c.cam_from_world.rotation;
    const double off = (r.transpose() * r - Eigen::Matrix3d::Identity()).norm();
    if (off > 1e-9 || !(r.determinant() > 0)) {
      out->Add(path + ".pose", "the rotation is not a rotation matrix (|R^T R - I| = " +
                                   Short(off) + ", det R = " + Short(r.determinant()) +
                                   "): give rotation_vector or omega_phi_kappa_deg");
    }
  }
  std::map<int, size_t> seen;
  for (size_t j = 0; j < c.adjust_intrinsics.size(); ++j) {
    const int k = c.adjust_intrinsics[j];
    const std::string item = path + ".adjust_intrinsics[" + std::to_string(j) + "]";
    if (k < 0 || k >= count) {
      std::string keys;
      for (int n = 0; n < count; ++n) keys += (n ? ", " : "") + std::string(names[n]);
      out->Add(item, "index " + std::to_string(k) + " is not a parameter of the " +
                         std::string(ModelName(model)) + " model (0.." + std::to_string(count - 1) +
                         ": " + keys + ")");
      continue;
    }
    const auto [it, inserted] = seen.emplace(k, j);
    if (!inserted) {
      out->Add(item, Quoted(std::string(names[k])) + " is listed twice (also adjust_intrinsics[" +
                         std::to_string(it->second) + "]): name each key once");
    }
  }
}

void CheckGroup(const Network& net, size_t first, size_t i, Problems* out) {
  const Camera& a = net.cameras[first];
  const Camera& b = net.cameras[i];
  const std::string path = CameraPath(i);
  const std::string lead = "camera " + Quoted(b.id) + " is in intrinsics_group " +
                           Quoted(b.intrinsics_group) + " with " + CameraRef(net, first) +
                           " but its ";
  if (a.intrinsics.model != b.intrinsics.model) {
    out->Add(path + ".model", lead + "model is " + std::string(ModelName(b.intrinsics.model)) +
                                  ", not " + std::string(ModelName(a.intrinsics.model)) + ": " +
                                  kGroupHint);
    return;  // the intrinsics of different models do not compare
  }
  if (a.width != b.width) {
    out->Add(path + ".width", lead + "width is " + std::to_string(b.width) + ", not " +
                                  std::to_string(a.width) + ": " + kGroupHint);
  }
  if (a.height != b.height) {
    out->Add(path + ".height", lead + "height is " + std::to_string(b.height) + ", not " +
                                   std::to_string(a.height) + ": " + kGroupHint);
  }
  const CameraModel model = a.intrinsics.model;
  const auto names = IntrinsicNames(model);
  for (int k = 0; k < IntrinsicCount(model); ++k) {
    const double va = a.intrinsics.values[k], vb = b.intrinsics.values[k];
    if (va != vb && !(std::isnan(va) && std::isnan(vb))) {
      out->Add(path + ".intrinsics." + std::string(names[k]),
               lead + "starting " + std::string(names[k]) + " is " + FormatNumber(vb) + ", not " +
                   FormatNumber(va) + ": " + kGroupHint);
    }
  }
  if (model == CameraModel::kPhotogrammetric &&
      a.intrinsics.pixel_size_mm != b.intrinsics.pixel_size_mm) {
    out->Add(path + ".intrinsics.pixel_size_mm", lead + "pixel_size_mm differs: " + kGroupHint);
  }
  std::vector<int> ka = a.adjust_intrinsics, kb = b.adjust_intrinsics;
  std::sort(ka.begin(), ka.end());
  std::sort(kb.begin(), kb.end());
  ka.erase(std::unique(ka.begin(), ka.end()), ka.end());
  kb.erase(std::unique(kb.begin(), kb.end()), kb.end());
  if (ka != kb) {
    out->Add(path + ".adjust_intrinsics", lead + "adjust_intrinsics is " + AdjustedNames(b) +
                                              ", not " + AdjustedNames(a) + ": " + kGroupHint);
  }
}

void CheckFields(const Network& net, const Skipper& skip, Problems* out) {
  std::unordered_map<std::string, size_t> camera_by_id;
  std::map<std::string, size_t> group_first;
  for (size_t i = 0; i < net.cameras.size(); ++i) {
    if (skip.Camera(i)) continue;
    const Camera& c = net.cameras[i];
    if (c.id.empty()) {
      out->Add(CameraPath(i) + ".id",
               "must not be empty: every camera needs a unique id (observations refer to it)");
    } else {
      const auto [it, inserted] = camera_by_id.emplace(c.id, i);
      if (!inserted) {
        out->Add(CameraPath(i) + ".id", "duplicate camera id " + Quoted(c.id) + " (also " +
                                            CameraPath(it->second) +
                                            "): camera ids must be unique");
      }
    }
    CheckCameraFields(net, i, out);
    if (!c.intrinsics_group.empty() && !skip.CameraGroup(i)) {
      const auto [it, inserted] = group_first.emplace(c.intrinsics_group, i);
      if (!inserted) CheckGroup(net, it->second, i, out);
    }
  }

  std::unordered_map<int64_t, size_t> point_by_id;
  for (size_t i = 0; i < net.points.size(); ++i) {
    if (skip.Point(i)) continue;
    const Point& p = net.points[i];
    const std::string path = PointPath(i);
    const auto [it, inserted] =
        skip.PointId(i) ? std::make_pair(point_by_id.end(), true) : point_by_id.emplace(p.id, i);
    if (!inserted) {
      out->Add(path + ".id", "duplicate point id " + std::to_string(p.id) + " (also " +
                                 PointPath(it->second) + "): point ids must be unique");
    }
    for (int a = 0; a < 3; ++a) {
      const bool bad =
          !std::isfinite(p.xyz[a]) || (p.is_control && !std::isfinite(p.control.xyz[a]));
      if (bad) {
        out->Add(path + ".xyz[" + std::to_string(a) + "]",
                 "must be a finite number (got " +
                     FormatNumber(std::isfinite(p.xyz[a]) ? p.control.xyz[a] : p.xyz[a]) + ")");
      }
    }
    if (!p.is_control) continue;
    for (int a = 0; a < 3; ++a) {
      const double s = p.control.sigma[a];
      if (!std::isfinite(s) || s < 0) {
        out->Add(path + ".control.sigma[" + std::to_string(a) + "]",
                 "must be a finite number >= 0 (got " + FormatNumber(s) +
                     "): 0 holds the coordinate fixed, a positive value is its standard "
                     "deviation in the network's unit");
      }
    }
  }

  const size_t nc = net.cameras.size(), np = net.points.size();
  for (size_t i = 0; i < net.observations.size(); ++i) {
    if (skip.Observation(i)) continue;
    const Observation& o = net.observations[i];
    const std::string path = ObservationPath(i);
    if (o.camera < 0 || static_cast<size_t>(o.camera) >= nc) {
      out->Add(path + ".camera", "camera index " + std::to_string(o.camera) +
                                     " is out of range (the network has " + std::to_string(nc) +
                                     " cameras)");
    }
    if (o.point < 0 || static_cast<size_t>(o.point) >= np) {
      out->Add(path + ".point", "point index " + std::to_string(o.point) +
                                    " is out of range (the network has " + std::to_string(np) +
                                    " points)");
    }
    for (int a = 0; a < 2; ++a) {
      if (!std::isfinite(o.uv[a])) {
        out->Add(path + ".uv[" + std::to_string(a) + "]",
                 "must be a finite number (got " + FormatNumber(o.uv[a]) + ")");
      }
    }
    const Eigen::Vector2d& s = o.sigma_px;
    auto bad = [](double v) { return !std::isfinite(v) || !(v > 0); };
    const std::string what =
        "): the standard deviation of the image coordinates in pixels (a number, or [su, sv])";
    if (s[0] == s[1] || (std::isnan(s[0]) && std::isnan(s[1]))) {
      if (bad(s[0])) {
        out->Add(path + ".sigma_px", "must be positive (got " + FormatNumber(s[0]) + what);
      }
    } else {
      for (int a = 0; a < 2; ++a) {
        if (bad(s[a])) {
          out->Add(path + ".sigma_px[" + std::to_string(a) + "]",
                   "must be positive (got " + FormatNumber(s[a]) + what);
        }
      }
    }
  }
  if (net.cameras.empty()) out->Add("cameras", "is empty: a network needs cameras");
  if (net.points.empty()) out->Add("points", "is empty: a network needs points");
  if (net.observations.empty()) {
    out->Add("observations", "is empty: a network needs image observations");
  }
}

// --- Datum ------------------------------------------------------------------

struct Axis {
  Eigen::Vector3d direction;  // unit
  Eigen::Vector3d through;    // the point of the axis nearest the centroid
  double pitch = 0;           // translation along the axis per radian
};

struct DatumFreedoms {
  std::vector<Eigen::Vector3d> translations;  // free directions (orthonormal)
  std::vector<Axis> rotations;
  bool rotations_share_point = false;
  Eigen::Vector3d shared_point = Eigen::Vector3d::Zero();
  bool scale = false;
  bool scale_center_known = false;
  Eigen::Vector3d scale_center = Eigen::Vector3d::Zero();

  bool Any() const { return !translations.empty() || !rotations.empty() || scale; }
};

// Rank and null space of `m` with singular values below `tolerance` counted as 0.
Eigen::MatrixXd NullSpace(const Eigen::MatrixXd& m, double tolerance) {
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(m, Eigen::ComputeFullV);
  const Eigen::VectorXd& s = svd.singularValues();
  Eigen::Index rank = 0;
  for (Eigen::Index i = 0; i < s.size(); ++i) rank += s[i] > tolerance ? 1 : 0;
  return svd.matrixV().rightCols(m.cols() - rank);
}

// The similarity freedoms left by control points / fixed camera centres at
// `points` and `orientations` fixed camera orientations (see the header).
DatumFreedoms AnalyseDatum(const std::vector<Eigen::Vector3d>& points, int orientations,
                           const Eigen::Vector3d& c, double extent) {
  const double l = extent;
  const Eigen::Index rows =
      std::max<Eigen::Index>(1, 3 * static_cast<Eigen::Index>(points.size()) + 3 * orientations);
  Eigen::MatrixXd a = Eigen::MatrixXd::Zero(rows, 7);
  Eigen::Index r = 0;
  for (const Eigen::Vector3d& p : points) {
    const Eigen::Vector3d d = (p - c) / l;
    a.block<3, 3>(r, 0).setIdentity();
    a.block<3, 3>(r, 3) = -Skew(d);
    a.block<3, 1>(r, 6) = d;
    r += 3;
  }
  for (int k = 0; k < orientations; ++k, r += 3) a.block<3, 3>(r, 3).setIdentity();

  Eigen::JacobiSVD<Eigen::MatrixXd> svd(a);
  const double tolerance = 1e-9 * svd.singularValues()[0];
  const Eigen::MatrixXd null_all = NullSpace(a, tolerance);
  const Eigen::MatrixXd null_t = NullSpace(a.leftCols(3), tolerance);
  const Eigen::MatrixXd null_tr = NullSpace(a.leftCols(6), tolerance);

  DatumFreedoms f;
  for (Eigen::Index i = 0; i < null_t.cols(); ++i) f.translations.push_back(null_t.col(i));
  const Eigen::Index n_rot = null_tr.cols() - null_t.cols();
  if (n_rot > 0) {
    const Eigen::MatrixXd omega = null_tr.bottomRows(3);
    Eigen::JacobiSVD<Eigen::MatrixXd> so(omega, Eigen::ComputeFullU | Eigen::ComputeFullV);
    for (Eigen::Index i = 0; i < n_rot; ++i) {
      const Eigen::Vector3d w = so.matrixU().col(i);
      const Eigen::VectorXd alpha = so.matrixV().col(i) / so.singularValues()[i];
      Eigen::Vector3d t = l * (null_tr.topRows(3) * alpha);
      if (null_t.cols() > 0) t -= null_t * (null_t.transpose() * t);
      Axis axis;
      axis.direction = w;
      axis.pitch = w.dot(t);
      // t = w x (c - q) for an axis through q: q = c + w x t.
      axis.through = c + w.cross(t - axis.pitch * w);
      f.rotations.push_back(axis);
    }
    if (n_rot >= 2) {
      // Skew(w_i) q = Skew(w_i) c - t_i for every axis through one point q.
      Eigen::MatrixXd m(3 * n_rot, 3);
      Eigen::VectorXd b(3 * n_rot);
      for (Eigen::Index i = 0; i < n_rot; ++i) {
        const Axis& ax = f.rotations[i];
        const Eigen::Vector3d t = ax.direction.cross(c - ax.through) + ax.pitch * ax.direction;
        m.block(3 * i, 0, 3, 3) = Skew(ax.direction);
        b.segment(3 * i, 3) = Skew(ax.direction) * c - t;
      }
      const Eigen::Vector3d q = m.colPivHouseholderQr().solve(b);
      if ((m * q - b).norm() <= 1e-6 * l * static_cast<double>(n_rot)) {
        f.rotations_share_point = true;
        f.shared_point = q;
      }
    }
  }
  if (null_all.cols() > null_tr.cols()) {
    f.scale = true;
    // The null vector with scale 1 and as little rotation as possible; its
    // fixed point is the centre of the free scaling: L tau + (X - c) = 0.
    const Eigen::RowVectorXd s = null_all.row(6);
    Eigen::VectorXd v = null_all * s.transpose() / s.squaredNorm();
    if (n_rot > 0) {
      const Eigen::MatrixXd omega = null_tr.bottomRows(3);
      const Eigen::VectorXd rhs = -v.segment<3>(3);
      const Eigen::VectorXd alpha =
          Eigen::JacobiSVD<Eigen::MatrixXd>(omega, Eigen::ComputeThinU | Eigen::ComputeThinV)
              .solve(rhs);
      v.head<6>() += null_tr * alpha;
    }
    if (f.translations.empty() && v.segment<3>(3).norm() < 1e-6) {
      f.scale_center_known = true;
      f.scale_center = c - l * v.head<3>();
    }
  }
  return f;
}

std::vector<std::string> DescribeFreedoms(const DatumFreedoms& f, double zero) {
  std::vector<std::string> out;
  if (f.translations.size() == 3) {
    out.push_back("translation is free in every direction");
  } else if (f.translations.size() == 2) {
    out.push_back("translation parallel to the plane with normal " +
                  FormatDirection(f.translations[0].cross(f.translations[1])) + " is free");
  } else if (f.translations.size() == 1) {
    out.push_back("translation along " + FormatDirection(f.translations[0]) + " is free");
  }
  if (f.rotations.size() == 3 && f.rotations_share_point) {
    out.push_back("rotation about any axis through " + FormatPoint(f.shared_point, zero) +
                  " is free");
  } else if (f.rotations.size() == 2 && f.rotations_share_point) {
    out.push_back("rotation about the axes " + FormatDirection(f.rotations[0].direction) + " and " +
                  FormatDirection(f.rotations[1].direction) + " through " +
                  FormatPoint(f.shared_point, zero) + " is free");
  } else {
    for (const Axis& ax : f.rotations) {
      std::string s = "rotation about the axis " + FormatDirection(ax.direction) + " through " +
                      FormatPoint(ax.through, zero) + " is free";
      if (std::abs(ax.pitch) > zero) {
        s += " (combined with a translation of " + Short(ax.pitch) + " along it per radian)";
      }
      out.push_back(s);
    }
  }
  if (f.scale) {
    out.push_back(f.scale_center_known
                      ? "the scale is free (about " + FormatPoint(f.scale_center, zero) + ")"
                      : "the scale is free");
  }
  return out;
}

bool Collinear(const std::vector<Eigen::Vector3d>& points) {
  if (points.size() < 2) return false;
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& p : points) mean += p;
  mean /= static_cast<double>(points.size());
  Eigen::MatrixXd m(points.size(), 3);
  for (size_t i = 0; i < points.size(); ++i) m.row(i) = (points[i] - mean).transpose();
  const Eigen::VectorXd s = Eigen::JacobiSVD<Eigen::MatrixXd>(m).singularValues();
  return s.size() < 2 || s[1] <= 1e-9 * s[0];
}

class UnionFind {
 public:
  explicit UnionFind(size_t n) : parent_(n) { std::iota(parent_.begin(), parent_.end(), 0); }
  size_t Find(size_t x) {
    while (parent_[x] != x) x = parent_[x] = parent_[parent_[x]];
    return x;
  }
  void Join(size_t a, size_t b) { parent_[Find(a)] = Find(b); }

 private:
  std::vector<size_t> parent_;
};

struct Part {
  std::vector<size_t> cameras, points;
};

std::string DescribePart(const Network& net, const Part& part) {
  std::vector<std::string> ids;
  for (size_t i : part.cameras) ids.push_back(Quoted(net.cameras[i].id));
  return "cameras " + ListNames(ids, 5) + " and " + std::to_string(part.points.size()) + " points";
}

// Weakly linked parts of one connected network: cameras that share >= 3
// points form blocks (union-find), and every split of the blocks into two
// sides A | B (all of them up to 10 blocks, else each block against the
// rest) is tested. The points seen from both sides are the link; a
// similarity of side A (its cameras and the points only A sees) that keeps
// the link points and A's own control points and fixed cameras where they
// are changes no residual, so when the link and A's anchors leave a
// similarity freedom (AnalyseDatum) the datum is under-defined, whatever
// the rest of the network holds. The blocks only choose which splits to
// test; a reported split is always a real freedom. The first one found is
// reported.
void CheckWeakLinks(const Network& net, const std::vector<bool>& valid_observation, Problems* out) {
  const size_t nc = net.cameras.size(), np = net.points.size();
  std::vector<std::vector<size_t>> cameras_of_point(np);
  for (size_t i = 0; i < net.observations.size(); ++i) {
    if (!valid_observation[i]) continue;
    const Observation& o = net.observations[i];
    cameras_of_point[o.point].push_back(static_cast<size_t>(o.camera));
  }
  std::vector<int> shared(nc * nc, 0);
  for (std::vector<size_t>& cams : cameras_of_point) {
    std::sort(cams.begin(), cams.end());
    cams.erase(std::unique(cams.begin(), cams.end()), cams.end());
    for (size_t a = 0; a < cams.size(); ++a) {
      for (size_t b = a + 1; b < cams.size(); ++b) ++shared[cams[a] * nc + cams[b]];
    }
  }
  constexpr int kBlockLink = 3;
  UnionFind uf(nc);
  for (size_t a = 0; a < nc; ++a) {
    for (size_t b = a + 1; b < nc; ++b) {
      if (shared[a * nc + b] >= kBlockLink) uf.Join(a, b);
    }
  }
  std::map<size_t, int> block_of_root;
  std::vector<int> block(nc, -1);
  std::vector<char> observed(nc, 0);
  for (const auto& cams : cameras_of_point) {
    for (size_t c : cams) observed[c] = 1;
  }
  for (size_t c = 0; c < nc; ++c) {
    if (!observed[c]) continue;
    const auto [it, inserted] =
        block_of_root.emplace(uf.Find(c), static_cast<int>(block_of_root.size()));
    block[c] = it->second;
  }
  const int n_blocks = static_cast<int>(block_of_root.size());
  if (n_blocks < 2 || n_blocks > 64) return;
  std::vector<uint64_t> point_blocks(np, 0);
  for (size_t i = 0; i < np; ++i) {
    for (size_t c : cameras_of_point[i]) point_blocks[i] |= uint64_t{1} << block[c];
  }
  std::vector<uint64_t> splits;
  if (n_blocks <= 10) {
    // Block 0 on side A: each split once.
    for (uint64_t a = 1; a < (uint64_t{1} << (n_blocks - 1)); ++a) splits.push_back(a << 1 | 1);
    splits.push_back(1);
  } else {
    for (int k = 0; k < n_blocks; ++k) splits.push_back(uint64_t{1} << k);
  }
  const uint64_t all = n_blocks == 64 ? ~uint64_t{0} : (uint64_t{1} << n_blocks) - 1;
  for (const uint64_t side_a : splits) {
    if (side_a == all) continue;
    std::vector<size_t> link;
    for (size_t i = 0; i < np; ++i) {
      const uint64_t m = point_blocks[i];
      if ((m & side_a) != 0 && (m & ~side_a) != 0) link.push_back(i);
    }
    if (link.empty()) continue;  // not connected: reported by the parts test
    std::vector<Eigen::Vector3d> link_xyz;
    for (size_t i : link) link_xyz.push_back(net.points[i].xyz);
    if (link.size() >= 3 && !Collinear(link_xyz)) continue;
    for (const uint64_t side : {side_a, all & ~side_a}) {
      std::vector<Eigen::Vector3d> anchors = link_xyz, all_xyz;
      int n_fixed = 0;
      std::vector<std::string> names;
      for (size_t c = 0; c < nc; ++c) {
        if (block[c] < 0 || ((side >> block[c]) & 1) == 0) continue;
        names.push_back(Quoted(net.cameras[c].id));
        all_xyz.push_back(net.cameras[c].cam_from_world.Center());
        if (!net.cameras[c].fixed) continue;
        anchors.push_back(net.cameras[c].cam_from_world.Center());
        ++n_fixed;
      }
      size_t own_points = 0;
      for (size_t i = 0; i < np; ++i) {
        const uint64_t m = point_blocks[i];
        if (m == 0 || (m & ~side) != 0) continue;
        ++own_points;
        all_xyz.push_back(net.points[i].xyz);
        if (net.points[i].is_control) anchors.push_back(net.points[i].control.xyz);
      }
      Eigen::Vector3d c = Eigen::Vector3d::Zero();
      for (const auto& p : link_xyz) c += p;
      c /= static_cast<double>(link_xyz.size());
      double extent = 0;
      for (const auto& p : all_xyz) extent += (p - c).squaredNorm();
      extent = all_xyz.empty() ? 1.0 : std::sqrt(extent / static_cast<double>(all_xyz.size()));
      if (!(extent > 1e-12 * (1.0 + c.norm()))) extent = 1.0;
      const DatumFreedoms f = AnalyseDatum(anchors, n_fixed, c, extent);
      if (!f.Any()) continue;
      std::vector<std::string> link_names;
      for (size_t i : link) link_names.push_back(std::to_string(net.points[i].id));
      std::string message =
          "under-defined: cameras " + ListNames(names, 5) + " (with " + std::to_string(own_points) +
          " points seen by them alone) are tied to the other cameras by " +
          std::to_string(link.size()) + " point" + (link.size() == 1 ? "" : "s") + " only (" +
          (link.size() == 1 ? "point " : "points ") + ListNames(link_names, 5) +
          (link.size() >= 3 ? ", on one line" : "") + "); relative to the others, ";
      const double zero = 1e-9 * (c.norm() + extent);
      const std::vector<std::string> words = DescribeFreedoms(f, zero);
      for (size_t k = 0; k < words.size(); ++k) message += (k ? "; " : "") + words[k];
      message +=
          ": add points seen from cameras of both sides (at least 3, not on one line), or "
          "give that side its own control points or fixed cameras";
      out->Add("datum", message);
      return;
    }
  }
}

void CheckDatum(const Network& net, const std::vector<bool>& valid_observation, Problems* out) {
  const size_t nc = net.cameras.size(), np = net.points.size();
  // A non-finite constraint has been reported already; the rank test would
  // only add noise.
  for (const Camera& c : net.cameras) {
    if (c.fixed && (!Finite(c.cam_from_world.rotation) || !Finite(c.cam_from_world.translation))) {
      return;
    }
  }
  for (const Point& p : net.points) {
    if (!p.xyz.allFinite() || (p.is_control && !p.control.xyz.allFinite())) return;
  }

  UnionFind uf(nc + np);
  std::vector<bool> observed_camera(nc, false), observed_point(np, false);
  for (size_t i = 0; i < net.observations.size(); ++i) {
    if (!valid_observation[i]) continue;
    const Observation& o = net.observations[i];
    uf.Join(o.camera, nc + o.point);
    observed_camera[o.camera] = true;
    observed_point[o.point] = true;
  }
  std::map<size_t, Part> parts_by_root;
  for (size_t i = 0; i < nc; ++i) {
    if (observed_camera[i]) parts_by_root[uf.Find(i)].cameras.push_back(i);
  }
  for (size_t i = 0; i < np; ++i) {
    if (observed_point[i]) parts_by_root[uf.Find(nc + i)].points.push_back(i);
  }
  std::vector<Part> parts;
  parts.reserve(parts_by_root.size());
  for (auto& [root, part] : parts_by_root) parts.push_back(std::move(part));
  if (parts.empty()) return;  // nothing observed: reported as empty / unobserved

  if (IsFreeNetwork(net)) {
    if (parts.size() > 1) {
      std::string list;
      for (size_t k = 0; k < parts.size() && k < 5; ++k) {
        list += (k ? "; " : "") + DescribePart(net, parts[k]);
      }
      if (parts.size() > 5) list += "; ...";
      out->Add("datum", "under-defined: the free network falls apart into " +
                            std::to_string(parts.size()) + " parts that share no point (" + list +
                            "): the relative position, orientation and scale of the parts "
                            "are free: add points seen from cameras of both parts, or give "
                            "each part control points or fixed cameras");
    } else {
      CheckWeakLinks(net, valid_observation, out);
    }
    return;
  }

  // Control points and fixed cameras that no observation ties in do not count.
  std::vector<std::string> untied;
  for (size_t i = 0; i < np; ++i) {
    if (net.points[i].is_control && !observed_point[i]) {
      untied.push_back(PointPath(i) + " (control point " + std::to_string(net.points[i].id) + ")");
    }
  }
  for (size_t i = 0; i < nc; ++i) {
    if (net.cameras[i].fixed && !observed_camera[i]) {
      untied.push_back(CameraRef(net, i) + " (fixed camera)");
    }
  }

  bool part_under_defined = false;
  for (const Part& part : parts) {
    std::vector<Eigen::Vector3d> anchors;  // control points and fixed centres
    int n_control = 0, n_fixed = 0;
    for (size_t i : part.points) {
      const Point& p = net.points[i];
      if (!p.is_control) continue;
      anchors.push_back(p.control.xyz);
      ++n_control;
    }
    for (size_t i : part.cameras) {
      if (!net.cameras[i].fixed) continue;
      anchors.push_back(net.cameras[i].cam_from_world.Center());
      ++n_fixed;
    }
    std::vector<Eigen::Vector3d> all;
    for (size_t i : part.points) all.push_back(net.points[i].xyz);
    for (size_t i : part.cameras) all.push_back(net.cameras[i].cam_from_world.Center());
    const std::vector<Eigen::Vector3d>& centred_on = anchors.empty() ? all : anchors;
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (const auto& p : centred_on) c += p;
    c /= static_cast<double>(centred_on.size());
    double extent = 0;
    for (const auto& p : all) extent += (p - c).squaredNorm();
    extent = std::sqrt(extent / static_cast<double>(all.size()));
    if (!(extent > 1e-12 * (1.0 + c.norm()))) extent = 1.0;

    const DatumFreedoms f = AnalyseDatum(anchors, n_fixed, c, extent);
    if (!f.Any()) continue;

    std::string hint;
    if (n_control == 0 && n_fixed == 0) {
      hint =
          "this part of the network has no control point and no fixed camera: tie it to "
          "the rest with points seen from both, or give it its own control points";
    } else if (n_control == 0 && n_fixed == 1) {
      hint =
          "one fixed camera alone leaves the scale free: fix a second camera or add "
          "control points";
    } else if (n_fixed == 0 && n_control == 1) {
      hint =
          "one control point fixes only the position: add at least two more control "
          "points, not on one line with it, or fix cameras";
    } else if (n_fixed == 0 && n_control == 2) {
      hint =
          "two control points leave the rotation about the line through them free: add a "
          "third control point off that line, or fix a camera";
    } else if (n_fixed == 0 && Collinear(anchors)) {
      hint = "all " + std::to_string(n_control) +
             " control points lie on a line: add a control point off that line, or fix a camera";
    } else if (Collinear(anchors)) {
      hint =
          "all control points and fixed camera centres lie on a line: add a control point "
          "off that line";
    } else {
      hint =
          "add control points or fix cameras so that position, orientation and scale are "
          "all determined (e.g. three control points not on one line, or two fixed cameras)";
    }
    std::string message = "under-defined: ";
    if (parts.size() > 1)
      message += "in the part of the network with " + DescribePart(net, part) + ", ";
    const double zero = 1e-9 * (c.norm() + extent);
    const std::vector<std::string> words = DescribeFreedoms(f, zero);
    for (size_t k = 0; k < words.size(); ++k) message += (k ? "; " : "") + words[k];
    message += ": " + hint;
    if (!untied.empty()) {
      message += " (" + ListNames(untied, 3) +
                 (untied.size() == 1 ? " is observed by no camera and so fixes nothing)"
                                     : " are observed by no camera and so fix nothing)");
    }
    out->Add("datum", message);
    part_under_defined = true;
  }
  if (parts.size() == 1 && !part_under_defined) CheckWeakLinks(net, valid_observation, out);
}

void CheckGeometry(const Network& net, Problems* out) {
  const size_t nc = net.cameras.size(), np = net.points.size();
  std::vector<bool> valid(net.observations.size(), false);
  std::vector<std::pair<size_t, size_t>> point_camera, camera_point;
  for (size_t i = 0; i < net.observations.size(); ++i) {
    const Observation& o = net.observations[i];
    if (o.camera < 0 || static_cast<size_t>(o.camera) >= nc || o.point < 0 ||
        static_cast<size_t>(o.point) >= np) {
      continue;
    }
    valid[i] = true;
    point_camera.emplace_back(o.point, o.camera);
    camera_point.emplace_back(o.camera, o.point);
  }
  auto distinct = [](std::vector<std::pair<size_t, size_t>>* pairs) {
    std::sort(pairs->begin(), pairs->end());
    pairs->erase(std::unique(pairs->begin(), pairs->end()), pairs->end());
  };
  distinct(&point_camera);
  distinct(&camera_point);
  std::vector<std::vector<size_t>> cameras_of_point(np), points_of_camera(nc);
  for (const auto& [p, c] : point_camera) cameras_of_point[p].push_back(c);
  for (const auto& [c, p] : camera_point) points_of_camera[c].push_back(p);

  for (size_t i = 0; i < np; ++i) {
    const Point& p = net.points[i];
    const bool adjusted = p.IsAdjusted(0) || p.IsAdjusted(1) || p.IsAdjusted(2);
    const size_t n = cameras_of_point[i].size();
    if (!adjusted || n >= 2) continue;
    constexpr const char* kRule =
        "a point with adjusted coordinates must be seen by at least two distinct cameras "
        "(with one, its depth along the ray is free)";
    std::string message = "point " + std::to_string(p.id);
    if (n == 0) {
      message += " is observed by no camera: ";
      message += kRule;
      message += ": add observations or remove the point";
    } else {
      message += " is seen by one camera only (" + Quoted(net.cameras[cameras_of_point[i][0]].id);
      message += "): ";
      message += kRule;
      message +=
          ": add an observation from another camera, make it a fully fixed control point "
          "(\"control\": {\"sigma\": [0, 0, 0]}), or remove it";
    }
    out->Add(PointPath(i), std::move(message));
  }
  for (size_t i = 0; i < nc; ++i) {
    const Camera& c = net.cameras[i];
    const size_t n = points_of_camera[i].size();
    if (c.fixed || n >= 3) continue;
    out->Add(CameraPath(i), "camera " + Quoted(c.id) + " sees " + std::to_string(n) +
                                " distinct point" + (n == 1 ? "" : "s") +
                                "; a camera with an adjusted pose must see at least 3 (its pose "
                                "is otherwise free): add observations, set \"fixed\": true, or "
                                "remove the camera");
  }
  for (size_t i = 0; i < net.observations.size(); ++i) {
    if (!valid[i]) continue;
    const Observation& o = net.observations[i];
    const Camera& c = net.cameras[o.camera];
    const Point& p = net.points[o.point];
    const Eigen::Vector3d point_in_cam = c.cam_from_world * p.xyz;
    if (!point_in_cam.allFinite() || point_in_cam.z() > 0) continue;
    out->Add(ObservationPath(i),
             "point " + std::to_string(p.id) + " is behind camera " + Quoted(c.id) +
                 " at the starting values (z = " + Short(point_in_cam.z()) +
                 " in the camera frame, must be > 0): check the pose of " + CameraPath(o.camera) +
                 " (rotation_vector/translation: OpenCV frame, z forward; center/"
                 "omega_phi_kappa_deg: the camera looks along -z of image space), the xyz of " +
                 PointPath(o.point) + " and the observation");
  }
  const int redundancy = Redundancy(net, {});
  if (redundancy < 1) {
    out->Add("", "the redundancy is " + std::to_string(redundancy) + " (" +
                     std::to_string(ScalarObservationCount(net, {})) + " scalar observations for " +
                     std::to_string(ParameterCount(net)) + " adjusted parameters" +
                     (IsFreeNetwork(net) ? ", +7 for a free network" : "") +
                     "): the adjustment is not over-determined and sigma0 is undefined: add "
                     "observations or control, or fix parameters");
  }
  CheckDatum(net, valid, out);
}

}  // namespace

namespace internal {

void CollectNetworkProblems(const Network& network, CheckScope scope, const SkipItems* skip,
                            std::vector<Problem>* problems) {
  Problems out(problems);
  CheckFields(network, Skipper{skip}, &out);
  if (scope == CheckScope::kAll) CheckGeometry(network, &out);
}

}  // namespace internal

Status ValidateNetwork(const Network& network, const std::string& source_name) {
  std::vector<Problem> problems;
  internal::CollectNetworkProblems(network, internal::CheckScope::kAll, nullptr, &problems);
  if (problems.empty()) return Status::Ok();
  return Error{internal::FormatProblems(problems, source_name)};
}

}  // namespace sepadj
