// Test support: a small rendered cell — four 640x480 cameras around six
// control targets on a fixture and twelve targets on a part that moves a
// little between frames — rendered by the target renderer with its ground
// truth, and (for the daemon's tests) written as a recording with a cell
// file that plays it. Shared by the pipeline, runner and daemon tests.
#pragma once

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

#include "core/network/network.h"
#include "core/pipeline/measurement_pipeline.h"
#include "core/sim/target_renderer.h"

namespace sepadj::testing {

// A camera at `center` looking at `target`: its x axis is up x z (so `up`
// points to the image's -y side); with up = -Z, x = z x Z.
inline Rigid3 LookAt(const Eigen::Vector3d& center, const Eigen::Vector3d& target,
                     const Eigen::Vector3d& up = Eigen::Vector3d::UnitZ()) {
  const Eigen::Vector3d z = (target - center).normalized();
  Eigen::Vector3d x = up.cross(z);
  if (x.norm() < 1e-6) x = Eigen::Vector3d::UnitX();
  x.normalize();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Matrix3d r;  // rows: camera axes in world
  r.row(0) = x;
  r.row(1) = y;
  r.row(2) = z;
  Rigid3 t;
  t.rotation = r;
  t.translation = -r * center;
  return t;
}

struct Cell {
  std::vector<Camera> cameras;        // true poses
  std::vector<CellTarget> targets;    // control exact; part targets at t = 0
  std::vector<Eigen::Vector3d> part;  // part targets in the part's frame
};

// The default: 640x480 cameras, 6 control + 4x3 part targets (tests).
// The benchmark's: 1024x1024 (1 MPix), f 1400 px, 6 control + 12x8 part
// targets, 40 mm apart (about 35 px in the images).
struct CellOptions {
  int width = 640, height = 480;
  double focal_px = 900;
  int part_columns = 4, part_rows = 3;
  double part_spacing_x = 80, part_spacing_y = 70;
};

// The benchmarks' cell (pipeline_benchmark, end_to_end_benchmark).
inline CellOptions BenchmarkCellOptions() {
  CellOptions o;
  o.width = 1024;
  o.height = 1024;
  o.focal_px = 1400;
  o.part_columns = 12;
  o.part_rows = 8;
  o.part_spacing_x = 40;
  o.part_spacing_y = 40;
  return o;
}

inline Cell MakeCell(const CellOptions& o = {}) {
  Cell cell;
  const Eigen::Vector3d centers[] = {
      {-900, -300, 1400}, {900, -300, 1400}, {300, 900, 1400}, {-300, -900, 1300}};
  for (int j = 0; j < 4; ++j) {
    Camera c;
    c.id = "cam" + std::to_string(j);
    c.width = o.width;
    c.height = o.height;
    c.intrinsics.model = CameraModel::kOpenCv;
    c.intrinsics[opencv_index::kFx] = o.focal_px;
    c.intrinsics[opencv_index::kFy] = o.focal_px;
    c.intrinsics[opencv_index::kCx] = (o.width - 1) / 2.0;
    c.intrinsics[opencv_index::kCy] = (o.height - 1) / 2.0;
    c.intrinsics[opencv_index::kK1] = -0.05;
    c.cam_from_world = LookAt(centers[j], Eigen::Vector3d(0, 0, 60));
    cell.cameras.push_back(c);
  }
  const Eigen::Vector3d control[] = {{-300, -250, 0}, {300, -250, 0}, {300, 250, 0},
                                     {-300, 250, 0},  {0, -250, 80},  {0, 250, 80}};
  for (int k = 0; k < 6; ++k) {
    cell.targets.push_back({1001 + k, control[k], true, Eigen::Vector3d::Zero()});
  }
  for (int a = 0; a < o.part_columns; ++a) {
    for (int b = 0; b < o.part_rows; ++b) {
      const Eigen::Vector3d p(o.part_spacing_x * (a - (o.part_columns - 1) / 2.0),
                              o.part_spacing_y * (b - (o.part_rows - 1) / 2.0),
                              60 + 15 * ((a + b) % 3));
      cell.part.push_back(p);
      cell.targets.push_back(
          {static_cast<int64_t>(cell.part.size()), p, false, Eigen::Vector3d::Zero()});
    }
  }
  return cell;
}

// The part at frame k: shifted 0.4 mm along x and turned 0.05 deg per frame.
inline Eigen::Vector3d PartPoint(const Eigen::Vector3d& p, int k) {
  const Eigen::AngleAxisd turn(0.05 * k * M_PI / 180.0, Eigen::Vector3d::UnitZ());
  return turn * p + Eigen::Vector3d(0.4 * k, 0, 0);
}

struct FrameSetImages {
  std::vector<RenderedFrame> frames;
  std::vector<Eigen::Vector3d> truth;  // per target, in the cell's order
};

// `hidden`: ids of targets left out of the images (covered in every
// camera); their truth is still given.
inline FrameSetImages RenderCell(const Cell& cell, int k, uint64_t seed,
                                 const std::vector<int64_t>& hidden = {}) {
  FrameSetImages out;
  RenderScene scene;
  for (size_t t = 0; t < cell.targets.size(); ++t) {
    const bool part = !cell.targets[t].control;
    const Eigen::Vector3d xyz = part ? PartPoint(cell.part[t - 6], k) : cell.targets[t].xyz;
    out.truth.push_back(xyz);
    if (std::find(hidden.begin(), hidden.end(), cell.targets[t].id) != hidden.end()) continue;
    SceneTarget st;
    st.id = cell.targets[t].id;
    st.disc.center_in_world = xyz;
    st.disc.normal_in_world = Eigen::Vector3d(0, 0, 1);
    st.disc.diameter = 10;
    st.signal_e = 2600;
    scene.targets.push_back(st);
  }
  RenderOptions ro;
  ro.psf_sigma_px = 0.8;
  ro.background_e = 200;
  for (size_t j = 0; j < cell.cameras.size(); ++j) {
    const Camera& c = cell.cameras[j];
    ro.seed = seed * 31 + j;
    auto r = sepadj::Render({c.intrinsics, c.cam_from_world, c.width, c.height}, scene, ro);
    if (!r.ok()) {
      std::fprintf(stderr, "render: %s\n", r.error().message.c_str());
      std::abort();
    }
    out.frames.push_back(std::move(r->frame));
  }
  return out;
}

}  // namespace sepadj::testing
