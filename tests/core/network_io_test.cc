// Tests of core/network/network_io.h: parsing and writing sepadj.network/1,
// writing sepadj.result/1, and the messages of every class of invalid input.
#include "core/network/network_io.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <Eigen/Geometry>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <numbers>
#include <random>
#include <set>
#include <string>
#include <vector>

#include "core/camera/camera_model.h"
#include "core/geometry/rotation.h"
#include "core/network/validate.h"

namespace sepadj {
namespace {

using nlohmann::json;

constexpr double kDeg = std::numbers::pi / 180.0;

// --- A valid network to start from ------------------------------------------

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

Intrinsics OpenCvIntrinsics() {
  Intrinsics k;
  k.model = CameraModel::kOpenCv;
  k[opencv_index::kFx] = 2400;
  k[opencv_index::kFy] = 2401;
  k[opencv_index::kCx] = 1023.5;
  k[opencv_index::kCy] = 1022.5;
  k[opencv_index::kK1] = -0.05;
  return k;
}

Intrinsics PhotogrammetricIntrinsics() {
  Intrinsics k;
  k.model = CameraModel::kPhotogrammetric;
  k.pixel_size_mm = {0.0055, 0.0056};
  k[photogrammetric_index::kC] = 13.2;
  k[photogrammetric_index::kXp] = 5.63;
  k[photogrammetric_index::kYp] = 5.70;
  k[photogrammetric_index::kK1] = 1e-4;
  k[photogrammetric_index::kB1] = 2e-5;
  return k;
}

void Reproject(Network* net) {
  for (Observation& o : net->observations) {
    const Camera& c = net->cameras[o.camera];
    const auto uv = Project(c.intrinsics, c.cam_from_world * net->points[o.point].xyz);
    ASSERT_TRUE(uv.has_value());
    o.uv = *uv;
  }
}

// Four cameras on a circle looking at twelve points near the origin, each
// point seen by every camera: a valid free network.
Network MakeNetwork(CameraModel model = CameraModel::kOpenCv, int n_cameras = 4) {
  Network net;
  for (int k = 0; k < n_cameras; ++k) {
    Camera c;
    c.id = "cam" + std::to_string(k);
    c.width = 2048;
    c.height = 2048;
    c.intrinsics = model == CameraModel::kOpenCv ? OpenCvIntrinsics() : PhotogrammetricIntrinsics();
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
      o.sigma_px = {0.5, 0.5};
      net.observations.push_back(o);
    }
  }
  Reproject(&net);
  return net;
}

std::string ErrorOf(const Result<Network>& r) { return r.ok() ? "" : r.error().message; }

// The error of parsing `j`, which must fail.
std::string ParseError(const json& j) {
  const Result<Network> r = NetworkFromJson(j, "net.json");
  EXPECT_FALSE(r.ok());
  return ErrorOf(r);
}

#define EXPECT_CONTAINS(text, part)                          \
  EXPECT_NE(std::string(text).find(part), std::string::npos) \
      << "expected to find\n  " << (part) << "\nin\n  " << (text)

#define EXPECT_NOT_CONTAINS(text, part)                      \
  EXPECT_EQ(std::string(text).find(part), std::string::npos) \
      << "did not expect\n  " << (part) << "\nin\n  " << (text)

void ExpectSameNetwork(const Network& a, const Network& b) {
  ASSERT_EQ(a.cameras.size(), b.cameras.size());
  for (size_t i = 0; i < a.cameras.size(); ++i) {
    SCOPED_TRACE("camera " + std::to_string(i));
    const Camera &ca = a.cameras[i], &cb = b.cameras[i];
    EXPECT_EQ(ca.id, cb.id);
    EXPECT_EQ(ca.width, cb.width);
    EXPECT_EQ(ca.height, cb.height);
    EXPECT_EQ(ca.intrinsics.model, cb.intrinsics.model);
    EXPECT_EQ(ca.intrinsics.values, cb.intrinsics.values);
    EXPECT_EQ(ca.intrinsics.pixel_size_mm, cb.intrinsics.pixel_size_mm);
    EXPECT_LT((ca.cam_from_world.rotation - cb.cam_from_world.rotation).cwiseAbs().maxCoeff(),
              1e-15);
    EXPECT_EQ(ca.cam_from_world.translation, cb.cam_from_world.translation);
    EXPECT_EQ(ca.fixed, cb.fixed);
    EXPECT_EQ(ca.adjust_intrinsics, cb.adjust_intrinsics);
    EXPECT_EQ(ca.intrinsics_group, cb.intrinsics_group);
  }
  ASSERT_EQ(a.points.size(), b.points.size());
  for (size_t i = 0; i < a.points.size(); ++i) {
    SCOPED_TRACE("point " + std::to_string(i));
    EXPECT_EQ(a.points[i].id, b.points[i].id);
    EXPECT_EQ(a.points[i].xyz, b.points[i].xyz);
    EXPECT_EQ(a.points[i].is_control, b.points[i].is_control);
    EXPECT_EQ(a.points[i].control.xyz, b.points[i].control.xyz);
    EXPECT_EQ(a.points[i].control.sigma, b.points[i].control.sigma);
  }
  ASSERT_EQ(a.observations.size(), b.observations.size());
  for (size_t i = 0; i < a.observations.size(); ++i) {
    SCOPED_TRACE("observation " + std::to_string(i));
    EXPECT_EQ(a.observations[i].camera, b.observations[i].camera);
    EXPECT_EQ(a.observations[i].point, b.observations[i].point);
    EXPECT_EQ(a.observations[i].uv, b.observations[i].uv);
    EXPECT_EQ(a.observations[i].sigma_px, b.observations[i].sigma_px);
  }
  EXPECT_EQ(a.meta, b.meta);
}

std::string Fixture(const std::string& name) {
  return std::string(SEPADJ_SOURCE_DIR) + "/tests/fixtures/networks/" + name;
}

std::string TempPath(const std::string& name) {
  return (std::filesystem::temp_directory_path() /
          ("sepadj_network_io_test_" + std::to_string(::getpid()) + "_" + name))
      .string();
}

void WriteText(const std::string& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary);
  out << text;
}

