// Semantic validation of a network (shared/spec/network-format.md): every
// check that does not need the JSON text, so that an in-memory network (a
// simulation, the pipeline's warm start) is held to the same rules as a file.
//
// Messages use JSON paths as if the network came from a file, with cameras
// and points named by their index in the network, e.g.
//   net.json: observations[17].camera: index 5 is out of range (2 cameras)
// All problems are reported at once: one problem gives one line
// "SOURCE: PATH: MESSAGE"; several give a first line "N problems in SOURCE:"
// followed by one such line each (at most kMaxListedProblems, then a count).
//
// Checks (a failed check is an error; nothing may be solved then):
//  - fields: non-empty unique camera ids, unique point ids, width/height > 0,
//    finite numbers everywhere, fx, fy, c_mm > 0, pixel_size_mm > 0 for the
//    photogrammetric model and absent (zero) for opencv, adjust_intrinsics
//    indices in range and unique, intrinsics_group members identical in
//    model, width, height, starting intrinsics and adjust_intrinsics,
//    sigma_px > 0, control sigma >= 0, observation indices in range;
//  - geometry: a point with an adjusted coordinate is seen by >= 2 distinct
//    cameras (a fully fixed control point may be seen by one); a camera with
//    an adjusted pose sees >= 3 distinct points; every observed point is in
//    front of its camera (z > 0 in the OpenCV camera frame) at the starting
//    values; redundancy >= 1; the datum (below).
//
// Datum (spec "Datum"). A free network (no fixed camera, no control point)
// must be connected: one block of cameras and points tied by observations.
// Otherwise each connected part must have its 7 similarity freedoms fixed.
// A connected network must also not be weakly linked: cameras that share
// >= 3 points form blocks; for every split of the blocks into two sides
// (all splits up to 10 blocks, else each block against the rest), the
// points seen from both sides plus one side's own control points and fixed
// cameras must fix that side's similarity relative to the other (e.g. two
// camera groups joined by 2 points: the rotation about their line is free).
// The blocks only choose the splits tested; a reported split is a real
// freedom of the normal equations.
// The test is the rank of the Jacobian of the constraints with respect to a
// small similarity of the world about the centroid c of the constraining
// points, with translation t, rotation w and scale s, made dimensionless by
// the part's extent L:
//
//   dX = L tau + w x (X - c) + s (X - c)         tau = t / L
//
//                 tau      w                s
//   control X:  [ I    -[X - c]x / L   (X - c) / L ]   3 rows per control
//   fixed cam:  [ I    -[C - c]x / L   (C - c) / L ]   3 rows, its centre C
//               [ 0     I               0          ]   3 rows, orientation
//
// (each control coordinate, fixed or weighted, constrains; a fixed camera
// fixes its centre and orientation). Rank < 7 (singular values below 1e-9
// of the largest) leaves the null space free; it is decoded into words:
// translations (null space of the tau columns), rotations about axes
// through points (null space of the tau, w columns, less the translations)
// and the scale, plus a hint for the usual causes.
//
// Not real-time safe (allocates; O(observations log) plus one small SVD).
#pragma once

#include <string>
#include <vector>

#include "core/common/result.h"
#include "core/network/network.h"

namespace sepadj {

// Checks `network` as described above. `source_name` (usually the path of
// the file the network came from) prefixes every message.
Status ValidateNetwork(const Network& network, const std::string& source_name);

// --- For network_io.cc (and tests) ----------------------------------------
namespace internal {

inline constexpr int kMaxListedProblems = 100;

struct Problem {
  std::string path;  // JSON path, e.g. "cameras[3].intrinsics.fx"; may be empty
  std::string message;
};

enum class CheckScope {
  kFields,  // per-item and id checks only (used while a file has parse errors)
  kAll,     // kFields plus geometry and datum
};

// What the parser could not read (empty vectors: everything was read).
struct SkipItems {
  // Items not read at all: no check looks at them.
  std::vector<bool> cameras, points, observations;
  // Cameras with some field not read: their own field checks run (the caller
  // drops the messages at the unread paths) but they take no part in the
  // intrinsics_group comparison.
  std::vector<bool> camera_groups;
  // Points whose id was not read: left out of the duplicate-id check.
  std::vector<bool> point_ids;
};

void CollectNetworkProblems(const Network& network, CheckScope scope, const SkipItems* skip,
                            std::vector<Problem>* problems);

// The message of a Status/Error for `problems` (format above); "" if none.
std::string FormatProblems(const std::vector<Problem>& problems, const std::string& source_name);

// Shortest decimal text that reads back as the same double ("0.1", "2400").
std::string FormatNumber(double value);

}  // namespace internal
}  // namespace sepadj
