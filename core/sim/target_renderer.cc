#include "core/sim/target_renderer.h"

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <string>

#include "core/sim/rng.h"

namespace sepadj {
namespace {

// Beyond 6 sigma of blur (plus the half pixel) the kernel is below 1e-9.
constexpr double kKernelReachSigmas = 6.0;
constexpr int kTruthRimPoints = 1024;

double Phi(double x) { return 0.5 * std::erfc(-x * std::numbers::sqrt2 / 2); }
double PhiDensity(double x) { return std::exp(-0.5 * x * x) / std::sqrt(2 * std::numbers::pi); }

// g(s): a unit pixel box convolved with the 1-D Gaussian of std dev sigma.
double PixelKernel(double s, double sigma) {
  return Phi((s + 0.5) / sigma) - Phi((s - 0.5) / sigma);
}

// Psi(u) = integral of Phi(u / sigma) du.
double PhiPrimitive(double u, double sigma) {
  return u * Phi(u / sigma) + sigma * PhiDensity(u / sigma);
}
// G(s) = integral_{-inf}^{s} g.
double PixelKernelPrimitive(double s, double sigma) {
  return PhiPrimitive(s + 0.5, sigma) - PhiPrimitive(s - 0.5, sigma);
}

std::string Num(double x) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%g", x);
  return buffer;
}

// Sutherland-Hodgman against one half-plane: keeps (p - point) . normal <= 0.
std::vector<Eigen::Vector2d> ClipPolygon(const std::vector<Eigen::Vector2d>& polygon,
                                         const ImageHalfPlane& plane) {
  std::vector<Eigen::Vector2d> out;
  const Eigen::Vector2d n = plane.normal_px.normalized();
  const size_t count = polygon.size();
  for (size_t i = 0; i < count; ++i) {
    const Eigen::Vector2d& a = polygon[i];
    const Eigen::Vector2d& b = polygon[(i + 1) % count];
    const double da = (a - plane.point_px).dot(n), db = (b - plane.point_px).dot(n);
    if (da <= 0) out.push_back(a);
    if ((da < 0 && db > 0) || (da > 0 && db < 0)) out.push_back(a + (b - a) * (da / (da - db)));
  }
  return out;
}

double Perimeter(const std::vector<Eigen::Vector2d>& polygon) {
  double length = 0;
  for (size_t i = 0; i < polygon.size(); ++i) {
    length += (polygon[(i + 1) % polygon.size()] - polygon[i]).norm();
  }
  return length;
}

int RimPointsFor(double perimeter_px, double max_edge_px) {
  return std::clamp(static_cast<int>(std::ceil(perimeter_px / max_edge_px)), 64, 1 << 16);
}

double NoiseE(const RenderOptions& o, double electrons) {
  const double q = 1.0 / o.DnPerE();  // one DN in e-
  return std::sqrt((o.shot_noise ? electrons : 0.0) + o.read_noise_e * o.read_noise_e +
                   q * q / 12.0);
}

}  // namespace

Status RenderOptions::Validate() const {
  auto bad = [](const std::string& what) { return Status(Error{"render options: " + what}); };
  if (format == PixelFormat::kMono8 && bit_depth != 8) {
    return bad("bit_depth " + std::to_string(bit_depth) + " with Mono8: must be 8");
  }
  if (format == PixelFormat::kMono16 && (bit_depth < 9 || bit_depth > 16)) {
    return bad("bit_depth " + std::to_string(bit_depth) + " with Mono16: must be 9..16");
  }
  if (!(psf_sigma_px >= 0.25 && psf_sigma_px <= 20)) {
    return bad("psf_sigma_px " + Num(psf_sigma_px) + ": must be in [0.25, 20] px");
  }
  if (!(background_e >= 0)) return bad("background_e " + Num(background_e) + ": must be >= 0");
  if (!background_gradient_e_per_px.allFinite()) return bad("background gradient not finite");
  if (!(read_noise_e >= 0)) return bad("read_noise_e " + Num(read_noise_e) + ": must be >= 0");
  if (!(full_well_e > 0)) return bad("full_well_e " + Num(full_well_e) + ": must be > 0");
  if (!(dn_per_e >= 0)) return bad("dn_per_e " + Num(dn_per_e) + ": must be >= 0");
  if (!(max_edge_px > 0 && max_edge_px <= 0.5)) {
    return bad("max_edge_px " + Num(max_edge_px) + ": must be in (0, 0.5]");
  }
  return Status::Ok();
}

