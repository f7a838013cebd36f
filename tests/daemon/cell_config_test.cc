// Cell file reading: the shipped files are valid, every class of problem is
// reported with its exact message and place, all problems at once.
#include "daemon/config/cell_config.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>

#include "core/camera/camera_model.h"

namespace sepadj::config {
namespace {
namespace fs = std::filesystem;

// A scratch directory with files, removed at the end of the test.
class CellConfigTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("sepadj-cell-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  std::string Write(const std::string& name, const std::string& text) {
    const fs::path p = dir_ / name;
    fs::create_directories(p.parent_path());
    std::ofstream(p) << text;
    return p.string();
  }
  Result<CellConfig> Parse(const std::string& text) {
    return ParseCellConfig(text, "cell.yaml", dir_.string());
  }
  // The message of a parse that must fail.
  std::string Errors(const std::string& text) {
    Result<CellConfig> r = Parse(text);
    EXPECT_FALSE(r.ok()) << "expected errors";
    return r.ok() ? "" : r.error().message;
  }

  fs::path dir_;
};

// Two synthetic cameras and three control targets: valid. Line numbers in
// the tests below refer to this text (line 1 is "system_id").
const std::string kCamera0 =
    "  - id: cam0\n"                                                          // 3
    "    driver: synthetic\n"                                                 // 4
    "    calibration:\n"                                                      // 5
    "      model: opencv\n"                                                   // 6
    "      width: 1024\n"                                                     // 7
    "      height: 1024\n"                                                    // 8
    "      intrinsics: {fx: 1400, fy: 1400, cx: 511.5, cy: 511.5}\n"          // 9
    "    pose: {rotation_vector: [0, 0.5, 0], translation: [0, 0, 3000]}\n";  // 10
const std::string kCamera1 =
    "  - id: cam1\n"                                                           // 11
    "    driver: synthetic\n"                                                  // 12
    "    calibration:\n"                                                       // 13
    "      model: opencv\n"                                                    // 14
    "      width: 1024\n"                                                      // 15
    "      height: 1024\n"                                                     // 16
    "      intrinsics: {fx: 1400, fy: 1400, cx: 511.5, cy: 511.5}\n"           // 17
    "    pose: {rotation_vector: [0, -0.5, 0], translation: [0, 0, 3000]}\n";  // 18
const std::string kControl =
    "control:\n"
    "  points:\n"
    "    - {id: 1, xyz: [0, 0, 0]}\n"
    "    - {id: 2, xyz: [100, 0, 0], sigma: [0.01, 0.01, 0.01]}\n"
    "    - {id: 3, xyz: [0, 100, 0]}\n";
std::string Cell(const std::string& cameras = kCamera0 + kCamera1,
                 const std::string& rest = kControl) {
  return "system_id: test\ncameras:\n" + cameras + rest;
}

TEST_F(CellConfigTest, ShippedFilesAreValid) {
  for (const char* name : {"config/demo.yaml", "config/example-cell.yaml"}) {
    Result<CellConfig> cell = LoadCellConfig(std::string(SEPADJ_SOURCE_DIR) + "/" + name);
    ASSERT_TRUE(cell.ok()) << cell.error().message;
    EXPECT_EQ(cell->cameras.size(), 4u) << name;
    EXPECT_EQ(cell->control.size(), 6u) << name;
    EXPECT_EQ(fs::path(cell->outputs.dds.profile).filename(), "cyclonedds-loopback.xml");
  }
}

TEST_F(CellConfigTest, ExampleCellReadsEveryForm) {
  Result<CellConfig> cell =
      LoadCellConfig(std::string(SEPADJ_SOURCE_DIR) + "/config/example-cell.yaml");
  ASSERT_TRUE(cell.ok()) << cell.error().message;
  const CameraConfig& cam1 = cell->cameras[0];
  EXPECT_EQ(cam1.driver, Driver::kAravis);
  EXPECT_EQ(cam1.settings.serial, "AC-40112233");
  EXPECT_EQ(cam1.settings.trigger, "line0");
  EXPECT_EQ(cam1.settings.packet_size, 8228);
  // Imported from the cv::FileStorage file.
  EXPECT_EQ(fs::path(cam1.calibration_file).filename(), "cell-a-cam1.yml");
  EXPECT_EQ(cam1.camera.width, 2448);
  EXPECT_EQ(cam1.camera.height, 2048);
  EXPECT_DOUBLE_EQ(cam1.camera.intrinsics[opencv_index::kFx], 4651.2);
  EXPECT_DOUBLE_EQ(cam1.camera.intrinsics[opencv_index::kCy], 1018.7);
  EXPECT_DOUBLE_EQ(cam1.camera.intrinsics[opencv_index::kK2], 0.147);
  EXPECT_DOUBLE_EQ(cam1.camera.intrinsics[opencv_index::kP2], -3.1e-4);
  // center + omega_phi_kappa: the pose's centre is the one given.
  EXPECT_NEAR((cam1.camera.cam_from_world.Center() - Eigen::Vector3d(-2100, -1650, 1900)).norm(), 0,
              1e-9);
  EXPECT_EQ(cell->cameras[2].camera.intrinsics.model, CameraModel::kPhotogrammetric);
  EXPECT_DOUBLE_EQ(cell->cameras[2].camera.intrinsics.pixel_size_mm[0], 0.00345);
  // Control from CSV.
  EXPECT_EQ(cell->control[1].id, 2002);
  EXPECT_DOUBLE_EQ(cell->control[1].xyz.x(), 750.020);
  EXPECT_DOUBLE_EQ(cell->control[1].sigma.z(), 0.01);
  EXPECT_DOUBLE_EQ(cell->control_diameter, 10);
  ASSERT_EQ(cell->targets.size(), 4u);
  EXPECT_EQ(cell->targets[3].xyz, Eigen::Vector3d(-120, 80, 110));
  EXPECT_DOUBLE_EQ(cell->targets_diameter, 6);
  EXPECT_DOUBLE_EQ(cell->scene.motion.oscillation_period_s, 8);
  EXPECT_DOUBLE_EQ(cell->scene.full_well_e, 4000);
  EXPECT_EQ(cell->solver.max_iterations, 30);
  EXPECT_EQ(cell->sync.min_cameras, 3);
  EXPECT_EQ(cell->correspondence.new_targets, 64);
  EXPECT_EQ(cell->correspondence.new_target_timeout, 10);
  EXPECT_DOUBLE_EQ(cell->correspondence.max_ray_residual_ratio, 10);
  EXPECT_EQ(cell->outputs.dds.topic_prefix, "cella_");
  EXPECT_DOUBLE_EQ(cell->outputs.dds.deadline_ms, 100);
  EXPECT_EQ(cell->outputs.results_file, "/tmp/cell-a-results.jsonl");
}

TEST_F(CellConfigTest, DefaultsOfOptionalSections) {
  Result<CellConfig> cell = Parse(Cell());
  ASSERT_TRUE(cell.ok()) << cell.error().message;
  EXPECT_EQ(cell->solver.method, Method::kAccelerated);
  EXPECT_EQ(cell->solver.datum, Datum::kControl);
  EXPECT_EQ(cell->outputs.dds.domain, 0);
  EXPECT_EQ(cell->outputs.dds.reliability, "reliable");
  EXPECT_TRUE(cell->outputs.dds.profile.empty());
  EXPECT_EQ(cell->control[1].sigma, Eigen::Vector3d(0.01, 0.01, 0.01));
  EXPECT_EQ(cell->control[0].sigma, Eigen::Vector3d::Zero());
  EXPECT_EQ(cell->correspondence.new_targets, 0);  // off unless asked for
  EXPECT_DOUBLE_EQ(cell->correspondence.gate_px, 3);
}

TEST_F(CellConfigTest, WrongTypeNamesPlaceAndValue) {
  std::string cam = kCamera0;
  cam.insert(cam.find("    calibration"), "    settings: {exposure_us: fast}\n");
  // cameras[0].settings is line 5 now; "fast" starts at column 31.
  EXPECT_EQ(Errors(Cell(cam + kCamera1)),
            "cell.yaml:5:16: cameras[0].settings.exposure_us: unknown key (allowed here: "
            "frame_rate_hz, seed, noise_px)");
  std::string aravis = kCamera0;
  aravis.replace(aravis.find("synthetic"), 9, "aravis");
  aravis.insert(aravis.find("    calibration"), "    settings: {serial: A1, exposure_us: fast}\n");
  EXPECT_EQ(Errors(Cell(aravis + kCamera1)),
            "cell.yaml:5:41: cameras[0].settings.exposure_us: expected a positive number, got "
            "'fast'");
}

TEST_F(CellConfigTest, UnknownAndDuplicateKeys) {
  EXPECT_EQ(Errors(Cell() + "solvr: {}\n"),
            "cell.yaml:24:1: solvr: unknown key (allowed here: system_id, cameras, detection, "
            "control, targets, scene, solver, sync, correspondence, outputs, logging)");
  EXPECT_EQ(Errors(Cell() + "solver: {method: separate, method: bundle}\n"),
            "cell.yaml:24:28: solver.method: duplicate key");
}

TEST_F(CellConfigTest, OutOfRangeAndWords) {
  EXPECT_EQ(Errors(Cell() + "solver: {tolerance: 0, max_iterations: 2.5, method: fast}\n"),
            "cell.yaml:24:21: solver.tolerance: expected a number in (0, 1), got '0'\n"
            "cell.yaml:24:40: solver.max_iterations: expected an integer in [1, 100000], got "
            "'2.5'\n"
            "cell.yaml:24:53: solver.method: expected one of separate, accelerated, bundle; got "
            "'fast'");
  EXPECT_EQ(Errors(Cell() + "outputs: {dds: {domain: 233, reliability: sure, enabled: yes}}\n"),
            "cell.yaml:24:25: outputs.dds.domain: expected an integer in [0, 232], got '233'\n"
            "cell.yaml:24:43: outputs.dds.reliability: expected one of reliable, best-effort; "
            "got 'sure'\n"
            "cell.yaml:24:58: outputs.dds.enabled: expected true or false, got 'yes'");
  EXPECT_EQ(Errors(Cell() + "detection: {min_diameter_px: 10, max_diameter_px: 5}\n"),
            "cell.yaml:24:51: detection.max_diameter_px: must be larger than min_diameter_px "
            "(10.000000)");
  EXPECT_EQ(Errors(Cell() + "correspondence: {new: 1}\n"),
            "cell.yaml:24:18: correspondence.new: unknown key (allowed here: gate_px, "
            "new_targets, new_target_timeout, max_ray_residual_ratio)");
  EXPECT_EQ(Errors(Cell() + "correspondence: {max_ray_residual_ratio: 0.5}\n"),
            "cell.yaml:24:42: correspondence.max_ray_residual_ratio: expected 0 (off) or a ratio "
            "above 1, got '0.5'");
  EXPECT_EQ(Errors(Cell() + "correspondence: {max_ray_residual_ratio: -2}\n"),
            "cell.yaml:24:42: correspondence.max_ray_residual_ratio: expected a number >= 0, got "
            "'-2'");
  EXPECT_EQ(Errors(Cell() + "correspondence: {gate_px: -1, new_targets: 5000, "
                            "new_target_timeout: 0}\n"),
            "cell.yaml:24:27: correspondence.gate_px: expected a positive number, got '-1'\n"
            "cell.yaml:24:44: correspondence.new_targets: expected an integer in [0, 4096], got "
            "'5000'\n"
            "cell.yaml:24:70: correspondence.new_target_timeout: expected an integer in [1, "
            "100000], got '0'");
  EXPECT_EQ(Errors(Cell() + "outputs: {dds: {topic_prefix: 9lives}}\n"),
            "cell.yaml:24:31: outputs.dds.topic_prefix: expected a letter followed by letters, "
            "digits, '_' or '/', got '9lives'");
}

TEST_F(CellConfigTest, MissingRequiredKeys) {
  EXPECT_EQ(Errors("cameras: []\n"),
            "cell.yaml:1:1: missing required key 'system_id'\n"
            "cell.yaml:1:10: cameras: expected a non-empty sequence of cameras, got a sequence");
  std::string cam = kCamera0;
  cam.erase(cam.find("    pose"));
  cam.replace(cam.find("    driver: synthetic\n"), 22, "");
  EXPECT_EQ(Errors(Cell(cam + kCamera1)),
            "cell.yaml:3:5: cameras[0]: missing required key 'driver'\n"
            "cell.yaml:3:5: cameras[0]: missing required key 'pose'");
  EXPECT_EQ(Errors(""), "cell.yaml: the file is empty; expected a cell description");
}

TEST_F(CellConfigTest, YamlSyntaxError) {
  EXPECT_EQ(Errors("system_id: a\ncameras: [\n"),
            "cell.yaml:3:1: YAML syntax error: end of sequence flow not found");
}

TEST_F(CellConfigTest, MissingFiles) {
  std::string cam = kCamera0;
  const size_t b = cam.find("    calibration:"), e = cam.find("    pose");
  cam.replace(b, e - b, "    calibration: {file: calib/none.yml}\n");
  EXPECT_EQ(Errors(Cell(cam + kCamera1,
                        "control: {file: targets.csv}\n"
                        "outputs: {dds: {profile: dds.xml}, results_file: "
                        "out/r.jsonl}\n")),
            "cell.yaml:5:25: cameras[0].calibration.file: file 'calib/none.yml' does not exist "
            "(looked for " +
                (dir_ / "calib/none.yml").string() +
                ")\n"
                "cell.yaml:15:17: control.file: file 'targets.csv' does not exist (looked for " +
                (dir_ / "targets.csv").string() +
                ")\n"
                "cell.yaml:16:26: outputs.dds.profile: file 'dds.xml' does not exist (looked "
                "for " +
                (dir_ / "dds.xml").string() +
                ")\n"
                "cell.yaml:16:50: outputs.results_file: directory '" +
                (dir_ / "out").string() + "' does not exist");
  std::string player = kCamera0;
  player.replace(player.find("synthetic"), 9, "player");
  player.insert(player.find("    calibration"), "    settings: {recording: rec}\n");
  EXPECT_EQ(Errors(Cell(player + kCamera1)),
            "cell.yaml:5:27: cameras[0].settings.recording: directory 'rec' does not exist "
            "(looked for " +
                (dir_ / "rec").string() + ")");
}

TEST_F(CellConfigTest, OpenCvCalibrationFile) {
  Write("calib/good.yml",
        "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n"
        "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
        "   data: [ 800., 0., 319.5, 0., 801., 239.5, 0., 0., 1. ]\n"
        "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 4\n   dt: d\n"
        "   data: [ -0.1, 0.05, 0.001, -0.002 ]\n");
  Write("calib/bad.yml",
        "%YAML:1.0\n---\nimage_width: 640\n"
        "camera_matrix: !!opencv-matrix\n   rows: 2\n   cols: 2\n   dt: d\n"
        "   data: [ 800., 0., 0., 801. ]\n"
        "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 3\n   dt: d\n"
        "   data: [ -0.1, 0.05, 0.001 ]\n");
  std::string cam0 = kCamera0, cam1 = kCamera1;
  for (std::string* cam : {&cam0, &cam1}) {
    const size_t b = cam->find("    calibration:"), e = cam->find("    pose");
    cam->replace(b, e - b,
                 std::string("    calibration: {file: calib/") + (cam == &cam0 ? "good" : "bad") +
                     ".yml}\n");
  }
  const std::string bad = (dir_ / "calib/bad.yml").string();
  EXPECT_EQ(Errors(Cell(cam0 + cam1)),
            "cell.yaml:9:25: cameras[1].calibration.file: " + bad +
                ": image_height: missing; camera_matrix: expected a 3x3 matrix, got 2x2; "
                "distortion_coefficients: expected 4 or 5 values (k1, k2, p1, p2[, k3]), got 3");
  Result<CellConfig> cell = Parse(Cell(cam0 + kCamera1));
  ASSERT_TRUE(cell.ok()) << cell.error().message;
  const Intrinsics& k = cell->cameras[0].camera.intrinsics;
  EXPECT_EQ(cell->cameras[0].camera.width, 640);
  EXPECT_EQ(cell->cameras[0].camera.height, 480);
  EXPECT_DOUBLE_EQ(k[opencv_index::kFy], 801);
  EXPECT_DOUBLE_EQ(k[opencv_index::kCx], 319.5);
  EXPECT_DOUBLE_EQ(k[opencv_index::kP2], -0.002);
  EXPECT_DOUBLE_EQ(k[opencv_index::kK3], 0);
  // Inline keys beside file are refused.
  std::string both = kCamera0;
  both.replace(both.find("    calibration:\n"), 17,
               "    calibration:\n      file: calib/good.yml\n");
  EXPECT_EQ(Errors(Cell(both + kCamera1)),
            "cell.yaml:7:14: cameras[0].calibration.model: not allowed beside 'file' (the "
            "calibration comes from the file)\n"
            "cell.yaml:8:14: cameras[0].calibration.width: not allowed beside 'file' (the "
            "calibration comes from the file)\n"
            "cell.yaml:9:15: cameras[0].calibration.height: not allowed beside 'file' (the "
            "calibration comes from the file)\n"
            "cell.yaml:10:19: cameras[0].calibration.intrinsics: not allowed beside 'file' (the "
            "calibration comes from the file)");
}

TEST_F(CellConfigTest, ControlCsv) {
  Write("good.csv",
        "# survey\nid,x,y,z,sx,sy,sz\n1,0,0,0,0,0,0\n2,100,0,0,0.1,0.1,0.1\n3,0,100,0\n");
  Result<CellConfig> cell = Parse(Cell(kCamera0 + kCamera1, "control: {file: good.csv}\n"));
  ASSERT_TRUE(cell.ok()) << cell.error().message;
  ASSERT_EQ(cell->control.size(), 3u);
  EXPECT_EQ(cell->control[2].xyz, Eigen::Vector3d(0, 100, 0));
  EXPECT_EQ(cell->control[1].sigma, Eigen::Vector3d(0.1, 0.1, 0.1));
  Write("bad.csv", "1,0,0,0\n2,abc,0,0\n3,0,0\n1,5,5,5\n4,0,0,0,-1,0,0\n");
  EXPECT_EQ(Errors(Cell(kCamera0 + kCamera1, "control: {file: bad.csv}\n")),
            "cell.yaml:19:17: control.file: bad.csv:2: column 2 (x): expected a number, got "
            "'abc'\n"
            "cell.yaml:19:17: control.file: bad.csv:3: expected 4 or 7 columns (id, x, y, z[, "
            "sx, sy, sz]), got 3\n"
            "cell.yaml:19:17: control.file: bad.csv:4: duplicate control target id 1\n"
            "cell.yaml:19:17: control.file: bad.csv:5: column 5 (sx): expected a number >= 0, "
            "got '-1'");
}

// Part targets (inline), target diameters and the synthetic scene; lines
// from 24 on follow Cell()'s text.
const std::string kPartAndScene =
    "targets:\n"                           // 24
    "  diameter: 8\n"                      // 25
    "  points:\n"                          // 26
    "    - {id: 11, xyz: [0, 0, 50]}\n"    // 27
    "    - {id: 12, xyz: [100, 0, 50]}\n"  // 28
    "scene:\n"                             // 29
    "  motion: {center: [1, 2, 3], axis: [0, 0, 2], rotation_deg_per_s: 6,"
    " oscillation_mm: [40, 0, 0], oscillation_period_s: 8}\n"  // 30
    "  signal_e: 2500\n"                                       // 31
    "  pixel_format: Mono16\n";                                // 32

TEST_F(CellConfigTest, PartTargetsAndScene) {
  Result<CellConfig> cell = Parse(Cell(kCamera0 + kCamera1, kControl + kPartAndScene));
  ASSERT_TRUE(cell.ok()) << cell.error().message;
  EXPECT_DOUBLE_EQ(cell->control_diameter, 10);  // the default
  EXPECT_DOUBLE_EQ(cell->targets_diameter, 8);
  ASSERT_EQ(cell->targets.size(), 2u);
  EXPECT_EQ(cell->targets[1].id, 12);
  EXPECT_EQ(cell->targets[1].xyz, Eigen::Vector3d(100, 0, 50));
  const SceneConfig& scene = cell->scene;
  EXPECT_EQ(scene.motion.center, Eigen::Vector3d(1, 2, 3));
  EXPECT_EQ(scene.motion.axis, Eigen::Vector3d(0, 0, 1));
  EXPECT_DOUBLE_EQ(scene.motion.rotation_deg_per_s, 6);
  EXPECT_EQ(scene.motion.oscillation_amplitude, Eigen::Vector3d(40, 0, 0));
  EXPECT_DOUBLE_EQ(scene.motion.oscillation_period_s, 8);
  EXPECT_DOUBLE_EQ(scene.signal_e, 2500);
  EXPECT_DOUBLE_EQ(scene.background_e, 100);
  EXPECT_EQ(scene.pixel_format, "Mono16");
  EXPECT_EQ(scene.bit_depth, 16);  // Mono16's default
  // Without the sections: no part targets, a scene standing still.
  Result<CellConfig> plain = Parse(Cell());
  ASSERT_TRUE(plain.ok());
  EXPECT_TRUE(plain->targets.empty());
  EXPECT_TRUE(plain->scene.motion.oscillation_amplitude.isZero());
  EXPECT_EQ(plain->scene.bit_depth, 8);
  // Diameter of the control targets; the part's from a CSV file.
  Write("part.csv", "id,x,y,z\n# the plate\n21,0,0,50\n22,10,0,50\n");
  cell = Parse(Cell(kCamera0 + kCamera1,
                    kControl + "  diameter: 20\ntargets: {file: part.csv, diameter: 6}\n"));
  ASSERT_TRUE(cell.ok()) << cell.error().message;
  EXPECT_DOUBLE_EQ(cell->control_diameter, 20);
  EXPECT_DOUBLE_EQ(cell->targets_diameter, 6);
  EXPECT_EQ(fs::path(cell->targets_file).filename(), "part.csv");
  ASSERT_EQ(cell->targets.size(), 2u);
  EXPECT_EQ(cell->targets[1].xyz, Eigen::Vector3d(10, 0, 50));
}

TEST_F(CellConfigTest, PartTargetProblems) {
  // An id of a control target, a duplicate, a sigma, a bad diameter.
  EXPECT_EQ(Errors(Cell(kCamera0 + kCamera1,
                        kControl + "  diameter: 0\n"
                                   "targets:\n"
                                   "  diameter: -1\n"
                                   "  points:\n"
                                   "    - {id: 2, xyz: [0, 0, 50]}\n"
                                   "    - {id: 11, xyz: [0, 0, 50], sigma: [1, 1, 1]}\n"
                                   "    - {id: 12, xyz: [0, 0, 50]}\n"
                                   "    - {id: 12, xyz: [5, 0, 50]}\n")),
            "cell.yaml:24:13: control.diameter: expected a positive number, got '0'\n"
            "cell.yaml:26:13: targets.diameter: expected a positive number, got '-1'\n"
            "cell.yaml:28:7: targets.points[0].id: part target id 2 is also a control target id "
            "(ids must be unique in the cell)\n"
            "cell.yaml:29:33: targets.points[1].sigma: unknown key (allowed here: id, xyz)\n"
            "cell.yaml:31:7: targets.points[3].id: duplicate part target id 12 (also "
            "targets.points[2])");
  // The CSV form: the control file's parser, without sigma columns.
  Write("part.csv", "21,0,0,50\n3,1,1,1\n22,0,0,50,1,1,1\n21,5,5,5\n23,x,0,0\n");
  EXPECT_EQ(Errors(Cell(kCamera0 + kCamera1, kControl + "targets: {file: part.csv}\n")),
            "cell.yaml:24:17: targets.file: part.csv:3: expected 4 columns (id, x, y, z; part "
            "targets have no sigma), got 7\n"
            "cell.yaml:24:17: targets.file: part.csv:4: duplicate part target id 21\n"
            "cell.yaml:24:17: targets.file: part.csv:5: column 2 (x): expected a number, got 'x'\n"
            "cell.yaml:24:17: targets.file: part.csv:2: part target id 3 is also a control "
            "target id (ids must be unique in the cell)");
  EXPECT_EQ(Errors(Cell(kCamera0 + kCamera1, kControl + "targets: {diameter: 5}\n")),
            "cell.yaml:24:10: targets: expected points (a sequence) or file (a CSV file)");
  EXPECT_EQ(Errors(Cell(kCamera0 + kCamera1, kControl + "targets: {file: none.csv}\n")),
            "cell.yaml:24:17: targets.file: file 'none.csv' does not exist (looked for " +
                (dir_ / "none.csv").string() + ")");
}

TEST_F(CellConfigTest, SceneProblems) {
  auto scene_errors = [&](const std::string& scene) {
    return Errors(Cell(kCamera0 + kCamera1, kControl + "scene: " + scene + "\n"));
  };
  EXPECT_EQ(scene_errors("{colour: red}"),
            "cell.yaml:24:9: scene.colour: unknown key (allowed here: motion, signal_e, "
            "background_e, read_noise_e, psf_sigma_px, pixel_format, bit_depth, full_well_e)");
  EXPECT_EQ(scene_errors("{pixel_format: Mono12, psf_sigma_px: 0.1, read_noise_e: -1}"),
            "cell.yaml:24:23: scene.pixel_format: expected one of Mono8, Mono16; got 'Mono12'\n"
            "cell.yaml:24:45: scene.psf_sigma_px: expected a number in [0.25, 20], got '0.1'\n"
            "cell.yaml:24:64: scene.read_noise_e: expected a number >= 0, got '-1'");
  EXPECT_EQ(scene_errors("{bit_depth: 12}"),
            "cell.yaml:24:20: scene.bit_depth: expected an integer in [8, 8], got '12'");
  EXPECT_EQ(scene_errors("{pixel_format: Mono16, bit_depth: 17}"),
            "cell.yaml:24:42: scene.bit_depth: expected an integer in [9, 16], got '17'");
  EXPECT_EQ(scene_errors("{signal_e: 3950, full_well_e: 4000}"),
            "cell.yaml:24:38: scene.full_well_e: must be larger than signal_e + background_e "
            "(4050.000000 e-), or every target saturates");
  EXPECT_EQ(scene_errors("{motion: {axis: [0, 0, 0], rotation_deg_per_s: fast}}"),
            "cell.yaml:24:24: scene.motion.axis: must not be the zero vector (the rotation axis)\n"
            "cell.yaml:24:55: scene.motion.rotation_deg_per_s: expected a number, got 'fast'");
  EXPECT_EQ(scene_errors("{motion: {oscillation_mm: [40, 0, 0], spin: 1}}"),
            "cell.yaml:24:34: scene.motion.oscillation_period_s: required when oscillation_mm is "
            "not zero\n"
            "cell.yaml:24:46: scene.motion.spin: unknown key (allowed here: center, axis, "
            "rotation_deg_per_s, oscillation_mm, oscillation_period_s)");
  EXPECT_EQ(scene_errors("{motion: {center: [0, 0], oscillation_period_s: 0}}"),
            "cell.yaml:24:26: scene.motion.center: expected a sequence of 3 numbers, got a "
            "sequence of 2\n"
            "cell.yaml:24:56: scene.motion.oscillation_period_s: expected a positive number, got "
            "'0'");
}

TEST_F(CellConfigTest, InconsistentSettings) {
  // Datum by control needs three targets.
  EXPECT_EQ(Errors(Cell(kCamera0 + kCamera1, "control: {points: [{id: 1, xyz: [0, 0, 0]}]}\n")),
            "cell.yaml:1:1: solver.datum: 'control' needs at least 3 control targets, the cell "
            "has 1 (add control.points or control.file, or choose datum 'fixed-cameras' or "
            "'free')");
  // Fixed cameras: two needed.
  std::string fixed0 = kCamera0 + "    fixed: true\n";
  EXPECT_EQ(Errors(Cell(fixed0 + kCamera1, "solver: {datum: fixed-cameras}\n")),
            "cell.yaml:20:17: solver.datum: 'fixed-cameras' needs at least 2 cameras with "
            "fixed: true (their base fixes the scale), the cell has 1");
  // Free network: nothing fixed.
  EXPECT_EQ(Errors(Cell(fixed0 + kCamera1, kControl + "solver: {datum: free}\n")),
            "cell.yaml:25:17: solver.datum: 'free' takes no fixed camera and no control target, "
            "but cameras cam0 are fixed and 3 control targets are given");
  // More cameras per set than the cell has; duplicate ids.
  std::string dup = kCamera1;
  EXPECT_EQ(
      Errors(Cell(kCamera0 + kCamera1 + dup, kControl + "sync: {min_cameras: 4}\n")),
      "cell.yaml:19:5: cameras[2].id: duplicate camera id 'cam1' (also cameras[1])\n"
      "cell.yaml:32:21: sync.min_cameras: 4 cameras needed per frame set, but the cell has 3");
  EXPECT_EQ(Errors(Cell(kCamera0 + kCamera1, kControl + "sync: {tolerance_us: 100}\n")),
            "cell.yaml:24:22: sync.tolerance_us: only used with mode 'timestamp' (mode is "
            "'sequence')");
  // Aravis needs exactly one way to find the camera.
  std::string aravis = kCamera0;
  aravis.replace(aravis.find("synthetic"), 9, "aravis");
  aravis.insert(aravis.find("    calibration"), "    settings: {serial: A1, address: 127.0.0.1}\n");
  EXPECT_EQ(Errors(Cell(aravis + kCamera1)),
            "cell.yaml:5:15: cameras[0].settings: an aravis camera is opened by exactly one of "
            "address, serial, user_id (2 given)");
}

TEST_F(CellConfigTest, AllProblemsAtOnce) {
  std::string cam = kCamera0;
  cam.replace(cam.find("fx: 1400"), 8, "fx: wide");
  cam.replace(cam.find("[0, 0, 3000]"), 12, "[0, 0]");
  const std::string message = Errors(Cell(cam + kCamera1, kControl + "logging: {level: loud}\n"));
  EXPECT_EQ(message,
            "cell.yaml:9:24: cameras[0].calibration.intrinsics.fx: expected a positive number, "
            "got 'wide'\n"
            "cell.yaml:10:55: cameras[0].pose.translation: expected a sequence of 3 numbers, got "
            "a sequence of 2\n"
            "cell.yaml:24:18: logging.level: expected one of trace, debug, info, warn, error, "
            "critical, off; got 'loud'");
}

TEST_F(CellConfigTest, UnreadableFile) {
  Result<CellConfig> r = LoadCellConfig((dir_ / "absent.yaml").string());
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().message, (dir_ / "absent.yaml").string() + ": cannot be read (no such file)");
}

}  // namespace
}  // namespace sepadj::config
