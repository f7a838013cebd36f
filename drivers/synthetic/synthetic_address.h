// The synthetic camera by address, for a quick look without a cell file
// (`sepadj record --camera synthetic:...`, drivers/registry):
//
//   synthetic:[ID][?width=W&height=H&targets=N&rate=HZ&seed=S&frames=F&fast=1]
//
// A camera at the origin looking along +z (OpenCV model, focal length =
// width, no distortion) at N 10 mm targets on a 1000 mm distant grid that
// turns about the optical axis at 5 deg/s (a MovingScene whose every
// target is on the part), rendered as the synthetic source does. Defaults:
// id "synthetic", 640 x 480, 20 targets, 30 Hz, seed 1, unlimited frames,
// real time (fast=1: as fast as possible). The cell's synthetic cameras
// (daemon/config/synthetic_cell.h) render the cell's own scene instead.
#pragma once

#include <memory>
#include <string>

#include "core/common/result.h"
#include "drivers/frame_source.h"
#include "drivers/synthetic/synthetic_source.h"

namespace sepadj::drivers {

// Errors name the address and the bad item.
Result<SyntheticOptions> ParseSyntheticAddress(const std::string& address);
Result<std::unique_ptr<FrameSource>> CreateSyntheticSourceFromAddress(const std::string& address);

}  // namespace sepadj::drivers
