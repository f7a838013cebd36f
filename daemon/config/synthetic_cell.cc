#include "daemon/config/synthetic_cell.h"

#include "daemon/config/scene_from_cell.h"

namespace sepadj::config {

std::vector<drivers::SyntheticOptions> SyntheticCameras(
    const CellConfig& cell, const std::shared_ptr<const MovingScene>& scene,
    const SyntheticCellOptions& options) {
  std::vector<drivers::SyntheticOptions> out;
  for (std::size_t i = 0; i < cell.cameras.size(); ++i) {
    const CameraConfig& c = cell.cameras[i];
    drivers::SyntheticOptions o;
    o.camera = c.camera;
    o.scene = scene;
    o.render = SceneRenderOptions(cell.scene);
    o.signal_e = cell.scene.signal_e;
    o.frame_rate_hz = options.frame_rate_hz > 0      ? options.frame_rate_hz
                      : c.settings.frame_rate_hz > 0 ? c.settings.frame_rate_hz
                                                     : 30.0;
    o.real_time = options.real_time;
    o.frames = options.frames;
    o.seed = c.driver == Driver::kSynthetic ? c.settings.seed : i + 1;
    o.start_time_ns = options.start_time_ns;
    out.push_back(std::move(o));
  }
  return out;
}

}  // namespace sepadj::config
