#include "daemon/config/scene_from_cell.h"

namespace sepadj::config {

Result<MovingScene> SceneFromCell(const CellConfig& cell) {
  Eigen::Vector3d mean_center = Eigen::Vector3d::Zero();
  for (const CameraConfig& c : cell.cameras) mean_center += c.camera.cam_from_world.Center();
  if (!cell.cameras.empty()) mean_center /= static_cast<double>(cell.cameras.size());
  auto facing = [&](const Eigen::Vector3d& xyz) -> Eigen::Vector3d {
    const Eigen::Vector3d d = mean_center - xyz;
    return d.norm() > 0 ? Eigen::Vector3d(d.normalized()) : Eigen::Vector3d::UnitZ();
  };
  std::vector<MovingTarget> targets;
  targets.reserve(cell.control.size() + cell.targets.size());
  for (const ControlTarget& c : cell.control) {
    targets.push_back({c.id, c.xyz, facing(c.xyz), cell.control_diameter, false});
  }
  for (const PartTarget& p : cell.targets) {
    targets.push_back({p.id, p.xyz, facing(p.xyz), cell.targets_diameter, true});
  }
  Result<MovingScene> scene = MovingScene::Create(std::move(targets), cell.scene.motion);
  if (!scene.ok()) return Error{cell.source + ": " + scene.error().message};
  return scene;
}

RenderOptions SceneRenderOptions(const SceneConfig& scene) {
  RenderOptions o;
  o.format = scene.pixel_format == "Mono16" ? PixelFormat::kMono16 : PixelFormat::kMono8;
  o.bit_depth = scene.bit_depth;
  o.psf_sigma_px = scene.psf_sigma_px;
  o.background_e = scene.background_e;
  o.read_noise_e = scene.read_noise_e;
  o.full_well_e = scene.full_well_e;
  o.shot_noise = true;
  return o;
}

}  // namespace sepadj::config
