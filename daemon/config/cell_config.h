// The cell file (YAML): everything sepadjd needs to measure one cell —
// system id; cameras (driver and its settings, calibration inline or
// imported from an OpenCV cv::FileStorage file, starting pose); detection;
// control targets (inline or CSV) and the part's targets (inline or CSV,
// their nominal start coordinates); the synthetic scene (the part's motion
// and the rendering, used by synthetic cameras only); solver; frame-set
// sync; outputs (DDS and results file); logging. config/example-cell.yaml is the annotated
// reference of every key; config/demo.yaml is the embedded default.
//
// Reading is strict and reports every problem at once, one line each,
// "FILE:LINE:COLUMN: PATH: what is wrong", e.g.
//   cell.yaml:23:5: cameras[1].settings.exposure_us: expected a positive number, got 'fast'
// LINE and COLUMN are 1-based and point at the offending value (for a
// missing key: at the mapping that lacks it). Classes of problems: YAML
// syntax, unknown or duplicate keys, wrong types, values out of range or
// not among the allowed words, missing required keys, files that do not
// exist or cannot be read (calibration, control CSV, DDS profile, results
// directory), and inconsistent settings (datum without enough control
// targets or fixed cameras, duplicate ids, sync that needs more cameras
// than the cell has, ...). Relative paths in the file are relative to the
// directory of the cell file; the loaded config holds absolute paths.
//
// Units: exposure_us in microseconds, gain_db in decibel, frame_rate_hz in
// hertz, coordinates and sigmas in the cell's unit (that of the control
// targets, usually mm), times as their suffix says.
//
// Driver settings are validated here against the key set of each backend
// (aravis, libcamera, player, synthetic) so that a typo fails before
// anything opens; the drivers of drivers/ take them as typed values.
//
// Not real-time (allocation, file I/O); used at start-up and on reload.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "core/adjust/summary.h"
#include "core/common/result.h"
#include "core/network/network.h"
#include "core/sim/moving_scene.h"

namespace sepadj::config {

enum class Driver { kAravis, kLibcamera, kPlayer, kSynthetic };
std::string_view DriverName(Driver driver);

// Settings of one camera's frame source. Which keys a driver accepts:
//   aravis:    address | serial | user_id (exactly one), pixel_format,
//              exposure_us, gain_db, trigger, frame_rate_hz, packet_size,
//              packet_delay_ns, socket_buffer
//   libcamera: camera_id | model (exactly one), pixel_format (Mono8 only),
//              exposure_us, gain_db, frame_rate_hz
//   player:    recording (an existing directory, required),
//              recording_camera (default: the camera's id), pace, loop
//   synthetic: frame_rate_hz, seed, noise_px
// 0 / empty means "the driver's default".
struct DriverSettings {
  std::string address, serial, user_id;  // aravis
  std::string camera_id, model;          // libcamera
  std::string recording;                 // player (absolute path)
  std::string recording_camera;
  std::string pace = "recorded";  // player: recorded | max
  bool loop = false;
  std::string pixel_format = "Mono8";  // Mono8 | Mono12 | Mono16
  double exposure_us = 0;
  double gain_db = 0;
  std::string trigger = "free-run";  // free-run | software | line0..line3
  double frame_rate_hz = 0;
  int packet_size = 0;  // bytes, 576..9216; 0: negotiated
  int packet_delay_ns = 0;
  std::string socket_buffer = "auto";  // auto | fixed
  uint64_t seed = 1;                   // synthetic
  double noise_px = 0.02;              // synthetic: centroid noise of the network-based
                                       // frame pipeline, px (the rendered source takes
                                       // its noise from scene:)