// A richer network: groups, self-calibration, per-axis sigma, control, meta.
Network MakeRichNetwork(CameraModel model) {
  Network net = MakeNetwork(model);
  const auto k1 = IntrinsicIndex(model, "k1").value();
  const auto first = IntrinsicIndex(model, model == CameraModel::kOpenCv ? "fx" : "c_mm").value();
  net.cameras[0].intrinsics_group = "body1";
  net.cameras[1].intrinsics_group = "body1";
  net.cameras[0].adjust_intrinsics = {first, k1};
  net.cameras[1].adjust_intrinsics = {first, k1};
  net.cameras[2].fixed = true;
  net.cameras[3].adjust_intrinsics = {k1};
  net.points[0].is_control = true;
  net.points[0].control.xyz = net.points[0].xyz;
  net.points[0].control.sigma = {0.01, 0.02, 0};
  net.points[5].is_control = true;
  net.points[5].control.xyz = net.points[5].xyz;
  net.observations[3].sigma_px = {0.25, 0.75};
  net.observations[4].sigma_px = {2, 2};
  net.meta = json::parse(R"({"provenance": {"tool": "test", "run": [1, 2.5, null]}, "note": "é"})");
  return net;
}

// --- Round trips ----------------------------------------------------------------

TEST(NetworkIo, RoundTripOpenCv) {
  const Network net = MakeRichNetwork(CameraModel::kOpenCv);
  const Result<Network> back = NetworkFromJson(NetworkToJson(net), "memory");
  ASSERT_TRUE(back.ok()) << ErrorOf(back);
  ExpectSameNetwork(net, *back);
}

TEST(NetworkIo, RoundTripPhotogrammetric) {
  const Network net = MakeRichNetwork(CameraModel::kPhotogrammetric);
  const Result<Network> back = NetworkFromJson(NetworkToJson(net), "memory");
  ASSERT_TRUE(back.ok()) << ErrorOf(back);
  ExpectSameNetwork(net, *back);
}

TEST(NetworkIo, RoundTripThroughFile) {
  const Network net = MakeRichNetwork(CameraModel::kPhotogrammetric);
  const std::string path = TempPath("roundtrip.json");
  ASSERT_TRUE(WriteNetworkFile(path, net).ok());
  EXPECT_FALSE(std::filesystem::exists(path + ".tmp"));
  const Result<Network> back = ReadNetworkFile(path);
  ASSERT_TRUE(back.ok()) << ErrorOf(back);
  ExpectSameNetwork(net, *back);
  // Written again, the document is the same (rotation vectors to round-off).
  json a = NetworkToJson(net), b = NetworkToJson(*back);
  for (json* j : {&a, &b}) {
    for (json& c : (*j)["cameras"]) c["pose"].erase("rotation_vector");
  }
  EXPECT_EQ(a, b);
  std::filesystem::remove(path);
}

TEST(NetworkIo, WriterUsesRotationVectorAndAllIntrinsicsKeys) {
  const json j = NetworkToJson(MakeNetwork(CameraModel::kPhotogrammetric));
  EXPECT_EQ(j["format"], "sepadj.network/1");
  const json& pose = j["cameras"][0]["pose"];
  EXPECT_EQ(pose.size(), 2u);
  EXPECT_TRUE(pose.contains("rotation_vector"));
  EXPECT_TRUE(pose.contains("translation"));
  std::set<std::string> keys;
  for (const auto& [key, value] : j["cameras"][0]["intrinsics"].items()) keys.insert(key);
  EXPECT_EQ(keys, (std::set<std::string>{"pixel_size_mm", "c_mm", "xp_mm", "yp_mm", "k1", "k2",
                                         "k3", "p1", "p2", "b1", "b2"}));
  EXPECT_FALSE(j.contains("meta"));  // null meta is not written
  EXPECT_TRUE(j["observations"][0]["sigma_px"].is_number());
}

TEST(NetworkIo, WriteNetworkRefusesNonFinite) {
  Network net = MakeNetwork();
  net.points[2].xyz.y() = std::numeric_limits<double>::quiet_NaN();
  const std::string path = TempPath("nan.json");
  const Status s = WriteNetworkFile(path, net);
  ASSERT_FALSE(s.ok());
  EXPECT_CONTAINS(s.message(), "points[2].xyz[1]");
  EXPECT_FALSE(std::filesystem::exists(path));
}

// --- The spec's example -----------------------------------------------------------

TEST(NetworkIo, SpecExampleParsesAndFailsOnlyOnGeometry) {
  // The spec's example is a format illustration: one camera seeing one point.
  // Its structure must be accepted; what is rejected is the geometry.
  const Result<Network> r = ReadNetworkFile(Fixture("spec_example.json"));
  ASSERT_FALSE(r.ok());
  const std::string m = r.error().message;
  EXPECT_CONTAINS(m, "spec_example.json: points[1]: point 7 is seen by one camera only (\"cam0\")");
  EXPECT_CONTAINS(m, "spec_example.json: points[0]: point 1001 is observed by no camera");
  EXPECT_CONTAINS(m, "cameras[0]: camera \"cam0\" sees 1 distinct point;");
  EXPECT_NOT_CONTAINS(m, "unknown");
  EXPECT_NOT_CONTAINS(m, "expected");
  EXPECT_NOT_CONTAINS(m, "missing");
}

TEST(NetworkIo, SpecExampleCompletedReadsValues) {
  const Result<Network> r = ReadNetworkFile(Fixture("spec_example_complete.json"));
  ASSERT_TRUE(r.ok()) << ErrorOf(r);
  const Network& net = *r;
  ASSERT_EQ(net.cameras.size(), 2u);
  const Camera& cam0 = net.cameras[0];
  EXPECT_EQ(cam0.id, "cam0");
  EXPECT_EQ(cam0.width, 2048);
  EXPECT_EQ(cam0.intrinsics.model, CameraModel::kOpenCv);
  EXPECT_EQ(cam0.intrinsics[opencv_index::kFx], 2400);
  EXPECT_EQ(cam0.intrinsics[opencv_index::kCy], 1023.5);
  EXPECT_EQ(cam0.intrinsics[opencv_index::kK3], 0);  // optional, default 0
  EXPECT_TRUE(cam0.cam_from_world.rotation.isIdentity(0));
  EXPECT_EQ(cam0.cam_from_world.translation, Eigen::Vector3d(0, 0, 3000));
  EXPECT_FALSE(cam0.fixed);
  const Camera& cam1 = net.cameras[1];
  EXPECT_EQ(cam1.intrinsics.model, CameraModel::kPhotogrammetric);
  EXPECT_EQ(cam1.intrinsics.pixel_size_mm, Eigen::Vector2d(0.0055, 0.0055));
  EXPECT_EQ(cam1.intrinsics[photogrammetric_index::kC], 12.5);
  EXPECT_EQ(cam1.intrinsics[photogrammetric_index::kK1], 1e-4);
  EXPECT_EQ(cam1.adjust_intrinsics,
            (std::vector<int>{photogrammetric_index::kC, photogrammetric_index::kK1}));
  // omega = 180 deg: M = Rx(180) = diag(1,-1,-1), so R = I; t = -R X0.
  EXPECT_LT((cam1.cam_from_world.rotation - Eigen::Matrix3d::Identity()).norm(), 1e-15);
  EXPECT_LT((cam1.cam_from_world.translation - Eigen::Vector3d(-300, 0, 3000)).norm(), 1e-12);
  ASSERT_EQ(net.points.size(), 6u);
  EXPECT_EQ(net.points[0].id, 1001);
  EXPECT_TRUE(net.points[0].is_control);
  EXPECT_EQ(net.points[0].control.sigma, Eigen::Vector3d(0.01, 0.01, 0.01));
  EXPECT_EQ(net.points[0].control.xyz, net.points[0].xyz);
  EXPECT_FALSE(net.points[1].is_control);
  EXPECT_EQ(net.points[1].xyz, Eigen::Vector3d(102.1, -33.0, 250.4));
  EXPECT_TRUE(net.points[2].control.AllFixed());
  ASSERT_EQ(net.observations.size(), 12u);
  EXPECT_EQ(net.observations[0].camera, 0);
  EXPECT_EQ(net.observations[0].point, 0);
  EXPECT_EQ(net.observations[0].sigma_px, Eigen::Vector2d(0.05, 0.05));
  EXPECT_EQ(net.observations[1].camera, 1);
  EXPECT_EQ(net.observations[1].sigma_px, Eigen::Vector2d(0.05, 0.08));
  EXPECT_EQ(net.meta["operator"]["name"], "test");
}

