// The cameras of a cell as synthetic sources (drivers/synthetic/): one
// SyntheticOptions per camera of the cell, whatever its driver — the
// camera's calibration, image size and pose are what the renderer needs —
// all looking at the one MovingScene of SceneFromCell (scene_from_cell.h)
// and sharing the frame rate and start time, so their frames agree on
// sequence and timestamp per instant. For sepadjd's `driver: synthetic`
// cameras and `sepadj simulate --recording`.
//
// Per camera: seed = settings.seed of a synthetic camera, else its index
// + 1; frame rate = SyntheticCellOptions::frame_rate_hz if set, else the
// camera's settings.frame_rate_hz, else 30 Hz. Rendering from scene:
// (SceneRenderOptions, signal_e).
//
// Not real-time (allocation); used at start-up.
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "core/common/result.h"
#include "daemon/config/cell_config.h"
#include "drivers/synthetic/synthetic_source.h"

namespace sepadj::config {

struct SyntheticCellOptions {
  double frame_rate_hz = 0;  // 0: each camera's setting (default 30)
  bool real_time = true;
  int64_t frames = 0;         // per camera, 0: unlimited
  int64_t start_time_ns = 0;  // common timestamp of frame 0; 0: each source's Start()
};

std::vector<drivers::SyntheticOptions> SyntheticCameras(
    const CellConfig& cell, const std::shared_ptr<const MovingScene>& scene,
    const SyntheticCellOptions& options);

}  // namespace sepadj::config
