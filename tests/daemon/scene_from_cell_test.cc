// SceneFromCell: the cell's control and part targets become a MovingScene
// facing the cameras; the shipped demo cell is a scene every camera sees
// whole, with targets of detectable size, apart, and slow enough.
#include "daemon/config/scene_from_cell.h"

#include <gtest/gtest.h>

#include <algorithm>

#include "core/camera/imaged_disc.h"

namespace sepadj::config {
namespace {

TEST(SceneFromCell, TargetsFaceTheCamerasAndPartTargetsMove) {
  const std::string yaml =
      "system_id: t\n"
      "cameras:\n"
      "  - {id: a, driver: synthetic, pose: {center: [-1000, 0, -2000], omega_phi_kappa_deg: "
      "[0, 0, 0]},\n"
      "     calibration: {model: opencv, width: 640, height: 480,\n"
      "                   intrinsics: {fx: 800, fy: 800, cx: 319.5, cy: 239.5}}}\n"
      "  - {id: b, driver: synthetic, pose: {center: [1000, 0, -2000], omega_phi_kappa_deg: "
      "[0, 0, 0]},\n"
      "     calibration: {model: opencv, width: 640, height: 480,\n"
      "                   intrinsics: {fx: 800, fy: 800, cx: 319.5, cy: 239.5}}}\n"
      "control:\n"
      "  diameter: 12\n"
      "  points: [{id: 1, xyz: [0, 0, 0]}, {id: 2, xyz: [100, 0, 0]}, {id: 3, xyz: [0, 100, 0]}]\n"
      "targets: {diameter: 7, points: [{id: 5, xyz: [0, 0, 2000]}]}\n"
      "scene: {motion: {rotation_deg_per_s: 90, center: [0, 0, 0]}}\n";
  Result<CellConfig> cell = ParseCellConfig(yaml, "t.yaml", "/tmp");
  ASSERT_TRUE(cell.ok()) << cell.error().message;
  Result<MovingScene> scene = SceneFromCell(*cell);
  ASSERT_TRUE(scene.ok()) << scene.error().message;
  ASSERT_EQ(scene->size(), 4u);
  const std::vector<MovingTarget>& t = scene->targets();
  EXPECT_FALSE(t[0].on_part);
  EXPECT_DOUBLE_EQ(t[0].diameter, 12);
  EXPECT_TRUE(t[3].on_part);
  EXPECT_EQ(t[3].id, 5);
  EXPECT_DOUBLE_EQ(t[3].diameter, 7);
  // The mean camera centre is (0, 0, -2000).
  EXPECT_LT((t[0].normal - Eigen::Vector3d(0, 0, -1)).norm(), 1e-12);
  EXPECT_LT((t[1].normal - Eigen::Vector3d(-100, 0, -2000).normalized()).norm(), 1e-12);
  EXPECT_LT((t[3].normal - Eigen::Vector3d(0, 0, -1)).norm(), 1e-12);
  // 1 s at 90 deg/s about z: the part target on the axis stays.
  std::vector<SceneTargetState> at;
  scene->TargetsAt(1, &at);
  EXPECT_LT((at[3].xyz - Eigen::Vector3d(0, 0, 2000)).norm(), 1e-9);
  const RenderOptions r = SceneRenderOptions(cell->scene);
  EXPECT_EQ(r.format, PixelFormat::kMono8);
  EXPECT_DOUBLE_EQ(r.psf_sigma_px, 0.8);
}

// Over a full turn of the part (60 s), in every camera of config/demo.yaml:
// every target faces the camera and is imaged inside the frame, 6-20 px
// across, at least 4 px clear of every other target, moving less than 1 px
// per frame (30 Hz).
TEST(SceneFromCell, DemoCellIsSeenWholeByEveryCamera) {
  Result<CellConfig> cell = LoadCellConfig(std::string(SEPADJ_SOURCE_DIR) + "/config/demo.yaml");
  ASSERT_TRUE(cell.ok()) << cell.error().message;
  Result<MovingScene> scene = SceneFromCell(*cell);
  ASSERT_TRUE(scene.ok()) << scene.error().message;
  EXPECT_EQ(scene->size(), 30u);
  const double frame_s = 1.0 / 30;
  double min_d = 1e9, max_d = 0, min_gap = 1e9, max_step = 0, min_margin = 1e9;
  std::string closest;  // the pair of targets with the smallest gap
  std::vector<SceneTargetState> now, next;
  for (double t = 0; t < 60; t += 0.5) {
    scene->TargetsAt(t, &now);
    scene->TargetsAt(t + frame_s, &next);
    for (const CameraConfig& cc : cell->cameras) {
      const Camera& cam = cc.camera;
      std::vector<ImagedDisc> images;
      for (std::size_t i = 0; i < now.size(); ++i) {
        const SceneTargetState& s = now[i];
        ASSERT_GT((cam.cam_from_world.Center() - s.xyz).dot(s.normal), 0)
            << cc.id << " sees target " << s.id << " from behind at t " << t;
        const auto disc =
            ImageDisc(cam.intrinsics, cam.cam_from_world, {s.xyz, s.normal, s.diameter}, 256);
        const auto later = ImageDisc(cam.intrinsics, cam.cam_from_world,
                                     {next[i].xyz, next[i].normal, next[i].diameter}, 256);
        ASSERT_TRUE(disc && later) << cc.id << " target " << s.id;
        const Eigen::Vector2d uv = disc->projected_center_px;
        min_margin =
            std::min({min_margin, uv.x(), uv.y(), cam.width - 1 - uv.x(), cam.height - 1 - uv.y()});
        const double d = 2 * std::sqrt(disc->area_px2 / 3.14159265358979);
        min_d = std::min(min_d, d);
        max_d = std::max(max_d, d);
        max_step = std::max(max_step, (later->projected_center_px - uv).norm());
        images.push_back(*disc);
      }
      for (std::size_t i = 0; i < images.size(); ++i) {
        for (std::size_t j = i + 1; j < images.size(); ++j) {
          const double ri = std::sqrt(images[i].area_px2 / 3.14159265358979);
          const double rj = std::sqrt(images[j].area_px2 / 3.14159265358979);
          const double gap =
              (images[i].projected_center_px - images[j].projected_center_px).norm() - ri - rj;
          if (gap < min_gap) {
            min_gap = gap;
            closest = cc.id + ": targets " + std::to_string(now[i].id) + " and " +
                      std::to_string(now[j].id) + " at t " + std::to_string(t) + " s";
          }
        }
      }
    }
  }
  std::printf(
      "demo: diameters %.1f-%.1f px, min gap %.1f px, max step %.2f px/frame, "
      "min margin %.0f px\n",
      min_d, max_d, min_gap, max_step, min_margin);
  EXPECT_GE(min_d, 6);
  EXPECT_LE(max_d, 20);
  EXPECT_GE(min_gap, 4) << closest;
  EXPECT_LT(max_step, 1);
  EXPECT_GE(min_margin, 20);
}

}  // namespace
}  // namespace sepadj::config