TEST(NetworkIo, SigmaPxDefaultsToOne) {
  json j = NetworkToJson(MakeNetwork());
  j["observations"][0].erase("sigma_px");
  const Result<Network> r = NetworkFromJson(j, "net.json");
  ASSERT_TRUE(r.ok()) << ErrorOf(r);
  EXPECT_EQ(r->observations[0].sigma_px, Eigen::Vector2d(1, 1));
}

// --- Poses ---------------------------------------------------------------------------

// M of the spec, written out from its three matrices (independent of rotation.cc).
Eigen::Matrix3d SpecM(double w, double p, double k) {
  Eigen::Matrix3d rx, ry, rz;
  rx << 1, 0, 0, 0, std::cos(w), std::sin(w), 0, -std::sin(w), std::cos(w);
  ry << std::cos(p), 0, -std::sin(p), 0, 1, 0, std::sin(p), 0, std::cos(p);
  rz << std::cos(k), std::sin(k), 0, -std::sin(k), std::cos(k), 0, 0, 0, 1;
  return rz * ry * rx;
}

TEST(NetworkIo, OmegaPhiKappaPoseFollowsSpec) {
  const json pose = {{"center", {100.0, -200.0, 1500.0}},
                     {"omega_phi_kappa_deg", {10.0, -20.0, 30.0}}};
  const Result<Rigid3> r = PoseFromJson(pose, "net.json");
  ASSERT_TRUE(r.ok()) << r.error().message;
  const Eigen::Matrix3d m = SpecM(10 * kDeg, -20 * kDeg, 30 * kDeg);
  const Eigen::Matrix3d expected = Eigen::Vector3d(1, -1, -1).asDiagonal() * m;
  EXPECT_LT((r->rotation - expected).cwiseAbs().maxCoeff(), 1e-15);
  EXPECT_LT((r->translation + expected * Eigen::Vector3d(100, -200, 1500)).norm(), 1e-12);
  EXPECT_LT((r->Center() - Eigen::Vector3d(100, -200, 1500)).norm(), 1e-12);
}

TEST(NetworkIo, PoseFormsGiveTheSameRotationAndTranslation) {
  std::mt19937 rng(20240611);
  std::uniform_real_distribution<double> angle(-2.5, 2.5), coordinate(-5000, 5000);
  for (int trial = 0; trial < 200; ++trial) {
    const Eigen::Vector3d rv(angle(rng), angle(rng), angle(rng));
    Rigid3 pose;
    pose.rotation = RotationFromVector(rv);
    pose.translation = Eigen::Vector3d(coordinate(rng), coordinate(rng), coordinate(rng));
    const json all = PoseToJson(pose);
    ASSERT_EQ(all.size(), 4u);
    const json opencv = {{"rotation_vector", all["rotation_vector"]},
                         {"translation", all["translation"]}};
    const json photo = {{"center", all["center"]},
                        {"omega_phi_kappa_deg", all["omega_phi_kappa_deg"]}};
    const Result<Rigid3> a = PoseFromJson(opencv, "a");
    const Result<Rigid3> b = PoseFromJson(photo, "b");
    ASSERT_TRUE(a.ok() && b.ok());
    const double scale = pose.translation.norm();
    EXPECT_LT((a->rotation - pose.rotation).cwiseAbs().maxCoeff(), 1e-12) << trial;
    EXPECT_LT((b->rotation - pose.rotation).cwiseAbs().maxCoeff(), 1e-12) << trial;
    EXPECT_LT((a->translation - pose.translation).cwiseAbs().maxCoeff(), 1e-12 * scale) << trial;
    EXPECT_LT((b->translation - pose.translation).cwiseAbs().maxCoeff(), 1e-12 * scale) << trial;
  }
}

TEST(NetworkIo, CameraPoseGivenAsCenterAndAnglesReadsTheSame) {
  const Network net = MakeNetwork();
  json j = NetworkToJson(net);
  const json all = PoseToJson(net.cameras[1].cam_from_world);
  j["cameras"][1]["pose"] = {{"center", all["center"]},
                             {"omega_phi_kappa_deg", all["omega_phi_kappa_deg"]}};
  const Result<Network> r = NetworkFromJson(j, "net.json");
  ASSERT_TRUE(r.ok()) << ErrorOf(r);
  EXPECT_LT((r->cameras[1].cam_from_world.rotation - net.cameras[1].cam_from_world.rotation)
                .cwiseAbs()
                .maxCoeff(),
            1e-12);
  EXPECT_LT(
      (r->cameras[1].cam_from_world.translation - net.cameras[1].cam_from_world.translation).norm(),
      1e-9);
}

TEST(NetworkIo, PoseWithBothFormsIsAnError) {
  json j = NetworkToJson(MakeNetwork());
  j["cameras"][0]["pose"]["center"] = {0, 0, 0};
  EXPECT_CONTAINS(ParseError(j), "net.json: cameras[0].pose: gives both forms");
}

