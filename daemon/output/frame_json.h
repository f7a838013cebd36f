// The JSON form of the outputs: one object per TargetFrame / CameraPose /
// Status sample, with the field names of daemon/idl/sepadj.idl. It is the
// line format of `sepadj listen --format jsonl`, of the results file (JSON
// Lines) and of tools/python/subscribe_targets.py, so that all three can
// be compared line by line. Doubles are written to round-trip exactly.
//
//   {"system_id": "demo-cell", "sequence": 17, "capture_time_ns": ...,
//    "publication_time_ns": ..., "flags": 0,
//    "targets": [{"id": 7, "xyz": [x, y, z], "covariance": [9 values, row-major],
//                 "rays": 4, "rms_px": 0.04, "flags": 1}],
//    "solver": {"iterations": 6, "converged": true, "sigma0": 1.01,
//               "max_correction": 1e-5,
//               "latency_us": {"sync": .., "centroid": .., "correspond": ..,
//                              "adjust": .., "total": ..}}}
// Not real-time (allocation).
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "daemon/output/frame_output.h"

namespace sepadj::output {

nlohmann::json FrameToJson(const std::string& system_id, const FrameOutput& frame);
nlohmann::json StatusToJson(const std::string& system_id, const StatusOutput& status);
nlohmann::json PoseToJson(const std::string& system_id, const std::string& camera_id,
                          uint64_t sequence, int64_t capture_time_ns, const CameraPoseOutput& pose);
std::string_view StateName(DaemonState state);

}  // namespace sepadj::output