double RenderOptions::DnPerE() const { return dn_per_e > 0 ? dn_per_e : MaxValue() / full_well_e; }

ImageView RenderedFrame::view() const {
  ImageView v;
  v.width = width;
  v.height = height;
  v.format = format;
  v.bit_depth = bit_depth;
  if (format == PixelFormat::kMono8) {
    v.data = reinterpret_cast<const std::byte*>(mono8.data());
    v.stride_bytes = width;
  } else {
    v.data = reinterpret_cast<const std::byte*>(mono16.data());
    v.stride_bytes = 2 * static_cast<std::ptrdiff_t>(width);
  }
  return v;
}

double AddBlurredPolygon(const std::vector<Eigen::Vector2d>& polygon, double psf_sigma_px,
                         double max_edge_px, double scale, int width, int height,
                         std::vector<double>* image) {
  BlurWorkspace workspace;
  return AddBlurredPolygon(polygon, psf_sigma_px, max_edge_px, scale, width, height, image->data(),
                           &workspace);
}

double AddBlurredPolygon(std::span<const Eigen::Vector2d> polygon, double psf_sigma_px,
                         double max_edge_px, double scale, int width, int height, double* image,
                         BlurWorkspace* workspace) {
  if (polygon.size() < 3) return 0;
  // Midpoints and dy of the subdivided edges.
  std::vector<Eigen::Vector3d>& pieces = workspace->pieces;
  pieces.clear();
  double shoelace = 0;
  Eigen::Vector2d lo = polygon[0], hi = polygon[0];
  for (size_t e = 0; e < polygon.size(); ++e) {
    const Eigen::Vector2d& a = polygon[e];
    const Eigen::Vector2d& b = polygon[(e + 1) % polygon.size()];
    shoelace +=
        (a - polygon[0]).x() * (b - polygon[0]).y() - (b - polygon[0]).x() * (a - polygon[0]).y();
    lo = lo.cwiseMin(a);
    hi = hi.cwiseMax(a);
    const int m = std::max(1, static_cast<int>(std::ceil((b - a).norm() / max_edge_px)));
    for (int k = 0; k < m; ++k) {
      const Eigen::Vector2d mid = a + (b - a) * ((k + 0.5) / m);
      pieces.emplace_back(mid.x(), mid.y(), (b.y() - a.y()) / m);
    }
  }
  if (shoelace == 0) return 0;
  const double sign = shoelace > 0 ? 1.0 : -1.0;
  const double reach = 0.5 + kKernelReachSigmas * psf_sigma_px;
  const int i0 = std::max(0, static_cast<int>(std::floor(lo.x() - reach)));
  const int i1 = std::min(width - 1, static_cast<int>(std::ceil(hi.x() + reach)));
  const int j0 = std::max(0, static_cast<int>(std::floor(lo.y() - reach)));
  const int j1 = std::min(height - 1, static_cast<int>(std::ceil(hi.y() + reach)));
  if (i0 > i1 || j0 > j1) return 0;
  const int wx = i1 - i0 + 1, wy = j1 - j0 + 1;
  const int n = static_cast<int>(pieces.size());
  workspace->gx.resize(static_cast<size_t>(n) * wx);
  workspace->gy.resize(static_cast<size_t>(n) * wy);
  workspace->window.resize(static_cast<size_t>(wx) * wy);
  Eigen::Map<Eigen::MatrixXd> gx(workspace->gx.data(), n, wx), gy(workspace->gy.data(), n, wy);
  Eigen::Map<Eigen::MatrixXd> window(workspace->window.data(), wx, wy);  // (column, row)
  for (int e = 0; e < n; ++e) {
    const Eigen::Vector3d& p = pieces[e];
    for (int c = 0; c < wx; ++c) {
      const double s = p.x() - (i0 + c);
      gx(e, c) = s > reach ? 1.0 : (s < -reach ? 0.0 : PixelKernelPrimitive(s, psf_sigma_px));
    }
    for (int r = 0; r < wy; ++r) {
      const double s = p.y() - (j0 + r);
      gy(e, r) = std::abs(s) > reach ? 0.0 : PixelKernel(s, psf_sigma_px) * p.z();
    }
  }
  window.noalias() = gx.transpose() * gy;
  window *= sign * scale;
  double peak = 0;
  for (int r = 0; r < wy; ++r) {
    double* row = image + static_cast<size_t>(j0 + r) * width;
    for (int c = 0; c < wx; ++c) {
      row[i0 + c] += window(c, r);
      peak = std::max(peak, window(c, r));
    }
  }
  return peak;
}