TEST(NetworkIo, PoseWithNeitherFormIsAnError) {
  json j = NetworkToJson(MakeNetwork());
  j["cameras"][2]["pose"] = json::object();
  EXPECT_CONTAINS(ParseError(j), "net.json: cameras[2].pose: gives no pose");
}

TEST(NetworkIo, PoseWithHalfAFormNamesTheMissingKey) {
  json j = NetworkToJson(MakeNetwork());
  j["cameras"][1]["pose"].erase("translation");
  EXPECT_CONTAINS(ParseError(j), "net.json: cameras[1].pose.translation: missing");
  j = NetworkToJson(MakeNetwork());
  j["cameras"][1]["pose"] = {{"center", {0, 0, 0}}};
  EXPECT_CONTAINS(ParseError(j), "net.json: cameras[1].pose.omega_phi_kappa_deg: missing");
}

// --- Structure: keys, types, format ---------------------------------------------------

TEST(NetworkIo, UnknownKeysAreErrorsEverywhere) {
  Network net = MakeNetwork();
  net.points[0].is_control = true;
  net.points[0].control.xyz = net.points[0].xyz;
  const json good = NetworkToJson(net);
  const struct {
    json::json_pointer where;
    std::string key, path;
  } cases[] = {
      {json::json_pointer(""), "extra", "net.json: extra: unknown key in a network file"},
      {json::json_pointer("/cameras/1"), "focal",
       "net.json: cameras[1].focal: unknown key in a camera"},
      {json::json_pointer("/cameras/1/intrinsics"), "fz",
       "net.json: cameras[1].intrinsics.fz: unknown key of the opencv model"},
      {json::json_pointer("/cameras/3/pose"), "scale",
       "net.json: cameras[3].pose.scale: unknown key in a pose"},
      {json::json_pointer("/points/4"), "name", "net.json: points[4].name: unknown key in a point"},
      {json::json_pointer("/points/0/control"), "fixed",
       "net.json: points[0].control.fixed: unknown key in control"},
      {json::json_pointer("/observations/17"), "weight",
       "net.json: observations[17].weight: unknown key in an observation"},
  };
  for (const auto& c : cases) {
    json j = good;
    j[c.where][c.key] = 1;
    EXPECT_CONTAINS(ParseError(j), c.path);
  }
}

TEST(NetworkIo, UnknownKeySuggestsTheNearestOne) {
  json j = NetworkToJson(MakeNetwork());
  j["cameras"][0]["fiexd"] = true;
  j["observations"][2]["sigma"] = 0.5;
  const std::string m = ParseError(j);
  EXPECT_CONTAINS(m, "cameras[0].fiexd: unknown key in a camera (allowed: id, width,");
  EXPECT_CONTAINS(m, "did you mean \"fixed\"?");
  EXPECT_CONTAINS(m, "observations[2].sigma: unknown key in an observation");
  EXPECT_CONTAINS(m, "did you mean \"sigma_px\"?");
}

TEST(NetworkIo, MetaIsKeptVerbatimAndMustBeAnObject) {
  json j = NetworkToJson(MakeNetwork());
  j["meta"] = {{"anything", {{"goes", json::array({1, "two", nullptr})}}}, {"format", "not ours"}};
  const Result<Network> r = NetworkFromJson(j, "net.json");
  ASSERT_TRUE(r.ok()) << ErrorOf(r);
  EXPECT_EQ(r->meta, j["meta"]);
  j["meta"] = "a note";
  EXPECT_CONTAINS(ParseError(j), "net.json: meta: expected a JSON object");
}

TEST(NetworkIo, FormatMissingOrWrongIsAnError) {
  json j = NetworkToJson(MakeNetwork());
  j.erase("format");
  EXPECT_CONTAINS(ParseError(j),
                  "net.json: format: missing: a network file starts with "
                  "\"format\": \"sepadj.network/1\"");
  j["format"] = "sepadj.network/2";
  EXPECT_CONTAINS(ParseError(j),
                  "net.json: format: is \"sepadj.network/2\", expected "
                  "\"sepadj.network/1\"");
  j["format"] = "sepadj.result/1";
  EXPECT_CONTAINS(ParseError(j), "this is a result file, not a network file");
  EXPECT_CONTAINS(ParseError(json::array()), "net.json: expected a sepadj.network/1 document");
}

TEST(NetworkIo, MissingFieldsAreNamed) {
  json j = NetworkToJson(MakeNetwork());
  j["cameras"][0].erase("width");
  j["cameras"][1]["intrinsics"].erase("fx");
  j["points"][3].erase("xyz");
  j["observations"][5].erase("uv");
  const std::string m = ParseError(j);
  EXPECT_CONTAINS(m, "4 problems in net.json:");
  EXPECT_CONTAINS(m, "net.json: cameras[0].width: missing (required)");
  EXPECT_CONTAINS(m, "net.json: cameras[1].intrinsics.fx: missing: required by the opencv model");
  EXPECT_CONTAINS(m, "net.json: points[3].xyz: missing (required)");
  EXPECT_CONTAINS(m, "net.json: observations[5].uv: missing (required)");
  j = NetworkToJson(MakeNetwork());
  j.erase("observations");
  EXPECT_CONTAINS(ParseError(j), "net.json: observations: missing (required)");
}

TEST(NetworkIo, MistypedFieldsAreNamed) {
  json j = NetworkToJson(MakeNetwork());
  j["cameras"][0]["width"] = "2048";
  j["cameras"][1]["fixed"] = 1;
  j["cameras"][2]["intrinsics"]["cx"] = "1023.5";
  j["points"][0]["id"] = 1.5;
  j["points"][1]["xyz"] = {1, 2};
  j["observations"][0]["camera"] = 0;
  j["observations"][1]["sigma_px"] = "0.5";
  j["observations"][2]["uv"][1] = nullptr;
  const std::string m = ParseError(j);
  EXPECT_CONTAINS(m,
                  "cameras[0].width: expected the image width in pixels (an integer), got a "
                  "string (\"2048\")");
  EXPECT_CONTAINS(m, "cameras[1].fixed: expected true or false, got a number (1)");
  EXPECT_CONTAINS(m, "cameras[2].intrinsics.cx: expected a number, got a string");
  EXPECT_CONTAINS(m, "points[0].id: expected a point id (an integer), got a number (1.5)");
  EXPECT_CONTAINS(m, "points[1].xyz: expected [x, y, z], got an array of 2");
  EXPECT_CONTAINS(m,
                  "observations[0].camera: expected a camera id (a string, as in "
                  "cameras[].id), got a number (0)");
  EXPECT_CONTAINS(m, "observations[1].sigma_px: expected a number or [su, sv] (pixels)");
  EXPECT_CONTAINS(m, "observations[2].uv[1]: expected a number, got null");
}

