// Reading and writing the JSON files of shared/spec/network-format.md:
// networks (`sepadj.network/1`) and results (`sepadj.result/1`).
//
// Reading is strict: unknown keys, missing or mistyped fields, duplicate
// keys in one object (file input only), ids that do not resolve and every
// check of ValidateNetwork (validate.h) are errors, all reported at once,
// each line "SOURCE: JSON-PATH: what is wrong and what to do", e.g.
//   net.json: observations[17].camera: unknown camera "cam9" (cameras are: cam0, cam1)
// JSON syntax errors are reported as "SOURCE:LINE:COLUMN: JSON syntax error: ...".
// When a file has structural problems (types, keys, ids), the per-field
// checks of ValidateNetwork still run on everything that was read (never on
// a default standing in for an unread value); the geometry and datum checks
// run once the structure is sound. Problems are listed in document order.
//
// In memory (network.h): poses are cam_from_world. A pose given as
// center + omega_phi_kappa_deg becomes R = diag(1,-1,-1) M(omega, phi, kappa),
// t = -R X0; rotation_vector is Rodrigues. Intrinsics go into
// Intrinsics::values by IntrinsicIndex, optional keys default to 0;
// sigma_px (number or [su, sv]) to Observation::sigma_px (default 1);
// a point's xyz is both its starting estimate (Point::xyz) and, for a control
// point, the control value (ControlPoint::xyz). `meta` is kept verbatim.
//
// Writing: NetworkToJson writes poses as rotation_vector/translation, every
// intrinsics key of the model, sigma_px as a number when su == sv, and for a
// control point its control value as xyz (a solved estimate of a weighted
// control point is not kept). NetworkFromJson(NetworkToJson(n)) == n, the
// rotation to round-off. Objects are written with sorted keys.
//
// Result files: exactly the spec's keys, plus two documented extensions for
// values that have no number to write:
//   - a point or camera whose normal block was singular (PointSolution /
//     CameraSolution::flagged) gets "flagged": true, and its covariance /
//     sigma_* are written as zeros (they are not meaningful; zeros elsewhere
//     mean "fixed");
//   - an observation that was not used (ObservationSolution::used == false,
//     e.g. dropped as an outlier) gets "used": false; a non-finite residual
//     of such an observation is written as [0, 0].
// Any other non-finite number means the solution is invalid: ResultToJson
// writes it as null (nlohmann's default) and WriteResultFile refuses to write
// the file, returning an Error that names the JSON paths.
//
// Nothing here is real-time safe (allocation, file I/O). No exception leaves
// these functions.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "core/adjust/summary.h"
#include "core/common/result.h"
#include "core/geometry/rigid.h"
#include "core/network/network.h"

namespace sepadj {

inline constexpr const char* kNetworkFormat = "sepadj.network/1";
inline constexpr const char* kResultFormat = "sepadj.result/1";

// Parses and validates. `source_name` (usually the file path) prefixes every
// message.
Result<Network> NetworkFromJson(const nlohmann::json& j, const std::string& source_name);

// Reads, parses and validates a network file; also reports JSON syntax
// errors with line:column, and keys that appear twice in one object.
Result<Network> ReadNetworkFile(const std::string& path);

// The network as a `sepadj.network/1` document (see above).
nlohmann::json NetworkToJson(const Network& network);

// Writes NetworkToJson(network) (2-space indented). Errors: a non-finite
// number in the network, or the file cannot be written. The file is written
// to "path.tmp" and renamed, so a reader never sees half a file.
Status WriteNetworkFile(const std::string& path, const Network& network);

// The `sepadj.result/1` document of a solved network and its solution
// (Solution vectors parallel to the network's; missing entries are written
// as defaults).
nlohmann::json ResultToJson(const Network& solved, const Solution& solution);

// Writes ResultToJson. Errors: solution vectors not parallel to the network,
// a non-finite number (see above), or the file cannot be written.
Status WriteResultFile(const std::string& path, const Network& solved, const Solution& solution);

// A pose with all four keys: rotation_vector, translation (OpenCV frame),
// center, omega_phi_kappa_deg (photogrammetric).
nlohmann::json PoseToJson(const Rigid3& cam_from_world);

// One pose object of a network file (exactly one of the two forms), as
// cam_from_world; messages are prefixed with `source_name`.
Result<Rigid3> PoseFromJson(const nlohmann::json& pose, const std::string& source_name);

}  // namespace sepadj