Result<Irradiance> RenderIrradiance(const RenderCamera& camera, const RenderScene& scene,
                                    const RenderOptions& o) {
  if (Status s = o.Validate(); !s.ok()) return Error{s.message()};
  if (camera.width < 1 || camera.height < 1 || camera.width > 20000 || camera.height > 20000) {
    return Error{"render: image size " + std::to_string(camera.width) + " x " +
                 std::to_string(camera.height) + ": must be 1..20000 px each"};
  }
  Irradiance out;
  out.width = camera.width;
  out.height = camera.height;
  out.electrons.resize(static_cast<size_t>(camera.width) * camera.height);
  const Eigen::Vector2d center((camera.width - 1) / 2.0, (camera.height - 1) / 2.0);
  for (int v = 0; v < camera.height; ++v) {
    for (int u = 0; u < camera.width; ++u) {
      const double b =
          o.background_e + o.background_gradient_e_per_px.dot(Eigen::Vector2d(u, v) - center);
      out.electrons[static_cast<size_t>(v) * camera.width + u] = std::max(0.0, b);
    }
  }
  const double reach = 0.5 + 3.0 * o.psf_sigma_px;
  const Eigen::Vector3d camera_center = camera.cam_from_world.Center();
  for (const SceneTarget& t : scene.targets) {
    if (!(t.signal_e > 0)) {
      return Error{"render: target " + std::to_string(t.id) + ": signal_e must be > 0"};
    }
    TargetTruth truth;
    truth.id = t.id;
    const std::optional<ImagedDisc> disc =
        (camera_center - t.disc.center_in_world).dot(t.disc.normal_in_world) > 0
            ? ImageDisc(camera.intrinsics, camera.cam_from_world, t.disc, kTruthRimPoints)
            : std::nullopt;
    if (disc) {
      truth.projected_center_px = disc->projected_center_px;
      truth.region_centroid_px = disc->region_centroid_px;
      truth.area_px2 = disc->area_px2;
      truth.diameter_px = 2 * std::sqrt(disc->area_px2 / std::numbers::pi);
      std::vector<Eigen::Vector2d> rim(64);
      bool imaged = ImageDiscRim(camera.intrinsics, camera.cam_from_world, t.disc, rim);
      if (imaged) {
        rim.resize(RimPointsFor(Perimeter(rim) * 1.01, o.max_edge_px));
        imaged = ImageDiscRim(camera.intrinsics, camera.cam_from_world, t.disc, rim);
      }
      if (imaged) {
        Eigen::Vector2d lo = rim[0], hi = rim[0];
        for (const Eigen::Vector2d& p : rim) {
          lo = lo.cwiseMin(p);
          hi = hi.cwiseMax(p);
        }
        truth.cut_by_border = lo.x() - reach < -0.5 || lo.y() - reach < -0.5 ||
                              hi.x() + reach > camera.width - 0.5 ||
                              hi.y() + reach > camera.height - 0.5;
        const bool inside = hi.x() > -0.5 && hi.y() > -0.5 && lo.x() < camera.width - 0.5 &&
                            lo.y() < camera.height - 0.5;
        if (t.occluder) {
          rim = ClipPolygon(rim, *t.occluder);
          const std::optional<RegionMoments> m = PolygonMoments(rim);
          truth.occluded = true;
          truth.occluded_fraction = m ? 1.0 - m->area / disc->area_px2 : 1.0;
        }
        if (inside && rim.size() >= 3) {
          truth.visible = true;
          truth.peak_signal_e = AddBlurredPolygon(rim, o.psf_sigma_px, o.max_edge_px, t.signal_e,
                                                  camera.width, camera.height, &out.electrons);
          const Eigen::Vector2d at = truth.region_centroid_px;
          const double b =
              std::max(0.0, o.background_e + o.background_gradient_e_per_px.dot(at - center));
          truth.peak_signal_dn = truth.peak_signal_e * o.DnPerE();
          truth.peak_snr = truth.peak_signal_e / NoiseE(o, b + truth.peak_signal_e);
          truth.saturated = b + truth.peak_signal_e >= o.full_well_e;
        }
      }
    }
    out.truth.push_back(truth);
  }
  for (const ImageBlob& b : scene.blobs) {
    const Eigen::Vector2d axis(std::cos(b.angle_rad), std::sin(b.angle_rad));
    const Eigen::Vector2d normal(-axis.y(), axis.x());
    // Ramanujan's perimeter of an ellipse, for the edge count.
    const double a = b.semi_major_px, c = b.semi_minor_px;
    const double perimeter =
        std::numbers::pi * (3 * (a + c) - std::sqrt((3 * a + c) * (a + 3 * c)));
    std::vector<Eigen::Vector2d> rim(RimPointsFor(perimeter, o.max_edge_px));
    for (size_t k = 0; k < rim.size(); ++k) {
      const double t =
          2 * std::numbers::pi * static_cast<double>(k) / static_cast<double>(rim.size());
      rim[k] = b.center_px + a * std::cos(t) * axis + c * std::sin(t) * normal;
    }
    AddBlurredPolygon(rim, o.psf_sigma_px, o.max_edge_px, b.signal_e, camera.width, camera.height,
                      &out.electrons);
  }
  return out;
}

