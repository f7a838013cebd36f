// Tests of core/network/validate.h on in-memory networks: the geometry
// checks and the datum rank test with its decoding into words.
#include "core/network/validate.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <limits>
#include <numbers>
#include <string>
#include <vector>

#include "core/camera/camera_model.h"

namespace sepadj {
namespace {

#define EXPECT_CONTAINS(text, part)                          \
  EXPECT_NE(std::string(text).find(part), std::string::npos) \
      << "expected to find\n  " << (part) << "\nin\n  " << (text)

Rigid3 LookAt(const Eigen::Vector3d& center, const Eigen::Vector3d& target) {
  const Eigen::Vector3d z = (target - center).normalized();
  const Eigen::Vector3d x = Eigen::Vector3d::UnitZ().cross(z).normalized();
  const Eigen::Vector3d y = z.cross(x);
  Rigid3 pose;
  pose.rotation.row(0) = x.transpose();
  pose.rotation.row(1) = y.transpose();
  pose.rotation.row(2) = z.transpose();
  pose.translation = -(pose.rotation * center);
  return pose;
}

void Reproject(Network* net) {
  for (Observation& o : net->observations) {
    const Camera& c = net->cameras[o.camera];
    const auto uv = Project(c.intrinsics, c.cam_from_world * net->points[o.point].xyz);
    ASSERT_TRUE(uv.has_value());
    o.uv = *uv;
  }
}

// Four opencv cameras on a circle of radius 3000 at height 800 looking at
// twelve points near the origin, every point seen by every camera.
Network MakeNetwork(int n_cameras = 4) {
  Network net;
  for (int k = 0; k < n_cameras; ++k) {
    Camera c;
    c.id = "cam" + std::to_string(k);
    c.width = 2048;
    c.height = 2048;
    c.intrinsics[opencv_index::kFx] = 2400;
    c.intrinsics[opencv_index::kFy] = 2400;
    c.intrinsics[opencv_index::kCx] = 1023.5;
    c.intrinsics[opencv_index::kCy] = 1023.5;
    const double a = 2.0 * std::numbers::pi * k / n_cameras;
    c.cam_from_world = LookAt(Eigen::Vector3d(3000 * std::cos(a), 3000 * std::sin(a), 800),
                              Eigen::Vector3d::Zero());
    net.cameras.push_back(c);
  }
  for (int i = 0; i < 12; ++i) {
    Point p;
    p.id = 100 + i;
    p.xyz = Eigen::Vector3d(-300 + 200 * (i % 4), -200 + 200 * ((i / 4) % 3),
                            50.0 * ((i * 7) % 5) - 100);
    net.points.push_back(p);
  }
  for (int k = 0; k < n_cameras; ++k) {
    for (int i = 0; i < 12; ++i) {
      Observation o;
      o.camera = k;
      o.point = i;
      net.observations.push_back(o);
    }
  }
  Reproject(&net);
  return net;
}

void MakeControl(Network* net, int i, const Eigen::Vector3d& xyz,
                 const Eigen::Vector3d& sigma = Eigen::Vector3d::Zero()) {
  Point& p = net->points[i];
  p.xyz = xyz;
  p.is_control = true;
  p.control.xyz = xyz;
  p.control.sigma = sigma;
}

std::string Validate(Network net) {
  Reproject(&net);
  const Status s = ValidateNetwork(net, "net.json");
  return s.ok() ? "" : s.message();
}

// --- Datum -------------------------------------------------------------------------

TEST(NetworkDatum, FreeNetworkIsValid) { EXPECT_EQ(Validate(MakeNetwork()), ""); }

TEST(NetworkDatum, OneFixedCameraLeavesTheScaleFree) {
  Network net = MakeNetwork();
  net.cameras[0].fixed = true;
  EXPECT_EQ(Validate(net),
            "net.json: datum: under-defined: the scale is free (about (3000, 0, 800)): one fixed "
            "camera alone leaves the scale free: fix a second camera or add control points");
}

TEST(NetworkDatum, TwoFixedCamerasDefineIt) {
  Network net = MakeNetwork();
  net.cameras[0].fixed = true;
  net.cameras[2].fixed = true;
  EXPECT_EQ(Validate(net), "");
}

TEST(NetworkDatum, OneControlPointFixesOnlyThePosition) {
  Network net = MakeNetwork();
  MakeControl(&net, 4, {10, 20, 30});
  EXPECT_EQ(Validate(net),
            "net.json: datum: under-defined: rotation about any axis through (10, 20, 30) is "
            "free; the scale is free (about (10, 20, 30)): one control point fixes only the "
            "position: add at least two more control points, not on one line with it, or fix "
            "cameras");
}

TEST(NetworkDatum, TwoControlPointsLeaveTheRotationAboutTheirLine) {
  Network net = MakeNetwork();
  MakeControl(&net, 0, {-300, 0, 0});
  MakeControl(&net, 1, {300, 0, 0});
  EXPECT_EQ(Validate(net),
            "net.json: datum: under-defined: rotation about the axis (1, 0, 0) through (0, 0, 0) "
            "is free: two control points leave the rotation about the line through them free: "
            "add a third control point off that line, or fix a camera");
}

TEST(NetworkDatum, CollinearControlPointsLeaveTheRotationAboutTheLine) {
  Network net = MakeNetwork();
  MakeControl(&net, 0, {-50, -100, 0});
  MakeControl(&net, 1, {100, 50, 0}, {0.01, 0.01, 0.01});  // weighted counts as well
  MakeControl(&net, 2, {250, 200, 0});
  EXPECT_EQ(Validate(net),
            "net.json: datum: under-defined: rotation about the axis (0.7071, 0.7071, 0) through "
            "(100, 50, 0) is free: all 3 control points lie on a line: add a control point off "
            "that line, or fix a camera");
}

TEST(NetworkDatum, ThreeNonCollinearControlPointsDefineIt) {
  Network net = MakeNetwork();
  MakeControl(&net, 0, {-300, -200, -100});
  MakeControl(&net, 5, {-100, 0, -100}, {0.01, 0.01, 0.02});
  MakeControl(&net, 10, {100, 200, 100});
  EXPECT_EQ(Validate(net), "");
}

TEST(NetworkDatum, OneFixedCameraAndOneControlPointDefineIt) {
  Network net = MakeNetwork();
  net.cameras[1].fixed = true;
  MakeControl(&net, 3, {300, -200, -50});
  EXPECT_EQ(Validate(net), "");
}

TEST(NetworkDatum, DisconnectedFreeNetworkIsAnError) {
  Network net = MakeNetwork();
  // cam0, cam1 see points 0-5; cam2, cam3 see points 6-11.
  std::erase_if(net.observations,
                [](const Observation& o) { return (o.camera < 2) != (o.point < 6); });
  EXPECT_CONTAINS(Validate(net),
                  "net.json: datum: under-defined: the free network falls apart into 2 parts that "
                  "share no point (cameras \"cam0\", \"cam1\" and 6 points; cameras \"cam2\", "
                  "\"cam3\" and 6 points)");
}

TEST(NetworkDatum, PartWithoutControlIsNamed) {
  Network net = MakeNetwork();
  std::erase_if(net.observations,
                [](const Observation& o) { return (o.camera < 2) != (o.point < 6); });
  MakeControl(&net, 0, {-300, -200, -100});
  MakeControl(&net, 1, {-100, -200, 0});
  MakeControl(&net, 5, {-100, 0, -100});
  const std::string m = Validate(net);
  EXPECT_CONTAINS(m,
                  "net.json: datum: under-defined: in the part of the network with cameras "
                  "\"cam2\", \"cam3\" and 6 points, translation is free in every direction; "
                  "rotation about any axis through");
  EXPECT_CONTAINS(m,
                  "is free; the scale is free: this part of the network has no control point "
                  "and no fixed camera");
  EXPECT_EQ(m.find("cam0"), std::string::npos) << m;  // the controlled part is fine
}

TEST(NetworkDatum, UnobservedControlPointDoesNotCount) {
  Network net = MakeNetwork();
  Point p;
  p.id = 999;
  p.is_control = true;
  net.points.push_back(p);
  EXPECT_CONTAINS(Validate(net),
                  "(points[12] (control point 999) is observed by no camera and so "
                  "fixes nothing)");
}

// --- Rays, cameras, behind, redundancy ------------------------------------------------

TEST(NetworkValidation, FullyFixedControlSeenByOneCameraIsFine) {
  Network net = MakeNetwork();
  MakeControl(&net, 0, {-300, -200, -100});
  MakeControl(&net, 5, {-100, 0, -100});
  MakeControl(&net, 10, {100, 200, 100});
  std::erase_if(net.observations,
                [](const Observation& o) { return o.point == 0 && o.camera != 0; });
  EXPECT_EQ(Validate(net), "");
}

TEST(NetworkValidation, WeightedControlSeenByOneCameraIsAnError) {
  Network net = MakeNetwork();
  MakeControl(&net, 0, {-300, -200, -100}, {0.1, 0.1, 0.1});
  MakeControl(&net, 5, {-100, 0, -100});
  MakeControl(&net, 10, {100, 200, 100});
  std::erase_if(net.observations,
                [](const Observation& o) { return o.point == 0 && o.camera != 3; });
  EXPECT_CONTAINS(Validate(net),
                  "net.json: points[0]: point 100 is seen by one camera only "
                  "(\"cam3\"): a point with adjusted coordinates must be seen by at "
                  "least two distinct cameras");
}

TEST(NetworkValidation, RepeatedObservationsByOneCameraCountOnce) {
  Network net = MakeNetwork();
  std::erase_if(net.observations,
                [](const Observation& o) { return o.point == 7 && o.camera != 1; });
  Observation again = net.observations[1 * 11 + 7];  // cam1 sees point 7 once more
  ASSERT_EQ(again.point, 7);
  net.observations.push_back(again);
  EXPECT_CONTAINS(Validate(net), "points[7]: point 107 is seen by one camera only (\"cam1\")");
}

TEST(NetworkValidation, UnobservedPointIsAnError) {
  Network net = MakeNetwork();
  std::erase_if(net.observations, [](const Observation& o) { return o.point == 2; });
  EXPECT_CONTAINS(Validate(net), "net.json: points[2]: point 102 is observed by no camera");
}

TEST(NetworkValidation, CameraSeeingFewerThanThreePointsIsAnError) {
  Network net = MakeNetwork();
  std::erase_if(net.observations,
                [](const Observation& o) { return o.camera == 3 && o.point > 1; });
  EXPECT_CONTAINS(Validate(net),
                  "net.json: cameras[3]: camera \"cam3\" sees 2 distinct points; a "
                  "camera with an adjusted pose must see at least 3");
  net.cameras[3].fixed = true;  // a fixed camera may see any number
  net.cameras[0].fixed = true;
  EXPECT_EQ(Validate(net), "");
}

TEST(NetworkValidation, PointBehindCameraNamesTheObservation) {
  Network net = MakeNetwork();
  Reproject(&net);
  // Turn cam2 around: every point is now behind it.
  net.cameras[2].cam_from_world.rotation =
      Eigen::Vector3d(-1, 1, -1).asDiagonal() * net.cameras[2].cam_from_world.rotation;
  net.cameras[2].cam_from_world.translation =
      Eigen::Vector3d(-1, 1, -1).asDiagonal() * net.cameras[2].cam_from_world.translation;
  const Status s = ValidateNetwork(net, "net.json");
  ASSERT_FALSE(s.ok());
  EXPECT_CONTAINS(s.message(), "12 problems in net.json:");
  EXPECT_CONTAINS(s.message(),
                  "net.json: observations[24]: point 100 is behind camera \"cam2\" at "
                  "the starting values (z = -");
  EXPECT_CONTAINS(s.message(), "check the pose of cameras[2]");
}

TEST(NetworkValidation, RedundancyMustBePositive) {
  Network net = MakeNetwork(2);
  net.points.resize(3);
  std::erase_if(net.observations, [](const Observation& o) { return o.point >= 3; });
  EXPECT_CONTAINS(Validate(net),
                  "net.json: the redundancy is -2 (12 scalar observations for 21 "
                  "adjusted parameters, +7 for a free network)");
}

// --- In-memory fields ---------------------------------------------------------------

TEST(NetworkValidation, IndicesOutOfRange) {
  Network net = MakeNetwork();
  net.observations[5].camera = 7;
  net.observations[6].point = -1;
  const Status s = ValidateNetwork(net, "mem");
  ASSERT_FALSE(s.ok());
  EXPECT_CONTAINS(s.message(),
                  "mem: observations[5].camera: camera index 7 is out of range (the "
                  "network has 4 cameras)");
  EXPECT_CONTAINS(s.message(), "mem: observations[6].point: point index -1 is out of range");
}

TEST(NetworkValidation, InMemoryFieldChecks) {
  Network net = MakeNetwork();
  net.cameras[0].cam_from_world.rotation *= 2.0;
  net.cameras[1].intrinsics.pixel_size_mm = {0.005, 0.005};
  net.cameras[2].adjust_intrinsics = {0, 12};
  net.cameras[3].id = "";
  net.points[1].xyz.x() = std::numeric_limits<double>::infinity();
  net.observations[0].sigma_px = {0.5, std::numeric_limits<double>::quiet_NaN()};
  const Status s = ValidateNetwork(net, "mem");
  ASSERT_FALSE(s.ok());
  const std::string& m = s.message();
  EXPECT_CONTAINS(m, "mem: cameras[0].pose: the rotation is not a rotation matrix");
  EXPECT_CONTAINS(m,
                  "mem: cameras[1].intrinsics.pixel_size_mm: the opencv model has no pixel size");
  EXPECT_CONTAINS(m,
                  "mem: cameras[2].adjust_intrinsics[1]: index 12 is not a parameter of the "
                  "opencv model (0..8: fx, fy, cx, cy, k1, k2, p1, p2, k3)");
  EXPECT_CONTAINS(m, "mem: cameras[3].id: must not be empty");
  EXPECT_CONTAINS(m, "mem: points[1].xyz[0]: must be a finite number (got inf)");
  EXPECT_CONTAINS(m, "mem: observations[0].sigma_px[1]: must be positive (got nan)");
}

TEST(NetworkValidation, EmptyNetwork) {
  const Status s = ValidateNetwork(Network{}, "mem");
  ASSERT_FALSE(s.ok());
  EXPECT_CONTAINS(s.message(), "mem: cameras: is empty");
  EXPECT_CONTAINS(s.message(), "mem: observations: is empty");
}

TEST(NetworkValidation, LongListsAreCapped) {
  std::vector<internal::Problem> problems(150, {"points[0]", "bad"});
  const std::string m = internal::FormatProblems(problems, "net.json");
  EXPECT_EQ(m.substr(0, m.find('\n')), "150 problems in net.json:");
  EXPECT_CONTAINS(m, "\n... and 50 more problems (not listed)");
  EXPECT_EQ(internal::FormatProblems({{"", "one"}}, ""), "network: one");
}

}  // namespace
}  // namespace sepadj
