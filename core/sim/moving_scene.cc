#include "core/sim/moving_scene.h"

#include <Eigen/Geometry>
#include <cmath>
#include <numbers>
#include <string>
#include <unordered_map>

namespace sepadj {

Result<MovingScene> MovingScene::Create(std::vector<MovingTarget> targets, PartMotion motion) {
  std::unordered_map<int64_t, std::size_t> index_of_id;
  for (std::size_t i = 0; i < targets.size(); ++i) {
    MovingTarget& t = targets[i];
    const std::string name =
        "scene: target " + std::to_string(t.id) + " (index " + std::to_string(i) + ")";
    if (auto [it, inserted] = index_of_id.emplace(t.id, i); !inserted) {
      return Error{name + ": duplicate id (also index " + std::to_string(it->second) + ")"};
    }
    if (!t.xyz.allFinite()) return Error{name + ": xyz is not finite"};
    if (!(t.diameter > 0) || !std::isfinite(t.diameter)) {
      return Error{name + ": diameter must be > 0, got " + std::to_string(t.diameter)};
    }
    const double n = t.normal.norm();
    if (!(n > 0) || !std::isfinite(n)) {
      return Error{name + ": normal must have a finite, non-zero length"};
    }
    t.normal /= n;
  }
  const double a = motion.axis.norm();
  if (!(a > 0) || !std::isfinite(a)) {
    return Error{"scene: motion.axis must have a finite, non-zero length"};
  }
  motion.axis /= a;
  if (!motion.center.allFinite()) return Error{"scene: motion.center is not finite"};
  if (!std::isfinite(motion.rotation_deg_per_s)) {
    return Error{"scene: motion.rotation_deg_per_s is not finite"};
  }
  if (!motion.oscillation_amplitude.allFinite()) {
    return Error{"scene: motion.oscillation_amplitude is not finite"};
  }
  if (!motion.oscillation_amplitude.isZero() &&
      !(motion.oscillation_period_s > 0 && std::isfinite(motion.oscillation_period_s))) {
    return Error{"scene: motion.oscillation_period_s must be > 0 when an amplitude is set, got " +
                 std::to_string(motion.oscillation_period_s)};
  }
  return MovingScene(std::move(targets), motion);
}

Rigid3 MovingScene::PartPose(double t) const noexcept {
  const PartMotion& m = motion_;
  const double angle_rad = m.rotation_deg_per_s * t * (std::numbers::pi / 180.0);
  Rigid3 pose;
  pose.rotation = Eigen::AngleAxisd(angle_rad, m.axis).toRotationMatrix();
  Eigen::Vector3d shift = Eigen::Vector3d::Zero();
  if (!m.oscillation_amplitude.isZero()) {
    shift = m.oscillation_amplitude * std::sin(2 * std::numbers::pi * t / m.oscillation_period_s);
  }
  pose.translation = m.center - pose.rotation * m.center + shift;
  return pose;
}

void MovingScene::TargetsAt(double t, std::vector<SceneTargetState>* out) const noexcept {
  const Rigid3 world_from_part = PartPose(t);
  out->resize(targets_.size());
  for (std::size_t i = 0; i < targets_.size(); ++i) {
    const MovingTarget& src = targets_[i];
    SceneTargetState& s = (*out)[i];
    s.id = src.id;
    s.diameter = src.diameter;
    s.on_part = src.on_part;
    if (src.on_part) {
      s.xyz = world_from_part * src.xyz;
      s.normal = world_from_part.rotation * src.normal;
    } else {
      s.xyz = src.xyz;
      s.normal = src.normal;
    }
  }
}

}  // namespace sepadj