RenderedFrame Expose(const Irradiance& irradiance, const RenderOptions& o, uint64_t seed) {
  RenderedFrame frame;
  frame.width = irradiance.width;
  frame.height = irradiance.height;
  frame.format = o.format;
  frame.bit_depth = o.bit_depth;
  const size_t count = irradiance.electrons.size();
  if (o.format == PixelFormat::kMono8) {
    frame.mono8.resize(count);
  } else {
    frame.mono16.resize(count);
  }
  Rng rng(seed);
  const double gain = o.DnPerE();
  const double max_value = o.MaxValue();
  for (size_t i = 0; i < count; ++i) {
    double e = irradiance.electrons[i];
    if (o.shot_noise) e = rng.Poisson(e);
    if (o.read_noise_e > 0) e += o.read_noise_e * rng.Normal();
    e = std::clamp(e, 0.0, o.full_well_e);
    const double dn = std::clamp(std::floor(e * gain + 0.5), 0.0, max_value);
    if (o.format == PixelFormat::kMono8) {
      frame.mono8[i] = static_cast<uint8_t>(dn);
    } else {
      frame.mono16[i] = static_cast<uint16_t>(dn);
    }
  }
  return frame;
}

Result<RenderedScene> Render(const RenderCamera& camera, const RenderScene& scene,
                             const RenderOptions& options) {
  Result<Irradiance> irradiance = RenderIrradiance(camera, scene, options);
  if (!irradiance.ok()) return irradiance.error();
  RenderedScene out;
  out.frame = Expose(*irradiance, options, options.seed);
  out.truth = std::move(irradiance->truth);
  return out;
}

}  // namespace sepadj

