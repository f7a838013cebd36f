// The synthetic scene of a cell file: the MovingScene (core/sim/
// moving_scene.h) of its control targets (fixed, control.diameter) and its
// part targets (targets:, on the part, targets.diameter, moving as
// scene.motion says), and the RenderOptions of scene:'s rendering keys.
//
// Target normals: every target (control and part, at t = 0) faces the mean
// of the camera centres, so that every camera of a convergent cell sees it
// from the front; part targets' normals then turn with the part. A target
// at that mean point (no direction) faces +z.
//
// Not real-time (allocation); used at start-up and by `sepadj simulate`.
#pragma once

#include "core/common/result.h"
#include "core/sim/moving_scene.h"
#include "core/sim/target_renderer.h"
#include "daemon/config/cell_config.h"

namespace sepadj::config {

Result<MovingScene> SceneFromCell(const CellConfig& cell);

// scene:'s rendering as renderer options (format, bit depth, PSF,
// background, read noise, full well; shot noise on).
RenderOptions SceneRenderOptions(const SceneConfig& scene);

}  // namespace sepadj::config