  bool operator==(const DriverSettings&) const = default;
};

struct CameraConfig {
  std::string id;
  Driver driver = Driver::kSynthetic;
  DriverSettings settings;
  // Interior orientation, image size and starting pose, as the solver uses
  // them (camera.id == id).
  Camera camera;
  std::string calibration_file;  // absolute path, empty when inline
};

struct DetectionConfig {
  int threshold = 40;            // grey level above background, 1..65535
  double min_diameter_px = 3;    // > 0
  double max_diameter_px = 40;   // > min_diameter_px
  double min_circularity = 0.6;  // (0, 1]
  int max_targets_per_camera = 512;
};

struct ControlTarget {
  int64_t id = 0;
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();
  Eigen::Vector3d sigma = Eigen::Vector3d::Zero();  // 0: coordinate fixed
};

// A target on the moving part: its id and nominal start coordinates (the
// pipeline tracks it from there; in the synthetic scene, its position at
// t = 0). Ids are unique among control and part targets together.
struct PartTarget {
  int64_t id = 0;
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();
};

// The synthetic scene (`scene:`), read and validated whatever the drivers,
// used only by `driver: synthetic` cameras and `sepadj simulate
// --recording`. The part moves as core/sim/moving_scene.h describes
// (`oscillation_mm` is PartMotion::oscillation_amplitude, in the cell's
// unit). Rendering as core/sim/target_renderer.h: signal and background in
// electrons, read noise in e- rms, Gaussian blur sigma in pixels, the
// format and its significant bits, the full well (e-). Target normals are
// not configured: each target faces the mean of the camera centres
// (SceneFromCell, daemon/config/scene_from_cell.h).
struct SceneConfig {
  PartMotion motion;                   // default: the part stands still
  double signal_e = 2000;              // > 0
  double background_e = 100;           // >= 0
  double read_noise_e = 5;             // >= 0
  double psf_sigma_px = 0.8;           // [0.25, 20]
  std::string pixel_format = "Mono8";  // Mono8 | Mono16
  int bit_depth = 8;                   // Mono8: 8; Mono16: 9..16 (default 16)
  double full_well_e = 4000;           // > signal_e + background_e
};

enum class Datum { kControl, kFixedCameras, kFree };
std::string_view DatumName(Datum datum);

struct SolverConfig {
  Method method = Method::kAccelerated;
  int max_iterations = 30;
  double time_budget_us = 2000;  // 0: none
  double tolerance = 1e-7;       // relative decrease of phi
  Datum datum = Datum::kControl;
  double outlier_threshold = 4.0;
  bool drop_outliers = false;
};

struct SyncConfig {
  std::string mode = "sequence";       // sequence | timestamp
  double tolerance_us = 500;           // timestamp mode
  double max_wait_ms = 20;             // a set incomplete after this is handled by `incomplete`
  std::string incomplete = "partial";  // drop | partial
  int min_cameras = 2;
};

// Correspondence: how the cell's targets are found again in each frame
// set, and whether targets not in the cell file are measured too.
struct CorrespondenceConfig {
  double gate_px = 3;  // > 0: largest distance of a detection from a predicted target
  // Slots for targets that are not in the cell file, found by multi-view
  // matching and given new ids (above every cell id); 0: off.
  int new_targets = 0;          // 0..4096
  int new_target_timeout = 10;  // frame sets unseen before a new target's id is retired
  // A labelled ray this many times the median normalised residual off its
  // target after the solve loses its label, and the frame set is solved
  // again without it (PipelineOptions::max_ray_residual_ratio); 0: off.
  double max_ray_residual_ratio = 10;  // 0, or > 1

  bool operator==(const CorrespondenceConfig&) const = default;
};

struct DdsConfig {
  bool enabled = true;
  int domain = 0;                        // 0..232
  std::string topic_prefix = "sepadj_";  // letters, digits, '_', '/'
  std::string reliability = "reliable";  // reliable | best-effort
  int history_depth = 8;                 // 1..10000
  double deadline_ms = 0;                // 0: none
  std::string profile;                   // absolute path of a Cyclone XML, empty: none
  int queue_capacity = 64;               // frames, 1..4096
};

struct OutputsConfig {
  DdsConfig dds;
  std::string results_file;  // absolute path, empty: none (JSON Lines)
};

struct LoggingConfig {
  std::string level = "info";       // trace | debug | info | warn | error | critical | off
  double frame_messages_per_s = 1;  // rate limit of frame-path messages, > 0
};

struct CellConfig {
  std::string source;  // the file it was read from
  std::string system_id;
  std::vector<CameraConfig> cameras;
  DetectionConfig detection;
  std::vector<ControlTarget> control;
  std::string control_file;      // absolute path, empty when inline
  double control_diameter = 10;  // control.diameter, cell unit, > 0
  // The part's targets (`targets:`), empty when the section is absent.
  std::vector<PartTarget> targets;
  std::string targets_file;      // absolute path, empty when inline
  double targets_diameter = 10;  // targets.diameter, cell unit, > 0
  SceneConfig scene;
  SolverConfig solver;
  SyncConfig sync;
  CorrespondenceConfig correspondence;
  OutputsConfig outputs;
  LoggingConfig logging;
};

// Parses `yaml_text`; `source_name` prefixes messages, `base_dir` resolves
// relative paths. The error lists every problem, one per line.
Result<CellConfig> ParseCellConfig(const std::string& yaml_text, const std::string& source_name,
                                   const std::string& base_dir);

// Reads and parses a cell file.
Result<CellConfig> LoadCellConfig(const std::string& path);

// The calibration snapshot of a recording made of this cell: its cameras
// and control targets as a network (sepadj.network/1, no observations).
Network CalibrationSnapshot(const CellConfig& cell);

}  // namespace sepadj::config