TEST(NetworkIo, IntegralFloatIsAcceptedAsInteger) {
  json j = NetworkToJson(MakeNetwork());
  j["cameras"][0]["width"] = 2048.0;
  j["points"][0]["id"] = 100.0;
  const Result<Network> r = NetworkFromJson(j, "net.json");
  ASSERT_TRUE(r.ok()) << ErrorOf(r);
  EXPECT_EQ(r->cameras[0].width, 2048);
}

TEST(NetworkIo, NonFiniteNumbersAreErrors) {
  json j = NetworkToJson(MakeNetwork());
  j["points"][2]["xyz"][0] = std::numeric_limits<double>::quiet_NaN();
  j["cameras"][1]["intrinsics"]["k2"] = std::numeric_limits<double>::infinity();
  j["observations"][4]["uv"][0] = -std::numeric_limits<double>::infinity();
  const std::string m = ParseError(j);
  EXPECT_CONTAINS(m, "net.json: points[2].xyz[0]: must be a finite number (got nan)");
  EXPECT_CONTAINS(m, "net.json: cameras[1].intrinsics.k2: must be a finite number (got inf)");
  EXPECT_CONTAINS(m, "net.json: observations[4].uv[0]: must be a finite number (got -inf)");
}

// --- Ids --------------------------------------------------------------------------------

TEST(NetworkIo, UnknownCameraInObservation) {
  json j = NetworkToJson(MakeNetwork(CameraModel::kOpenCv, 2));
  j["observations"][17]["camera"] = "cam9";
  EXPECT_EQ(ParseError(j),
            "net.json: observations[17].camera: unknown camera \"cam9\" (cameras are: cam0, cam1)");
}

TEST(NetworkIo, UnknownPointInObservation) {
  json j = NetworkToJson(MakeNetwork());
  j["observations"][3]["point"] = 99;
  EXPECT_CONTAINS(ParseError(j),
                  "net.json: observations[3].point: unknown point 99 (no point has this id)");
}

TEST(NetworkIo, DuplicateCameraIdIsAnError) {
  json j = NetworkToJson(MakeNetwork());
  j["cameras"][2]["id"] = "cam0";
  EXPECT_CONTAINS(ParseError(j),
                  "net.json: cameras[2].id: duplicate camera id \"cam0\" (also "
                  "cameras[0]): camera ids must be unique");
}

TEST(NetworkIo, DuplicatePointIdIsAnError) {
  json j = NetworkToJson(MakeNetwork());
  j["points"][7]["id"] = 101;
  EXPECT_CONTAINS(ParseError(j), "net.json: points[7].id: duplicate point id 101 (also points[1])");
}

// --- Values -----------------------------------------------------------------------------

TEST(NetworkIo, NonPositiveSigmaPxIsAnError) {
  json j = NetworkToJson(MakeNetwork());
  j["observations"][0]["sigma_px"] = 0;
  j["observations"][1]["sigma_px"] = {0.5, -0.5};
  const std::string m = ParseError(j);
  EXPECT_CONTAINS(m, "net.json: observations[0].sigma_px: must be positive (got 0)");
  EXPECT_CONTAINS(m, "net.json: observations[1].sigma_px[1]: must be positive (got -0.5)");
}

TEST(NetworkIo, NegativeControlSigmaIsAnError) {
  json j = NetworkToJson(MakeNetwork());
  j["points"][0]["control"] = {{"sigma", {0.0, -0.1, 0.0}}};
  EXPECT_CONTAINS(ParseError(j),
                  "net.json: points[0].control.sigma[1]: must be a finite number "
                  ">= 0 (got -0.1): 0 holds the coordinate fixed");
  j["points"][0]["control"] = {{"sigma", {0.0, 0.0}}};
  EXPECT_CONTAINS(ParseError(j), "net.json: points[0].control.sigma: expected [sx, sy, sz]");
}

TEST(NetworkIo, NonPositiveImageSizeIsAnError) {
  json j = NetworkToJson(MakeNetwork());
  j["cameras"][0]["width"] = 0;
  j["cameras"][1]["height"] = -5;
  const std::string m = ParseError(j);
  EXPECT_CONTAINS(m, "net.json: cameras[0].width: must be positive (got 0)");
  EXPECT_CONTAINS(m, "net.json: cameras[1].height: must be positive (got -5)");
}

TEST(NetworkIo, NonPositiveFocalLengthIsAnError) {
  json j = NetworkToJson(MakeNetwork());
  j["cameras"][0]["intrinsics"]["fx"] = 0;
  j["cameras"][1]["intrinsics"]["fy"] = -2400;
  std::string m = ParseError(j);
  EXPECT_CONTAINS(m, "net.json: cameras[0].intrinsics.fx: must be positive (got 0)");
  EXPECT_CONTAINS(m, "net.json: cameras[1].intrinsics.fy: must be positive (got -2400)");
  j = NetworkToJson(MakeNetwork(CameraModel::kPhotogrammetric));
  j["cameras"][3]["intrinsics"]["c_mm"] = -13.2;
  EXPECT_CONTAINS(ParseError(j),
                  "net.json: cameras[3].intrinsics.c_mm: must be positive (got -13.2)");
}

TEST(NetworkIo, PixelSizeRequiredAndPositiveForPhotogrammetric) {
  json j = NetworkToJson(MakeNetwork(CameraModel::kPhotogrammetric));
  j["cameras"][0]["intrinsics"].erase("pixel_size_mm");
  j["cameras"][1]["intrinsics"]["pixel_size_mm"] = {0.0055, 0};
  const std::string m = ParseError(j);
  EXPECT_CONTAINS(m,
                  "net.json: cameras[0].intrinsics.pixel_size_mm: missing: required by the "
                  "photogrammetric model");
  EXPECT_CONTAINS(m, "net.json: cameras[1].intrinsics.pixel_size_mm[1]: must be positive (got 0)");
}

TEST(NetworkIo, PixelSizeForbiddenForOpenCv) {
  json j = NetworkToJson(MakeNetwork());
  j["cameras"][0]["intrinsics"]["pixel_size_mm"] = {0.0055, 0.0055};
  EXPECT_CONTAINS(ParseError(j),
                  "net.json: cameras[0].intrinsics.pixel_size_mm: the opencv model "
                  "has no pixel size");
}

