// MovingScene: the targets of a measurement cell and the rigid motion of
// the part that carries some of them — the world the synthetic camera
// (drivers/synthetic/) renders, and the ground truth of its recordings.
//
// Two kinds of targets: control targets on the fixture (fixed in the world,
// the datum) and part targets, fixed in the part's frame. The part frame is
// the world frame at t = 0, so a part target's `xyz` is its world position
// at t = 0. The part moves rigidly:
//
//   world_from_part(t) = Translate(a(t)) * RotateAbout(center, axis, w t)
//   a(t) = oscillation_amplitude * sin(2 pi t / oscillation_period_s)
//   RotateAbout(c, n, theta): x -> c + R(n, theta) (x - c)
//
// so  x_in_world(t) = R (x_in_part - center) + center + a(t)  and the normal
// of a part target turns with R. world_from_part(0) is the identity.
// Units: coordinates and diameters in the cell's unit (mm), angles in
// degrees, times in seconds.
//
// Immutable after Create(); safe to share between threads (const methods
// only). PartPose() and TargetsAt() are real-time safe: no allocation when
// `out` already has the capacity (size() targets), no lock, no system call.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "core/common/result.h"
#include "core/geometry/rigid.h"

namespace sepadj {

struct MovingTarget {
  int64_t id = 0;
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();      // world at t = 0 (part) or fixed (control)
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();  // any length > 0; stored unit
  double diameter = 10;                               // > 0, cell unit
  bool on_part = false;                               // false: control target on the fixture
};

struct PartMotion {
  Eigen::Vector3d center = Eigen::Vector3d::Zero();  // a point of the rotation axis, world
  Eigen::Vector3d axis = Eigen::Vector3d::UnitZ();   // any length > 0; stored unit
  double rotation_deg_per_s = 0;
  Eigen::Vector3d oscillation_amplitude = Eigen::Vector3d::Zero();  // cell unit
  double oscillation_period_s = 0;  // > 0 when the amplitude is not zero
};

// One target at one instant.
struct SceneTargetState {
  int64_t id = 0;
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();      // world
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();  // world, unit
  double diameter = 0;
  bool on_part = false;
};

class MovingScene {
 public:
  // Checks: unique ids, finite coordinates, diameters > 0, normals and the
  // axis of non-zero finite length, a finite rate, and a period > 0 when an
  // amplitude is set. The error names the target (by id and index).
  static Result<MovingScene> Create(std::vector<MovingTarget> targets, PartMotion motion);

  // world_from_part at time t (s).
  Rigid3 PartPose(double t) const noexcept;
  // Every target at time t, in the order given to Create(). `out` is
  // resized to size(); no allocation when its capacity suffices.
  void TargetsAt(double t, std::vector<SceneTargetState>* out) const noexcept;

  const std::vector<MovingTarget>& targets() const noexcept { return targets_; }
  const PartMotion& motion() const noexcept { return motion_; }
  std::size_t size() const noexcept { return targets_.size(); }

 private:
  MovingScene(std::vector<MovingTarget> targets, const PartMotion& motion)
      : targets_(std::move(targets)), motion_(motion) {}

  std::vector<MovingTarget> targets_;
  PartMotion motion_;
};

}  // namespace sepadj
