#include "core/geometry/rigid.h"

namespace sepadj {

Rigid3 TransformCamFromWorld(const Rigid3& cam_from_old, const Similarity3& new_from_old) {
  // x_old = S^-1 x_new = R_s^T (x_new - t_s) / s, so
  // x_cam = R x_old + t = (R R_s^T x_new - R R_s^T t_s) / s + t
  // and, scaled by s (same image): x_cam' = R R_s^T x_new + (s t - R R_s^T t_s).
  Rigid3 out;
  out.rotation = cam_from_old.rotation * new_from_old.rotation.transpose();
  out.translation =
      new_from_old.scale * cam_from_old.translation - out.rotation * new_from_old.translation;
  return out;
}

}  // namespace sepadj