TEST(NetworkIo, IntrinsicsKeyOfTheOtherModelIsNamed) {
  json j = NetworkToJson(MakeNetwork());
  j["cameras"][0]["intrinsics"]["c_mm"] = 12;
  EXPECT_CONTAINS(ParseError(j),
                  "net.json: cameras[0].intrinsics.c_mm: is not a key of the opencv "
                  "model (it belongs to the photogrammetric model)");
  j = NetworkToJson(MakeNetwork(CameraModel::kPhotogrammetric));
  j["cameras"][2]["intrinsics"]["fx"] = 2400;
  EXPECT_CONTAINS(ParseError(j),
                  "net.json: cameras[2].intrinsics.fx: is not a key of the "
                  "photogrammetric model (it belongs to the opencv model)");
}

TEST(NetworkIo, UnknownCameraModelIsAnError) {
  json j = NetworkToJson(MakeNetwork());
  j["cameras"][1]["model"] = "pinhole";
  const std::string m = ParseError(j);
  EXPECT_EQ(m,
            "net.json: cameras[1].model: unknown camera model \"pinhole\" (the models are "
            "\"opencv\" and \"photogrammetric\")");
}

TEST(NetworkIo, AdjustIntrinsicsMustNameKeysOfTheModel) {
  json j = NetworkToJson(MakeNetwork());
  j["cameras"][0]["adjust_intrinsics"] = {"fx", "c_mm"};
  j["cameras"][1]["adjust_intrinsics"] = {"k1", "k1"};
  std::string m = ParseError(j);
  EXPECT_CONTAINS(m,
                  "net.json: cameras[0].adjust_intrinsics[1]: \"c_mm\" is not an intrinsics key "
                  "of the opencv model");
  EXPECT_CONTAINS(m, "net.json: cameras[1].adjust_intrinsics[1]: \"k1\" is listed twice");
  j = NetworkToJson(MakeNetwork(CameraModel::kPhotogrammetric));
  j["cameras"][2]["adjust_intrinsics"] = {"c_mm", "pixel_size_mm"};
  EXPECT_CONTAINS(ParseError(j),
                  "net.json: cameras[2].adjust_intrinsics[1]: pixel_size_mm is a "
                  "property of the sensor and is never adjusted");
}

TEST(NetworkIo, IntrinsicsGroupMembersMustAgree) {
  Network net = MakeNetwork();
  for (int i = 0; i < 3; ++i) net.cameras[i].intrinsics_group = "body";
  json j = NetworkToJson(net);
  ASSERT_TRUE(NetworkFromJson(j, "net.json").ok());
  j["cameras"][1]["intrinsics"]["k1"] = 0.01;
  j["cameras"][1]["width"] = 1024;
  j["cameras"][2]["adjust_intrinsics"] = {"k1"};
  std::string m = ParseError(j);
  EXPECT_CONTAINS(m,
                  "net.json: cameras[1].intrinsics.k1: camera \"cam1\" is in intrinsics_group "
                  "\"body\" with cameras[0] (\"cam0\") but its starting k1 is 0.01, not -0.05");
  EXPECT_CONTAINS(m,
                  "net.json: cameras[1].width: camera \"cam1\" is in intrinsics_group \"body\" "
                  "with cameras[0] (\"cam0\") but its width is 1024, not 2048");
  EXPECT_CONTAINS(m,
                  "net.json: cameras[2].adjust_intrinsics: camera \"cam2\" is in "
                  "intrinsics_group \"body\" with cameras[0] (\"cam0\") but its "
                  "adjust_intrinsics is [k1], not []");
  j = NetworkToJson(net);
  j["cameras"][2] = NetworkToJson(MakeNetwork(CameraModel::kPhotogrammetric))["cameras"][2];
  j["cameras"][2]["intrinsics_group"] = "body";
  EXPECT_CONTAINS(ParseError(j),
                  "net.json: cameras[2].model: camera \"cam2\" is in "
                  "intrinsics_group \"body\" with cameras[0] (\"cam0\") but its "
                  "model is photogrammetric, not opencv");
  j["cameras"][2]["intrinsics_group"] = "";
  EXPECT_CONTAINS(ParseError(j), "net.json: cameras[2].intrinsics_group: must not be empty");
}

// --- Geometry (more in validate_test.cc) -------------------------------------------------

TEST(NetworkIo, PointSeenByOneCameraIsAnError) {
  Network net = MakeNetwork();
  std::erase_if(net.observations,
                [](const Observation& o) { return o.point == 4 && o.camera != 2; });
  EXPECT_CONTAINS(ParseError(NetworkToJson(net)),
                  "net.json: points[4]: point 104 is seen by one camera only (\"cam2\")");
}

TEST(NetworkIo, PointBehindCameraNamesTheObservation) {
  Network net = MakeNetwork();
  net.points[6].xyz =
      net.cameras[1].cam_from_world.Center() * 2.0;  // behind cam1, in front of cam3
  const std::string m = ParseError(NetworkToJson(net));
  EXPECT_CONTAINS(m,
                  "net.json: observations[18]: point 106 is behind camera \"cam1\" at the "
                  "starting values");
}

// --- All problems at once; file-level errors ------------------------------------------

TEST(NetworkIo, ReportsAllProblemsOfOnePass) {
  json j = NetworkToJson(MakeNetwork(CameraModel::kOpenCv, 2));
  j["cameras"][0]["intrinsics"]["fx"] = -1;             // value
  j["cameras"][1]["pose"]["rotation_vector"] = "none";  // type
  j["points"][3]["colour"] = "red";                     // unknown key
  j["observations"][17]["camera"] = "cam9";             // id
  j["observations"][2]["sigma_px"] = -1;                // value
  const std::string m = ParseError(j);
  EXPECT_EQ(m.substr(0, m.find('\n')), "5 problems in net.json:");
  EXPECT_CONTAINS(m, "\nnet.json: cameras[0].intrinsics.fx: must be positive (got -1)");
  EXPECT_CONTAINS(m, "\nnet.json: cameras[1].pose.rotation_vector: expected [rx, ry, rz]");
  EXPECT_CONTAINS(m, "\nnet.json: points[3].colour: unknown key in a point");
  EXPECT_CONTAINS(m, "\nnet.json: observations[17].camera: unknown camera \"cam9\"");
  EXPECT_CONTAINS(m, "\nnet.json: observations[2].sigma_px: must be positive (got -1)");
}

