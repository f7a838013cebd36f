#include "drivers/player/ground_truth.h"

#include <algorithm>
#include <cmath>

#include "core/geometry/rotation.h"
#include "drivers/player/recording.h"

namespace sepadj::drivers {
namespace {

using nlohmann::json;

json Vec(const Eigen::Vector3d& v) { return json::array({v.x(), v.y(), v.z()}); }

// Field readers: each returns false and sets *error naming `path`.
bool ReadVec(const json& j, const std::string& path, Eigen::Vector3d* out, std::string* error) {
  if (!j.is_array() || j.size() != 3 || !j[0].is_number() || !j[1].is_number() ||
      !j[2].is_number()) {
    *error = path + ": expected 3 numbers";
    return false;
  }
  *out = {j[0].get<double>(), j[1].get<double>(), j[2].get<double>()};
  if (!out->allFinite()) {
    *error = path + ": not finite";
    return false;
  }
  return true;
}

const json* Field(const json& object, const std::string& path, const char* key,
                  std::string* error) {
  if (!object.is_object()) {
    *error = path + ": expected an object";
    return nullptr;
  }
  const auto it = object.find(key);
  if (it == object.end()) {
    *error = path + ": missing \"" + key + "\"";
    return nullptr;
  }
  return &*it;
}

bool ReadInt(const json& object, const std::string& path, const char* key, int64_t* out,
             std::string* error) {
  const json* j = Field(object, path, key, error);
  if (j == nullptr) return false;
  if (!j->is_number_integer()) {
    *error = path + "." + key + ": expected an integer";
    return false;
  }
  *out = j->get<int64_t>();
  return true;
}

bool ReadNumber(const json& object, const std::string& path, const char* key, double* out,
                std::string* error) {
  const json* j = Field(object, path, key, error);
  if (j == nullptr) return false;
  if (!j->is_number() || !std::isfinite(j->get<double>())) {
    *error = path + "." + key + ": expected a finite number";
    return false;
  }
  *out = j->get<double>();
  return true;
}

}  // namespace

const GroundTruthPoint* GroundTruthFrame::Find(int64_t id) const {
  for (const GroundTruthPoint& p : points) {
    if (p.id == id) return &p;
  }
  return nullptr;
}

const GroundTruthFrame* GroundTruth::FindSequence(uint64_t sequence) const {
  // Usually frame k has sequence k.
  if (sequence < frames.size() && frames[sequence].sequence == sequence) return &frames[sequence];
  const auto it =
      std::lower_bound(frames.begin(), frames.end(), sequence,
                       [](const GroundTruthFrame& f, uint64_t s) { return f.sequence < s; });
  return it != frames.end() && it->sequence == sequence ? &*it : nullptr;
}

GroundTruth GroundTruthOfScene(const MovingScene& scene, double frame_rate_hz, uint64_t frames) {
  GroundTruth truth;
  truth.frame_rate_hz = frame_rate_hz;
  for (const MovingTarget& t : scene.targets())
    truth.targets.push_back({t.id, t.on_part, t.diameter});
  std::vector<SceneTargetState> states;
  truth.frames.reserve(frames);
  for (uint64_t k = 0; k < frames; ++k) {
    GroundTruthFrame f;
    f.sequence = k;
    f.time_s = static_cast<double>(k) / frame_rate_hz;
    f.world_from_part = scene.PartPose(f.time_s);
    scene.TargetsAt(f.time_s, &states);
    f.points.reserve(states.size());
    for (const SceneTargetState& s : states) f.points.push_back({s.id, s.xyz});
    truth.frames.push_back(std::move(f));
  }
  return truth;
}

json GroundTruthToJson(const GroundTruth& truth) {
  json targets = json::array();
  for (const GroundTruthTarget& t : truth.targets) {
    targets.push_back({{"id", t.id}, {"on_part", t.on_part}, {"diameter", t.diameter}});
  }
  json frames = json::array();
  for (const GroundTruthFrame& f : truth.frames) {
    json points = json::array();
    for (const GroundTruthPoint& p : f.points)
      points.push_back({{"id", p.id}, {"xyz", Vec(p.xyz)}});
    frames.push_back({{"sequence", f.sequence},
                      {"time_s", f.time_s},
                      {"world_from_part",
                       {{"rotation_vector", Vec(VectorFromRotation(f.world_from_part.rotation))},
                        {"translation", Vec(f.world_from_part.translation)}}},
                      {"points", std::move(points)}});
  }
  return {{"format", kGroundTruthFormat},
          {"frame_rate_hz", truth.frame_rate_hz},
          {"targets", std::move(targets)},
          {"frames", std::move(frames)}};
}

Result<GroundTruth> GroundTruthFromJson(const json& j, const std::string& where) {
  std::string error;
  auto fail = [&]() { return Error{where + ": " + error}; };
  const std::string root = "ground_truth";
  const json* format = Field(j, root, "format", &error);
  if (format == nullptr) return fail();
  if (!format->is_string() || format->get<std::string>() != kGroundTruthFormat) {
    return Error{where + ": ground_truth.format: expected \"" + std::string(kGroundTruthFormat) +
                 "\", got " + format->dump()};
  }
  GroundTruth truth;
  if (!ReadNumber(j, root, "frame_rate_hz", &truth.frame_rate_hz, &error)) return fail();
  const json* targets = Field(j, root, "targets", &error);
  if (targets == nullptr) return fail();
  if (!targets->is_array()) return Error{where + ": ground_truth.targets: expected an array"};
  for (std::size_t i = 0; i < targets->size(); ++i) {
    const std::string path = root + ".targets[" + std::to_string(i) + "]";
    const json& t = (*targets)[i];
    GroundTruthTarget target;
    if (!ReadInt(t, path, "id", &target.id, &error) ||
        !ReadNumber(t, path, "diameter", &target.diameter, &error)) {
      return fail();
    }
    const json* on_part = Field(t, path, "on_part", &error);
    if (on_part == nullptr) return fail();
    if (!on_part->is_boolean())
      return Error{where + ": " + path + ".on_part: expected true or false"};
    target.on_part = on_part->get<bool>();
    truth.targets.push_back(target);
  }
  const json* frames = Field(j, root, "frames", &error);
  if (frames == nullptr) return fail();
  if (!frames->is_array()) return Error{where + ": ground_truth.frames: expected an array"};
  for (std::size_t i = 0; i < frames->size(); ++i) {
    const std::string path = root + ".frames[" + std::to_string(i) + "]";
    const json& f = (*frames)[i];
    GroundTruthFrame frame;
    int64_t sequence = 0;
    if (!ReadInt(f, path, "sequence", &sequence, &error) ||
        !ReadNumber(f, path, "time_s", &frame.time_s, &error)) {
      return fail();
    }
    if (sequence < 0) return Error{where + ": " + path + ".sequence: must be >= 0"};
    frame.sequence = static_cast<uint64_t>(sequence);
    if (!truth.frames.empty() && frame.sequence <= truth.frames.back().sequence) {
      return Error{where + ": " + path + ".sequence: " + std::to_string(sequence) +
                   " does not follow " + std::to_string(truth.frames.back().sequence) +
                   " (frames must be in increasing sequence)"};
    }
    const json* pose = Field(f, path, "world_from_part", &error);
    if (pose == nullptr) return fail();
    const std::string pose_path = path + ".world_from_part";
    const json* rv = Field(*pose, pose_path, "rotation_vector", &error);
    const json* tr = rv != nullptr ? Field(*pose, pose_path, "translation", &error) : nullptr;
    Eigen::Vector3d rotation_vector;
    if (tr == nullptr || !ReadVec(*rv, pose_path + ".rotation_vector", &rotation_vector, &error) ||
        !ReadVec(*tr, pose_path + ".translation", &frame.world_from_part.translation, &error)) {
      return fail();
    }
    frame.world_from_part.rotation = RotationFromVector(rotation_vector);
    const json* points = Field(f, path, "points", &error);
    if (points == nullptr) return fail();
    if (!points->is_array()) return Error{where + ": " + path + ".points: expected an array"};
    for (std::size_t k = 0; k < points->size(); ++k) {
      const std::string ppath = path + ".points[" + std::to_string(k) + "]";
      GroundTruthPoint p;
      if (!ReadInt((*points)[k], ppath, "id", &p.id, &error)) return fail();
      const json* xyz = Field((*points)[k], ppath, "xyz", &error);
      if (xyz == nullptr || !ReadVec(*xyz, ppath + ".xyz", &p.xyz, &error)) return fail();
      frame.points.push_back(p);
    }
    truth.frames.push_back(std::move(frame));
  }
  return truth;
}

Result<GroundTruth> ReadGroundTruth(const std::string& recording_dir) {
  Result<Manifest> manifest = ReadManifest(recording_dir);
  if (!manifest.ok()) return manifest.error();
  const std::string where = recording_dir + "/manifest.json";
  if (manifest->ground_truth.is_null()) {
    return Error{where +
                 ": recording has no ground truth (ground_truth is null; only recordings "
                 "made by `sepadj simulate --recording` have one)"};
  }
  return GroundTruthFromJson(manifest->ground_truth, where);
}

}  // namespace sepadj::drivers
