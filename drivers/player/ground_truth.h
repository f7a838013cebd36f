// Ground truth of a synthetic recording: what the scene really was at each
// recorded frame — the part's pose and every target's true coordinates —
// stored in the manifest's `ground_truth` field (docs/recording-format.md,
// "Ground truth") by `sepadj simulate --recording`, read back here to
// score a measurement against it.
//
// Frames are identified by the cameras' common sequence number (all
// cameras of a synthetic recording share sequence and timestamp per
// instant). Coordinates are in the cell's unit, world frame (the cell's);
// world_from_part as in core/sim/moving_scene.h. Not for the real-time
// path (allocation, file I/O).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "core/common/result.h"
#include "core/geometry/rigid.h"
#include "core/sim/moving_scene.h"

namespace sepadj::drivers {

inline constexpr const char* kGroundTruthFormat = "sepadj.ground_truth/1";

struct GroundTruthTarget {
  int64_t id = 0;
  bool on_part = false;  // false: a control target (never moves)
  double diameter = 0;
};

struct GroundTruthPoint {
  int64_t id = 0;
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();
};

struct GroundTruthFrame {
  uint64_t sequence = 0;
  double time_s = 0;  // scene time
  Rigid3 world_from_part;
  std::vector<GroundTruthPoint> points;  // every target, in `targets` order
  // The point of target `id`, or null.
  const GroundTruthPoint* Find(int64_t id) const;
};

struct GroundTruth {
  double frame_rate_hz = 0;
  std::vector<GroundTruthTarget> targets;
  std::vector<GroundTruthFrame> frames;  // increasing sequence
  // The frame of `sequence`, or null when it was not recorded.
  const GroundTruthFrame* FindSequence(uint64_t sequence) const;
};

// The truth of frames 0 .. frames - 1 of `scene` rendered at
// `frame_rate_hz` (frame k at t = k / rate, sequence k).
GroundTruth GroundTruthOfScene(const MovingScene& scene, double frame_rate_hz, uint64_t frames);

nlohmann::json GroundTruthToJson(const GroundTruth& truth);
// `where` prefixes messages ("DIR/manifest.json"); every error names the
// field: "...: ground_truth.frames[3].points[2].xyz: expected 3 numbers".
Result<GroundTruth> GroundTruthFromJson(const nlohmann::json& json, const std::string& where);

// Reads DIR/manifest.json's ground truth. A recording without one (a
// camera recording, ground_truth null) is an error saying so.
Result<GroundTruth> ReadGroundTruth(const std::string& recording_dir);

}  // namespace sepadj::drivers