TEST(NetworkIo, ChecksWhatWasReadOfPartlyBrokenItems) {
  Network net = MakeNetwork();
  for (Camera& c : net.cameras) c.intrinsics_group = "body";
  json j = NetworkToJson(net);
  json copy = j["cameras"][0];
  copy["width"] = "wide";                     // unread: default 0 must not be reported
  j["cameras"].push_back(copy);               // read: its id "cam0" is a duplicate
  j["cameras"][2]["intrinsics"].erase("fx");  // unread: no group mismatch from it
  copy = j["points"][0];
  copy["xyz"] = "here";                                        // unread
  j["points"].push_back(copy);                                 // read: its id 100 is a duplicate
  j["points"].push_back({{"id", "six"}, {"xyz", {1, 2, 3}}});  // unread: not a duplicate of
  j["points"].push_back({{"id", 0}, {"xyz", {1, 2, 3}}});      // the default id 0
  j["observations"][9]["uv"] = {1};                            // unread
  j["observations"][9]["sigma_px"] = 0;                        // read: not positive
  const std::string m = ParseError(j);
  EXPECT_EQ(m.substr(0, m.find('\n')), "8 problems in net.json:") << m;
  EXPECT_CONTAINS(m, "net.json: cameras[4].width: expected the image width in pixels");
  EXPECT_CONTAINS(m, "net.json: cameras[4].id: duplicate camera id \"cam0\" (also cameras[0])");
  EXPECT_CONTAINS(m, "net.json: cameras[2].intrinsics.fx: missing");
  EXPECT_CONTAINS(m, "net.json: points[12].xyz: expected [x, y, z]");
  EXPECT_CONTAINS(m, "net.json: points[12].id: duplicate point id 100 (also points[0])");
  EXPECT_CONTAINS(m, "net.json: points[13].id: expected a point id (an integer)");
  EXPECT_CONTAINS(m, "net.json: observations[9].uv: expected [u, v] (pixels), got an array of 1");
  EXPECT_CONTAINS(m, "net.json: observations[9].sigma_px: must be positive (got 0)");
  EXPECT_NOT_CONTAINS(m, "must be positive (got 0): the image");
  EXPECT_NOT_CONTAINS(m, "intrinsics_group");
}

TEST(NetworkIo, UnreadIdIsNotReportedAgainAsUnknown) {
  json j = NetworkToJson(MakeNetwork());
  j["points"][6]["id"] = "106";  // the observations of point 106 cannot resolve
  j["cameras"][2]["id"] = 2;     // nor those of cam2
  EXPECT_EQ(ParseError(j),
            "2 problems in net.json:\n"
            "net.json: cameras[2].id: expected a camera id (a string), got a number (2)\n"
            "net.json: points[6].id: expected a point id (an integer), got a string (\"106\")");
}

TEST(NetworkIo, SyntaxErrorHasLineAndColumn) {
  const std::string path = TempPath("syntax.json");
  WriteText(path, "{\n  \"format\": \"sepadj.network/1\",\n  \"cameras\": [,]\n}\n");
  const Result<Network> r = ReadNetworkFile(path);
  ASSERT_FALSE(r.ok());
  EXPECT_CONTAINS(r.error().message, path + ":3:15: JSON syntax error: ");
  EXPECT_NOT_CONTAINS(r.error().message, "[json.exception");
  WriteText(path, "");
  EXPECT_CONTAINS(ErrorOf(ReadNetworkFile(path)), path + ":1:1: JSON syntax error: ");
  std::filesystem::remove(path);
}

TEST(NetworkIo, DuplicateKeyInFileIsAnError) {
  const std::string path = TempPath("duplicate.json");
  json j = NetworkToJson(MakeNetwork());
  std::string text = j.dump();
  // Give cameras[1] a second "fixed" key.
  const std::string from = "\"fixed\":false,\"height\"";
  size_t at = text.find(from);
  at = text.find(from, at + 1);
  ASSERT_NE(at, std::string::npos);
  text.replace(at, from.size(), "\"fixed\":false,\"fixed\":true,\"height\"");
  WriteText(path, text);
  EXPECT_EQ(ErrorOf(ReadNetworkFile(path)),
            path +
                ": cameras[1].fixed: this key appears twice in one object (JSON keeps only "
                "the last value): remove one of them");
  std::filesystem::remove(path);
}

TEST(NetworkIo, MissingFileIsAnError) {
  const Result<Network> r = ReadNetworkFile("/nonexistent/net.json");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().message, "/nonexistent/net.json: cannot open: No such file or directory");
}

// --- Result files -------------------------------------------------------------------

Solution MakeSolution(const Network& net) {
  Solution s;
  s.summary.method = Method::kSeparate;
  s.summary.converged = true;
  s.summary.iterations = 2;
  s.summary.phi = 12.5;
  s.summary.redundancy = 43;
  s.summary.sigma0 = std::sqrt(12.5 / 43);
  s.summary.time_us = 812.5;
  s.summary.history = {{1, 13.876, 1.2e6}, {2, 0.01, 12.5}};
  s.cameras.resize(net.cameras.size());
  for (CameraSolution& c : s.cameras) {
    c.sigma_center = {0.1, 0.2, 0.3};
    c.sigma_omega_phi_kappa_rad = {kDeg, 2 * kDeg, 0.5 * kDeg};
    c.sigma_intrinsics.fill(0.125);
  }
  s.points.resize(net.points.size());
  for (PointSolution& p : s.points) {
    p.covariance << 1, 2, 3, 2, 4, 5, 3, 5, 6;
    p.rays = 4;
  }
  s.observations.resize(net.observations.size());
  for (size_t i = 0; i < s.observations.size(); ++i) {
    s.observations[i].residual_px = {0.01 * i, -0.02};
  }
  return s;
}

std::set<std::string> Keys(const json& j) {
  std::set<std::string> keys;
  for (const auto& [key, value] : j.items()) keys.insert(key);
  return keys;
}

