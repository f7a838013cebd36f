// Simulation of photogrammetric networks: cameras, targets and their image
// observations with a known truth, for tests, benchmarks and demos.
//
// World frame: right-handed, Z up, the object centred at the origin, unit
// mm (any unit works, the options are in the network's unit). The object is
// a "part" with depth: targets uniform in a box of object_size x object_size
// x 0.3 object_size, so that the geometry is not planar. Cameras stand at
// `distance` from the origin and look at it (cam_from_world from a look-at,
// OpenCV frame: x right, y down, z forward):
//
//   ring        evenly spread in azimuth at 20 deg elevation (around a part)
//   convergent  a spherical cap at 45 deg elevation (35/55 deg alternating
//               from 5 cameras), every other camera rolled 90 deg about its
//               axis; 4 cameras give the paper's network
//   overhead    above a cell looking down, 65 deg elevation (60/72 from 5)
//
// The focal length is 2400 px for a 2048 px image at distance 3000 and
// object_size 1000, and scales so that the object always covers the same
// part of the image. Intrinsics differ slightly between cameras unless they
// share one intrinsics group. Observations are the exact projections
// (Project() of core/camera/camera_model.h, both models) of the points that
// are in front of a camera and inside its image, kept with probability
// `visibility` and topped up so that every point is seen by >= 2 cameras and
// every camera sees >= min(8, points it can see) points; then Gaussian noise
// and gross errors are added. Start values (the `network`) are the truth
// perturbed by the start errors; `truth` holds the true values and exact
// observations, with the same cameras, points and observations in the same
// order.
//
// Weakly linked camera groups (camera_groups G > 1): the cameras split into
// G groups contiguous in azimuth (camera i in group i * G / cameras); each
// target belongs to the region of the group whose mean camera azimuth is
// nearest to the target's azimuth about Z, and only that group's cameras
// see it (a target is redrawn until two of them can). Then, for each pair
// of consecutive groups g, g + 1 (a chain: the last group is not linked to
// the first), the group_link_points targets of the two regions nearest in
// azimuth to the bisector of the two groups' mean azimuths (that two
// cameras of each group can see) become link targets, seen by the cameras
// of both groups (>= 2 rays kept in each). Link targets are the only ones
// that tie the groups together; fewer than 3 per pair would leave the
// relative position, orientation and scale of the groups free, so the
// options refuse them. Control points can be confined to one group's
// region (control_group; the hard case: the datum reaches the other groups
// only through the link targets); fixed cameras are the first cameras,
// i.e. in group 0. G = 1 draws the same random numbers as before: the same
// network for every seed.
//
// Randomness: one std::mt19937_64 seeded with `seed`, turned into uniform
// and normal variates by code of our own (not the std distributions, whose
// output the standard leaves to the library), so a seed gives the same
// network on any platform.
//
// Not for the real-time path: allocates freely.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "core/camera/camera_model.h"
#include "core/common/result.h"
#include "core/network/network.h"

namespace sepadj {

enum class SimLayout { kRing, kConvergent, kOverhead };

// kFixedControl: `control_points` points with sigma 0; kWeightedControl: the
// same with sigma control_sigma and the control value perturbed by
// N(0, control_sigma) per coordinate; kFixedCameras: the first
// `fixed_cameras` cameras fixed at their true pose.
enum class SimDatum { kFree, kFixedControl, kWeightedControl, kFixedCameras };

struct SimOptions {
  int cameras = 4;   // 2..16
  int points = 100;  // 10..10000
  SimLayout layout = SimLayout::kConvergent;
  CameraModel model = CameraModel::kOpenCv;
  bool distortion = true;           // realistic k1, k2, k3, p1, p2 (b1, b2)
  int width = 2048, height = 2048;  // px, 64..20000
  double object_size = 1000;        // extent of the target field (> 0)
  double distance = 3000;           // camera-to-centre (> object_size)
  double visibility = 1.0;          // probability a camera sees a point, (0, 1]
  double image_noise_px = 0.05;     // std dev of the Gaussian noise on u and v
  double sigma_px = 0.05;           // written as each observation's sigma_px
  SimDatum datum = SimDatum::kFree;
  int control_points = 6;       // control datums: 3..points, well spread
  double control_sigma = 0.01;  // weighted control, per coordinate (> 0)
  int fixed_cameras = 2;        // kFixedCameras: 2..cameras
  // Start errors: std dev per coordinate of unknown points (not control
  // points, whose start is their control value) and of camera centres, and
  // per axis of a small rotation of each camera (deg). Fixed cameras are not
  // perturbed.
  double start_point_error = 0;      // 0..object_size
  double start_position_error = 0;   // 0..distance / 10
  double start_angle_error_deg = 0;  // 0..10
  // Exactly round(fraction * observations) observations get an error of
  // length gross_error_px in a uniformly random image direction.
  double gross_error_fraction = 0;  // 0..0.5
  double gross_error_px = 5;        // > 0
  // Self-calibration: intrinsics names of `model` adjusted in all cameras.
  std::vector<std::string> adjust_intrinsics;
  // All cameras in intrinsics group "g0" with identical intrinsics.
  bool shared_intrinsics = false;
  // Weakly linked camera groups (see the top of this file): 1..cameras / 2
  // (>= 2 cameras per group); 1: one group, everything as before.
  int camera_groups = 1;
  // Targets seen by the cameras of both of two consecutive groups, per pair
  // (camera_groups > 1): >= 3, at most a quarter of the points per pair.
  int group_link_points = 5;
  // Control datums with camera_groups > 1: -1 control points spread over
  // the whole field, g in 0..camera_groups-1 all in group g's region (not
  // link targets).
  int control_group = -1;
  uint64_t seed = 1;

  // Says which option is out of range and what the range is.
  Status Validate() const;
};

struct SimulatedNetwork {
  Network network;                // start values (perturbed), noisy observations
  Network truth;                  // true values, exact observations
  std::vector<bool> gross_error;  // per observation: has a gross error
};

// Builds a network. The `network`'s meta records the options
// ({"kind": "simulated", "seed": ..., "options": {...}}); the truth's meta is
// {"kind": "truth", "seed": ..., "gross_error_observations": [indices into
// observations]}. Errors: invalid options, or a geometry in which some
// target cannot be seen by two cameras.
Result<SimulatedNetwork> SimulateNetwork(const SimOptions& options);

// Start-value presets, applied to the start_* fields:
//   "exact"  0
//   "warm"   frame-to-frame motion: 0.05 mm points and centres, 0.002 deg
//   "cold"   like Wang & Clarke's Table 4-1: 20 mm points, 50 mm centres,
//            2 deg
// Error for another name.
Status ApplyStartPreset(std::string_view name, SimOptions* options);

std::string_view LayoutName(SimLayout layout);  // "ring", "convergent", ...
std::optional<SimLayout> LayoutFromName(std::string_view name);
// "free", "fixed-control", "weighted-control", "fixed-cameras"
std::string_view DatumName(SimDatum datum);
std::optional<SimDatum> DatumFromName(std::string_view name);

// The options as a JSON object (for the network's meta).
nlohmann::json SimOptionsToJson(const SimOptions& options);

}  // namespace sepadj