namespace sepadj {
namespace {

// Grid inset from the image edge, so that the border targets (centred on
// the edge) never touch the grid's.
constexpr double kFieldInsetPx = 20;
// Free pixels between a cell's edge and anything drawn in it.
constexpr double kCellMarginPx = 10;

Intrinsics FieldIntrinsics(const TargetFieldOptions& o, Rng* rng) {
  Intrinsics k;
  k.model = o.model;
  const double f = 1.1 * o.width;
  const double cx = (o.width - 1) / 2.0 + rng->Uniform(-5, 5);
  const double cy = (o.height - 1) / 2.0 + rng->Uniform(-5, 5);
  if (o.model == CameraModel::kOpenCv) {
    using namespace opencv_index;
    k[kFx] = f;
    k[kFy] = f * (1 + rng->Uniform(-1e-3, 1e-3));
    k[kCx] = cx;
    k[kCy] = cy;
    if (o.distortion) {
      k[kK1] = -0.08;
      k[kK2] = 0.02;
      k[kP1] = 1e-4;
      k[kP2] = -5e-5;
    }
  } else {
    using namespace photogrammetric_index;
    const double s = 0.005;
    k.pixel_size_mm = {s, s};
    k[kC] = f * s;
    k[kXp] = cx * s;
    k[kYp] = cy * s;
    if (o.distortion) {
      // About the same image displacement as the opencv set at this size.
      const double r2 = 0.25 * (o.width * s) * (o.width * s);
      k[kK1] = -0.016 / r2;
      k[kK2] = 0.004 / (r2 * r2);
      k[kP1] = 1e-5;
      k[kB1] = 5e-5;
    }
  }
  return k;
}

// A point `distance` along the ray through pixel `uv` (the camera model
// inverted by fixed-point iteration on Project).
std::optional<Eigen::Vector3d> PointAtPixel(const Intrinsics& k, const Eigen::Vector2d& uv,
                                            double focal_px, double distance) {
  Eigen::Vector2d xy = Eigen::Vector2d::Zero();
  for (int it = 0; it < 30; ++it) {
    const std::optional<Eigen::Vector2d> p = Project(k, Eigen::Vector3d(xy.x(), xy.y(), 1));
    if (!p) return std::nullopt;
    xy += (uv - *p) / focal_px;
  }
  return Eigen::Vector3d(xy.x(), xy.y(), 1) * distance;
}

}  // namespace

Status TargetFieldOptions::Validate() const {
  auto bad = [](const std::string& what) { return Status(Error{"target field: " + what}); };
  if (width < 64 || height < 64 || width > 20000 || height > 20000) {
    return bad("image size must be 64..20000 px each");
  }
  if (targets < 0 || targets > 100000) return bad("targets must be 0..100000");
  if (glints < 0 || elongated < 0 || crosses < 0 || occluded < 0 || border < 0) {
    return bad("distractor counts must be >= 0");
  }
  if (!(min_diameter_px >= 1 && max_diameter_px >= min_diameter_px && max_diameter_px <= 500)) {
    return bad("diameters must satisfy 1 <= min_diameter_px <= max_diameter_px <= 500");
  }
  if (!(max_tilt_deg >= 0 && max_tilt_deg <= 80)) return bad("max_tilt_deg must be 0..80");
  if (!(distance > 0)) return bad("distance must be > 0");
  if (!(signal_e > 0)) return bad("signal_e must be > 0");
  return Status::Ok();
}

Result<TargetField> MakeTargetField(const TargetFieldOptions& o) {
  if (Status s = o.Validate(); !s.ok()) return Error{s.message()};
  Rng rng(o.seed);
  TargetField field;
  field.camera.width = o.width;
  field.camera.height = o.height;
  field.camera.intrinsics = FieldIntrinsics(o, &rng);
  const double focal_px = 1.1 * o.width;
  const int cells = o.targets + o.glints + o.elongated + o.crosses + o.occluded;
  const double inner_w = o.width - 2 * kFieldInsetPx, inner_h = o.height - 2 * kFieldInsetPx;
  const int cols = std::max(1, static_cast<int>(std::ceil(std::sqrt(cells * inner_w / inner_h))));
  const int rows = std::max(1, (cells + cols - 1) / cols);
  const double cell_w = inner_w / cols, cell_h = inner_h / rows;
  // Half of the largest thing drawn in a cell: a target, or a 14 px bar.
  const double half_extent =
      std::max(o.max_diameter_px / 2, o.elongated + o.crosses > 0 ? 14.0 : 0.0);
  const double jitter_w = cell_w / 2 - half_extent - kCellMarginPx;
  const double jitter_h = cell_h / 2 - half_extent - kCellMarginPx;
  if (cells > 0 && (jitter_w < 0 || jitter_h < 0)) {
    return Error{"target field: " + std::to_string(cells) + " targets and distractors of up to " +
                 Num(2 * half_extent) + " px do not fit a " + std::to_string(o.width) + " x " +
                 std::to_string(o.height) + " image"};
  }
  std::vector<int> kinds;  // 0 target, 1 glint, 2 elongated, 3 cross, 4 occluded
  kinds.insert(kinds.end(), o.targets, 0);
  kinds.insert(kinds.end(), o.glints, 1);
  kinds.insert(kinds.end(), o.elongated, 2);
  kinds.insert(kinds.end(), o.crosses, 3);
  kinds.insert(kinds.end(), o.occluded, 4);
  rng.Shuffle(&kinds);
  auto make_target = [&](const Eigen::Vector2d& uv, int64_t id) -> std::optional<SceneTarget> {
    const std::optional<Eigen::Vector3d> x =
        PointAtPixel(field.camera.intrinsics, uv, focal_px, o.distance);
    if (!x) return std::nullopt;
    SceneTarget t;
    t.id = id;
    t.signal_e = o.signal_e;
    t.disc.center_in_world = *x;
    t.disc.diameter = rng.Uniform(o.min_diameter_px, o.max_diameter_px) * x->z() / focal_px;
    const Eigen::Vector3d toward = -x->normalized();
    const double az = rng.Normal(), ay = rng.Normal(), ax = rng.Normal();  // (rng.h)
    Eigen::Vector3d axis = toward.cross(Eigen::Vector3d(ax, ay, az));
    axis.normalize();
    const double tilt = rng.Uniform(0, o.max_tilt_deg) * std::numbers::pi / 180;
    t.disc.normal_in_world = Eigen::AngleAxisd(tilt, axis) * toward;
    return t;
  };
  std::vector<SceneTarget> occluded;
  int64_t next_id = 1;
  for (int cell = 0; cell < cells; ++cell) {
    const Eigen::Vector2d center(kFieldInsetPx + (cell % cols + 0.5) * cell_w,
                                 kFieldInsetPx + (cell / cols + 0.5) * cell_h);
    const double jv = rng.Uniform(-jitter_h, jitter_h);  // (v, u: rng.h)
    const double ju = rng.Uniform(-jitter_w, jitter_w);
    const Eigen::Vector2d uv = center + Eigen::Vector2d(ju, jv);
    const double angle = rng.Uniform(0, std::numbers::pi);
    switch (kinds[cell]) {
      case 0: {
        std::optional<SceneTarget> t = make_target(uv, next_id++);
        if (!t) return Error{"target field: a target could not be placed (camera model)"};
        field.scene.targets.push_back(*t);
        break;
      }
      case 1: {
        const double r = rng.Uniform(0.6, 0.9);
        field.scene.blobs.push_back({uv, r, r, 0, 30 * o.signal_e});
        break;
      }
      case 2:
        field.scene.blobs.push_back(
            {uv, rng.Uniform(9, 14), rng.Uniform(1.2, 2.0), angle, o.signal_e});
        break;
      case 3:
        for (const double a : {angle, angle + std::numbers::pi / 2}) {
          field.scene.blobs.push_back({uv, 12, 1.5, a, 0.5 * o.signal_e});
        }
        break;
      default: {
        std::optional<SceneTarget> t = make_target(uv, 0);
        if (!t) return Error{"target field: a target could not be placed (camera model)"};
        const double radius_px = t->disc.diameter * focal_px / o.distance / 2;
        const Eigen::Vector2d direction(std::cos(2 * angle), std::sin(2 * angle));
        t->occluder = ImageHalfPlane{uv + direction * rng.Uniform(0, 0.25) * radius_px, direction};
        occluded.push_back(*t);
        break;
      }
    }
  }
  field.target_count = static_cast<int>(field.scene.targets.size());
  for (SceneTarget& t : occluded) {
    t.id = next_id++;
    field.scene.targets.push_back(t);
  }
  for (int b = 0; b < o.border; ++b) {
    const int edge = static_cast<int>(rng.Below(4));
    const double along = rng.Uniform(0.1, 0.9);
    const double across = rng.Uniform(-0.25, 0.25) * o.max_diameter_px;
    Eigen::Vector2d uv;
    if (edge == 0) uv = {along * (o.width - 1), across};
    if (edge == 1) uv = {along * (o.width - 1), o.height - 1 + across};
    if (edge == 2) uv = {across, along * (o.height - 1)};
    if (edge == 3) uv = {o.width - 1 + across, along * (o.height - 1)};
    std::optional<SceneTarget> t = make_target(uv, next_id++);
    if (!t) return Error{"target field: a border target could not be placed (camera model)"};
    field.scene.targets.push_back(*t);
  }
  return field;
}

}  // namespace sepadj