TEST(NetworkResult, HasExactlyTheSpecKeys) {
  Network net = MakeNetwork(CameraModel::kPhotogrammetric);
  net.cameras[0].adjust_intrinsics = {photogrammetric_index::kC, photogrammetric_index::kK1};
  const json r = ResultToJson(net, MakeSolution(net));
  EXPECT_EQ(Keys(r), (std::set<std::string>{"format", "method", "converged", "iterations", "phi",
                                            "redundancy", "sigma0", "time_us", "history", "cameras",
                                            "points", "observations"}));
  EXPECT_EQ(r["format"], "sepadj.result/1");
  EXPECT_EQ(r["method"], "separate");
  EXPECT_EQ(r["converged"], true);
  EXPECT_EQ(r["iterations"], 2);
  EXPECT_EQ(r["redundancy"], 43);
  EXPECT_EQ(r["time_us"], 812.5);
  ASSERT_EQ(r["history"].size(), 2u);
  EXPECT_EQ(Keys(r["history"][0]), (std::set<std::string>{"iteration", "max_correction", "phi"}));
  EXPECT_EQ(r["history"][0]["max_correction"], 13.876);
  ASSERT_EQ(r["cameras"].size(), 4u);
  const json& c = r["cameras"][0];
  EXPECT_EQ(Keys(c), (std::set<std::string>{"id", "pose", "intrinsics", "sigma_center",
                                            "sigma_omega_phi_kappa_deg", "sigma_intrinsics"}));
  EXPECT_EQ(Keys(c["pose"]), (std::set<std::string>{"rotation_vector", "translation", "center",
                                                    "omega_phi_kappa_deg"}));
  EXPECT_EQ(Keys(c["intrinsics"]),
            (std::set<std::string>{"pixel_size_mm", "c_mm", "xp_mm", "yp_mm", "k1", "k2", "k3",
                                   "p1", "p2", "b1", "b2"}));
  EXPECT_EQ(c["intrinsics"]["c_mm"], 13.2);
  EXPECT_EQ(Keys(c["sigma_intrinsics"]), (std::set<std::string>{"c_mm", "k1"}));
  EXPECT_TRUE(r["cameras"][1]["sigma_intrinsics"].empty());
  EXPECT_EQ(c["sigma_center"], json::array({0.1, 0.2, 0.3}));
  EXPECT_NEAR(c["sigma_omega_phi_kappa_deg"][0].get<double>(), 1.0, 1e-14);
  EXPECT_NEAR(c["sigma_omega_phi_kappa_deg"][1].get<double>(), 2.0, 1e-14);
  EXPECT_NEAR(c["sigma_omega_phi_kappa_deg"][2].get<double>(), 0.5, 1e-14);
  ASSERT_EQ(r["points"].size(), 12u);
  EXPECT_EQ(Keys(r["points"][0]), (std::set<std::string>{"id", "xyz", "covariance", "rays"}));
  EXPECT_EQ(r["points"][3]["id"], 103);
  EXPECT_EQ(r["points"][0]["covariance"], json::array({1, 2, 3, 4, 5, 6}));
  EXPECT_EQ(r["points"][0]["rays"], 4);
  ASSERT_EQ(r["observations"].size(), 48u);
  EXPECT_EQ(Keys(r["observations"][0]),
            (std::set<std::string>{"camera", "point", "residual_px", "outlier"}));
  EXPECT_EQ(r["observations"][13]["camera"], "cam1");
  EXPECT_EQ(r["observations"][13]["point"], 101);
  EXPECT_EQ(r["observations"][13]["outlier"], false);
}

TEST(NetworkResult, OpenCvIntrinsicsHaveAllNineKeys) {
  const Network net = MakeNetwork();
  const json r = ResultToJson(net, MakeSolution(net));
  EXPECT_EQ(Keys(r["cameras"][0]["intrinsics"]),
            (std::set<std::string>{"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"}));
  EXPECT_EQ(r["cameras"][0]["intrinsics"]["fy"], 2401);
}

TEST(NetworkResult, PoseHasBothFormsThatAgree) {
  const Network net = MakeNetwork();
  const json r = ResultToJson(net, MakeSolution(net));
  const json& pose = r["cameras"][2]["pose"];
  const Result<Rigid3> a = PoseFromJson(
      {{"rotation_vector", pose["rotation_vector"]}, {"translation", pose["translation"]}}, "a");
  const Result<Rigid3> b = PoseFromJson(
      {{"center", pose["center"]}, {"omega_phi_kappa_deg", pose["omega_phi_kappa_deg"]}}, "b");
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_LT((a->rotation - b->rotation).cwiseAbs().maxCoeff(), 1e-12);
  EXPECT_LT((a->translation - b->translation).norm(), 1e-9);
  EXPECT_LT((a->rotation - net.cameras[2].cam_from_world.rotation).cwiseAbs().maxCoeff(), 1e-15);
}

TEST(NetworkResult, FlaggedAndUnusedAreMarkedAndNeverNull) {
  const Network net = MakeNetwork();
  Solution s = MakeSolution(net);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  s.points[2].flagged = true;
  s.points[2].covariance.setConstant(nan);
  s.cameras[1].flagged = true;
  s.cameras[1].sigma_center.setConstant(nan);
  s.observations[5].used = false;
  s.observations[5].outlier = true;
  s.observations[5].residual_px.setConstant(nan);
  const json r = ResultToJson(net, s);
  EXPECT_EQ(r["points"][2]["flagged"], true);
  EXPECT_EQ(r["points"][2]["covariance"], json::array({0, 0, 0, 0, 0, 0}));
  EXPECT_FALSE(r["points"][1].contains("flagged"));
  EXPECT_EQ(r["cameras"][1]["flagged"], true);
  EXPECT_EQ(r["cameras"][1]["sigma_center"], json::array({0, 0, 0}));
  EXPECT_EQ(r["observations"][5]["used"], false);
  EXPECT_EQ(r["observations"][5]["outlier"], true);
  EXPECT_EQ(r["observations"][5]["residual_px"], json::array({0, 0}));
  EXPECT_FALSE(r["observations"][4].contains("used"));
  EXPECT_EQ(r.dump().find("null"), std::string::npos);
  const std::string path = TempPath("result.json");
  ASSERT_TRUE(WriteResultFile(path, net, s).ok());
  std::ifstream in(path);
  const json back = json::parse(in);
  EXPECT_EQ(back, r);
  std::filesystem::remove(path);
}

TEST(NetworkResult, WriteRefusesNonFiniteSolution) {
  Network net = MakeNetwork();
  Solution s = MakeSolution(net);
  s.summary.sigma0 = std::numeric_limits<double>::infinity();
  net.points[4].xyz.z() = std::numeric_limits<double>::quiet_NaN();
  const std::string path = TempPath("bad_result.json");
  const Status status = WriteResultFile(path, net, s);
  ASSERT_FALSE(status.ok());
  EXPECT_CONTAINS(status.message(), path + ": not written: ");
  EXPECT_CONTAINS(status.message(), "points[4].xyz[2]");
  EXPECT_CONTAINS(status.message(), "sigma0");
  EXPECT_FALSE(std::filesystem::exists(path));
}

TEST(NetworkResult, WriteRefusesMismatchedSolution) {
  const Network net = MakeNetwork();
  Solution s = MakeSolution(net);
  s.points.pop_back();
  const Status status = WriteResultFile(TempPath("mismatch.json"), net, s);
  ASSERT_FALSE(status.ok());
  EXPECT_CONTAINS(status.message(), "the solution does not match the network");
}

}  // namespace
}  // namespace sepadj
