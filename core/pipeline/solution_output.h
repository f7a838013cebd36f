// A solved network as one frame's output: each point a TargetOutput (in
// the network's point order), the solver's figures, each camera's pose
// with its precision. Shared by the camera pipeline and the daemon's
// network-file bridge, so that both report a target the same way:
//   - measured (kTargetMeasured, xyz and covariance) only with >= 2 used
//     rays, not flagged and finite, from a solve that did at least one
//     iteration (one the time budget ended before that has only the
//     starting values); otherwise xyz and covariance are zero
//     and the flags say why (kTargetTooFewRays, kTargetIllConditioned) —
//     never a number pretending to be a measurement;
//   - a fixed control point is part of the datum: its control value, zero
//     covariance, kTargetControl without kTargetMeasured;
//   - rms_px over both coordinates of every used ray; kTargetOutlierRays
//     when one of its rays was flagged (MeasurementPipeline also sets it on
//     a target whose ray it withdrew as off the target).
// poses_changed is true when some camera's pose differs from the last
// frame's (and on the first frame).
//
// Reset() sizes everything (allocates); Fill() allocates nothing.
#pragma once

#include <vector>

#include "core/adjust/summary.h"
#include "core/geometry/rigid.h"
#include "core/network/network.h"
#include "core/pipeline/frame_output.h"

namespace sepadj {

class SolutionOutput {
 public:
  // For networks of `network`'s size; also sizes `frame`.
  void Reset(const Network& network, output::FrameOutput* frame);

  // Targets, solver figures (not the latency) and poses of `frame`.
  void Fill(const Network& network, const Solution& solution, output::FrameOutput* frame) noexcept;

 private:
  std::vector<double> residual_sq_;  // per point
  std::vector<unsigned char> point_outlier_;
  std::vector<int> ray_count_;  // used observations per point
  std::vector<Rigid3> last_poses_;
  bool have_poses_ = false;
};

}  // namespace sepadj
