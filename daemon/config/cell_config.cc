#include "daemon/config/cell_config.h"

#include <yaml-cpp/yaml.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "core/geometry/rotation.h"
#include "daemon/config/opencv_calibration.h"
#include "daemon/config/yaml_checker.h"

namespace sepadj::config {
namespace fs = std::filesystem;

std::string_view DriverName(Driver driver) {
  switch (driver) {
    case Driver::kAravis:
      return "aravis";
    case Driver::kLibcamera:
      return "libcamera";
    case Driver::kPlayer:
      return "player";
    case Driver::kSynthetic:
      return "synthetic";
  }
  return "?";
}

std::string_view DatumName(Datum datum) {
  switch (datum) {
    case Datum::kControl:
      return "control";
    case Datum::kFixedCameras:
      return "fixed-cameras";
    case Datum::kFree:
      return "free";
  }
  return "?";
}

namespace {

constexpr double kPi = 3.14159265358979323846;

class CellParser {
 public:
  CellParser(std::string source, std::string base_dir)
      : c_(std::move(source)), base_dir_(std::move(base_dir)) {}

  Result<CellConfig> Parse(const std::string& text);

 private:
  std::string Resolve(const std::string& p) const {
    const fs::path path(p);
    return (path.is_absolute() ? path : fs::path(base_dir_) / path).lexically_normal().string();
  }
  // An existing regular file (or directory when `directory`).
  std::optional<std::string> ExistingPath(const YAML::Node& node, const std::string& path,
                                          bool directory);

  void ParseCamera(const YAML::Node& node, const std::string& path, CameraConfig* camera);
  void ParseSettings(const YAML::Node& node, const std::string& path, Driver driver,
                     const std::string& camera_id, DriverSettings* s);
  void ParseCalibration(const YAML::Node& node, const std::string& path, Camera* camera,
                        std::string* file);
  void ParseIntrinsics(const YAML::Node& node, const std::string& path, CameraModel model,
                       Intrinsics* k);
  void ParsePose(const YAML::Node& node, const std::string& path, Rigid3* cam_from_world);
  void ParseDetection(const YAML::Node& node, const std::string& path, DetectionConfig* d);
  // Where a target was given, for messages about it after reading.
  struct TargetPlace {
    YAML::Mark mark;
    std::string path;
    std::string prefix;  // "part.csv:4: " for a CSV line, else empty
  };
  // control: and targets: share their forms (points or a CSV file, and a
  // diameter); `control` selects the keys (sigma) and the messages.
  struct TargetList {
    bool control = true;
    std::vector<ControlTarget>* out = nullptr;
    std::vector<TargetPlace>* places = nullptr;  // may be null
    std::string* file = nullptr;
    double* diameter = nullptr;
    bool* read_ok = nullptr;
    const char* Kind() const { return control ? "control target" : "part target"; }
  };
  void ParseTargetList(const YAML::Node& node, const std::string& path, const TargetList& list);
  void ReadTargetCsv(const YAML::Node& at, const std::string& path, const std::string& file,
                     const TargetList& list);
  void ParseScene(const YAML::Node& node, const std::string& path, SceneConfig* scene);
  void ParseMotion(const YAML::Node& node, const std::string& path, PartMotion* motion);
  void ParseSolver(const YAML::Node& node, const std::string& path, SolverConfig* s);
  void ParseSync(const YAML::Node& node, const std::string& path, SyncConfig* s);
  void ParseCorrespondence(const YAML::Node& node, const std::string& path,
                           CorrespondenceConfig* c);
  void ParseOutputs(const YAML::Node& node, const std::string& path, OutputsConfig* o);
  void ParseLogging(const YAML::Node& node, const std::string& path, LoggingConfig* l);
  void CheckConsistency(const YAML::Node& root, const CellConfig& cell);

  template <class T, class U>
  static void Set(const std::optional<U>& v, T* out) {
    if (v) *out = static_cast<T>(*v);
  }

  YamlChecker c_;
  std::string base_dir_;
  bool cameras_read_ = false;  // the cameras sequence could be read
  bool control_read_ = true;   // the control targets could be read
  bool targets_read_ = true;   // the part targets could be read
  std::vector<TargetPlace> target_places_;
};

std::optional<std::string> CellParser::ExistingPath(const YAML::Node& node, const std::string& path,
                                                    bool directory) {
  const std::optional<std::string> text = c_.String(node, path);
  if (!text) return std::nullopt;
  const std::string resolved = Resolve(*text);
  std::error_code ec;
  const fs::file_status st = fs::status(resolved, ec);
  if (!fs::exists(st)) {
    c_.Report(node.Mark(), path,
              std::string(directory ? "directory" : "file") + " '" + *text + "' does not exist" +
                  (resolved != *text ? " (looked for " + resolved + ")" : ""));
    return std::nullopt;
  }
  if (directory ? !fs::is_directory(st) : !fs::is_regular_file(st)) {
    c_.Report(node.Mark(), path,
              "'" + *text + "' is not a " + (directory ? "directory" : "regular file"));
    return std::nullopt;
  }
  return resolved;
}

Result<CellConfig> CellParser::Parse(const std::string& text) {
  YAML::Node root;
  try {
    root = YAML::Load(text);
  } catch (const YAML::Exception& e) {
    c_.Report(e.mark, "", "YAML syntax error: " + e.msg);
    return Error{c_.Message()};
  }
  CellConfig cell;
  cell.source = c_.source();
  if (!root.IsDefined() || root.IsNull()) {
    c_.Report(YAML::Mark::null_mark(), "", "the file is empty; expected a cell description");
    return Error{c_.Message()};
  }
  if (!c_.Mapping(root, "",
                  {"system_id", "cameras", "detection", "control", "targets", "scene", "solver",
                   "sync", "correspondence", "outputs", "logging"})) {
    return Error{c_.Message()};
  }
  Set(c_.String(c_.Get(root, "", "system_id", true), "system_id"), &cell.system_id);

  const YAML::Node cameras = c_.Get(root, "", "cameras", true);
  if (cameras.IsDefined()) {
    if (!cameras.IsSequence() || cameras.size() == 0) {
      c_.Report(cameras.Mark(), "cameras",
                "expected a non-empty sequence of cameras, got " + YamlChecker::Describe(cameras));
    } else {
      cameras_read_ = true;
      for (size_t i = 0; i < cameras.size(); ++i) {
        CameraConfig camera;
        ParseCamera(cameras[i], IndexPath("cameras", i), &camera);
        for (size_t j = 0; j < cell.cameras.size(); ++j) {
          if (!camera.id.empty() && cell.cameras[j].id == camera.id) {
            c_.Report(cameras[i].Mark(), KeyPath(IndexPath("cameras", i), "id"),
                      "duplicate camera id '" + camera.id + "' (also cameras[" + std::to_string(j) +
                          "])");
          }
        }
        cell.cameras.push_back(std::move(camera));
      }
    }
  }
  if (const YAML::Node n = c_.Get(root, "", "detection"); n.IsDefined()) {
    ParseDetection(n, "detection", &cell.detection);
  }
  if (const YAML::Node n = c_.Get(root, "", "control"); n.IsDefined()) {
    ParseTargetList(
        n, "control",
        {true, &cell.control, nullptr, &cell.control_file, &cell.control_diameter, &control_read_});
  }
  std::vector<ControlTarget> part;
  if (const YAML::Node n = c_.Get(root, "", "targets"); n.IsDefined()) {
    ParseTargetList(n, "targets",
                    {false, &part, &target_places_, &cell.targets_file, &cell.targets_diameter,
                     &targets_read_});
  }
  for (std::size_t i = 0; i < part.size(); ++i) {
    for (const ControlTarget& c : cell.control) {
      if (c.id == part[i].id) {
        const TargetPlace& at = target_places_[i];
        c_.Report(at.mark, at.path,
                  at.prefix + "part target id " + std::to_string(c.id) +
                      " is also a control target id (ids must be unique in the cell)");
      }
    }
    cell.targets.push_back({part[i].id, part[i].xyz});
  }
  if (const YAML::Node n = c_.Get(root, "", "scene"); n.IsDefined()) {
    ParseScene(n, "scene", &cell.scene);
  }
  if (const YAML::Node n = c_.Get(root, "", "solver"); n.IsDefined()) {
    ParseSolver(n, "solver", &cell.solver);
  }
  if (const YAML::Node n = c_.Get(root, "", "sync"); n.IsDefined()) {
    ParseSync(n, "sync", &cell.sync);
  }
  if (const YAML::Node n = c_.Get(root, "", "correspondence"); n.IsDefined()) {
    ParseCorrespondence(n, "correspondence", &cell.correspondence);
  }
  if (const YAML::Node n = c_.Get(root, "", "outputs"); n.IsDefined()) {
    ParseOutputs(n, "outputs", &cell.outputs);
  }
  if (const YAML::Node n = c_.Get(root, "", "logging"); n.IsDefined()) {
    ParseLogging(n, "logging", &cell.logging);
  }
  CheckConsistency(root, cell);
  if (!c_.ok()) return Error{c_.Message()};
  return cell;
}

void CellParser::ParseCamera(const YAML::Node& node, const std::string& path,
                             CameraConfig* camera) {
  if (!c_.Mapping(node, path, {"id", "driver", "settings", "calibration", "pose", "fixed"})) {
    return;
  }
  Set(c_.String(c_.Get(node, path, "id", true), KeyPath(path, "id")), &camera->id);
  camera->camera.id = camera->id;
  const std::optional<std::string> driver =
      c_.Word(c_.Get(node, path, "driver", true), KeyPath(path, "driver"),
              {"aravis", "libcamera", "player", "synthetic"});
  if (driver) {
    camera->driver = *driver == "aravis"      ? Driver::kAravis
                     : *driver == "libcamera" ? Driver::kLibcamera
                     : *driver == "player"    ? Driver::kPlayer
                                              : Driver::kSynthetic;
  }
  const YAML::Node settings = c_.Get(node, path, "settings");
  if (driver) {
    ParseSettings(settings.IsDefined() ? settings : YAML::Node(YAML::NodeType::Map),
                  KeyPath(path, "settings"), camera->driver, camera->id, &camera->settings);
  }
  if (const YAML::Node n = c_.Get(node, path, "calibration", true); n.IsDefined()) {
    ParseCalibration(n, KeyPath(path, "calibration"), &camera->camera, &camera->calibration_file);
  }
  if (const YAML::Node n = c_.Get(node, path, "pose", true); n.IsDefined()) {
    ParsePose(n, KeyPath(path, "pose"), &camera->camera.cam_from_world);
  }
  Set(c_.Bool(c_.Get(node, path, "fixed"), KeyPath(path, "fixed")), &camera->camera.fixed);
}

void CellParser::ParseSettings(const YAML::Node& node, const std::string& path, Driver driver,
                               const std::string& camera_id, DriverSettings* s) {
  bool is_map = false;
  switch (driver) {
    case Driver::kAravis:
      is_map = c_.Mapping(
          node, path,
          {"address", "serial", "user_id", "pixel_format", "exposure_us", "gain_db", "trigger",
           "frame_rate_hz", "packet_size", "packet_delay_ns", "socket_buffer"});
      break;
    case Driver::kLibcamera:
      is_map = c_.Mapping(
          node, path,
          {"camera_id", "model", "pixel_format", "exposure_us", "gain_db", "frame_rate_hz"});
      break;
    case Driver::kPlayer:
      is_map = c_.Mapping(node, path, {"recording", "recording_camera", "pace", "loop"});
      break;
    case Driver::kSynthetic:
      is_map = c_.Mapping(node, path, {"frame_rate_hz", "seed", "noise_px"});
      break;
  }
  if (!is_map) return;
  auto get = [&](std::string_view key) { return c_.Get(node, path, key); };
  auto at = [&](std::string_view key) { return KeyPath(path, key); };
  // Keys the driver does not take were reported by Mapping; not read again.
  const bool camera_settings = driver == Driver::kAravis || driver == Driver::kLibcamera;
  if (camera_settings) {
    Set(c_.Number(get("exposure_us"), at("exposure_us"), NumberRule::Positive()), &s->exposure_us);
    Set(c_.Number(get("gain_db"), at("gain_db"), NumberRule::NonNegative()), &s->gain_db);
  }
  if (driver != Driver::kPlayer) {
    Set(c_.Number(get("frame_rate_hz"), at("frame_rate_hz"), NumberRule::Positive()),
        &s->frame_rate_hz);
  }
  switch (driver) {
    case Driver::kAravis: {
      int ids = 0;
      for (auto [key, out] : {std::pair<const char*, std::string*>{"address", &s->address},
                              {"serial", &s->serial},
                              {"user_id", &s->user_id}}) {
        const YAML::Node n = get(key);
        if (n.IsDefined()) ++ids;
        Set(c_.String(n, at(key)), out);
      }
      if (ids != 1) {
        c_.Report(node.Mark(), path,
                  "an aravis camera is opened by exactly one of address, serial, user_id (" +
                      std::to_string(ids) + " given)");
      }
      Set(c_.Word(get("pixel_format"), at("pixel_format"), {"Mono8", "Mono12", "Mono16"}),
          &s->pixel_format);
      Set(c_.Word(get("trigger"), at("trigger"),
                  {"free-run", "software", "line0", "line1", "line2", "line3"}),
          &s->trigger);
      Set(c_.Integer(get("packet_size"), at("packet_size"), 576, 9216), &s->packet_size);
      Set(c_.Integer(get("packet_delay_ns"), at("packet_delay_ns"), 0, 1000000000),
          &s->packet_delay_ns);
      Set(c_.Word(get("socket_buffer"), at("socket_buffer"), {"auto", "fixed"}), &s->socket_buffer);
      break;
    }
    case Driver::kLibcamera: {
      const YAML::Node id = get("camera_id"), model = get("model");
      if (id.IsDefined() == model.IsDefined()) {
        c_.Report(node.Mark(), path,
                  "a libcamera camera is opened by exactly one of camera_id, model (" +
                      std::to_string(int(id.IsDefined()) + int(model.IsDefined())) + " given)");
      }
      Set(c_.String(id, at("camera_id")), &s->camera_id);
      Set(c_.String(model, at("model")), &s->model);
      Set(c_.Word(get("pixel_format"), at("pixel_format"), {"Mono8"}), &s->pixel_format);
      break;
    }
    case Driver::kPlayer: {
      const YAML::Node recording = get("recording");
      if (!recording.IsDefined()) {
        c_.Report(node.Mark(), path, "missing required key 'recording' (the player's directory)");
      }
      Set(ExistingPath(recording, at("recording"), /*directory=*/true), &s->recording);
      s->recording_camera = camera_id;
      Set(c_.String(get("recording_camera"), at("recording_camera")), &s->recording_camera);
      Set(c_.Word(get("pace"), at("pace"), {"recorded", "max"}), &s->pace);
      Set(c_.Bool(get("loop"), at("loop")), &s->loop);
      break;
    }
    case Driver::kSynthetic:
      Set(c_.Integer(get("seed"), at("seed"), 0, INT64_MAX), &s->seed);
      Set(c_.Number(get("noise_px"), at("noise_px"), NumberRule::NonNegative()), &s->noise_px);
      break;
  }
}

void CellParser::ParseCalibration(const YAML::Node& node, const std::string& path, Camera* camera,
                                  std::string* file) {
  if (!c_.Mapping(node, path, {"file", "model", "width", "height", "intrinsics"})) return;
  if (c_.Has(node, "file")) {
    for (const char* key : {"model", "width", "height", "intrinsics"}) {
      if (c_.Has(node, key)) {
        c_.Report(c_.Get(node, path, key).Mark(), KeyPath(path, key),
                  "not allowed beside 'file' (the calibration comes from the file)");
      }
    }
    const YAML::Node file_node = c_.Get(node, path, "file");
    const std::optional<std::string> resolved =
        ExistingPath(file_node, KeyPath(path, "file"), /*directory=*/false);
    if (!resolved) return;
    Result<ImportedCalibration> imported = ImportOpenCvCalibration(*resolved);
    if (!imported.ok()) {
      c_.Report(file_node.Mark(), KeyPath(path, "file"), imported.error().message);
      return;
    }
    *file = *resolved;
    camera->width = imported->width;
    camera->height = imported->height;
    camera->intrinsics = imported->intrinsics;
    return;
  }
  const std::optional<std::string> model = c_.Word(
      c_.Get(node, path, "model", true), KeyPath(path, "model"), {"opencv", "photogrammetric"});
  Set(c_.Integer(c_.Get(node, path, "width", true), KeyPath(path, "width"), 1, 65535),
      &camera->width);
  Set(c_.Integer(c_.Get(node, path, "height", true), KeyPath(path, "height"), 1, 65535),
      &camera->height);
  const YAML::Node intrinsics = c_.Get(node, path, "intrinsics", true);
  if (model && intrinsics.IsDefined()) {
    ParseIntrinsics(intrinsics, KeyPath(path, "intrinsics"), *ModelFromName(*model),
                    &camera->intrinsics);
  }
}

void CellParser::ParseIntrinsics(const YAML::Node& node, const std::string& path, CameraModel model,
                                 Intrinsics* k) {
  k->model = model;
  const bool opencv = model == CameraModel::kOpenCv;
  if (opencv) {
    if (!c_.Mapping(node, path, {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"})) return;
  } else if (!c_.Mapping(node, path,
                         {"pixel_size_mm", "c_mm", "xp_mm", "yp_mm", "k1", "k2", "k3", "p1", "p2",
                          "b1", "b2"})) {
    return;
  }
  const std::vector<std::string_view> required =
      opencv ? std::vector<std::string_view>{"fx", "fy", "cx", "cy"}
             : std::vector<std::string_view>{"pixel_size_mm", "c_mm", "xp_mm", "yp_mm"};
  for (std::string_view key : required) {
    if (!c_.Has(node, key)) {
      c_.Report(node.Mark(), path,
                "missing required key '" + std::string(key) + "' of the " +
                    std::string(ModelName(model)) + " model");
    }
  }
  for (std::string_view name : IntrinsicNames(model)) {
    const YAML::Node v = c_.Get(node, path, name);
    const int index = *IntrinsicIndex(model, name);
    Set(c_.Number(
            v, KeyPath(path, name),
            IntrinsicMustBePositive(model, index) ? NumberRule::Positive() : NumberRule::Any()),
        &k->values[index]);
  }
  if (!opencv) {
    if (auto v = c_.Numbers(c_.Get(node, path, "pixel_size_mm"), KeyPath(path, "pixel_size_mm"), 2,
                            NumberRule::Positive())) {
      k->pixel_size_mm = {(*v)[0], (*v)[1]};
    }
  }
}

void CellParser::ParsePose(const YAML::Node& node, const std::string& path,
                           Rigid3* cam_from_world) {
  if (!c_.Mapping(node, path,
                  {"rotation_vector", "translation", "center", "omega_phi_kappa_deg"})) {
    return;
  }
  const bool opencv_form = c_.Has(node, "rotation_vector") || c_.Has(node, "translation");
  const bool photo_form = c_.Has(node, "center") || c_.Has(node, "omega_phi_kappa_deg");
  if (opencv_form == photo_form) {
    c_.Report(node.Mark(), path,
              opencv_form ? "give either rotation_vector + translation or center + "
                            "omega_phi_kappa_deg, not both"
                          : "expected rotation_vector + translation or center + "
                            "omega_phi_kappa_deg");
    return;
  }
  if (opencv_form) {
    const auto r = c_.Numbers(c_.Get(node, path, "rotation_vector", true),
                              KeyPath(path, "rotation_vector"), 3);
    const auto t =
        c_.Numbers(c_.Get(node, path, "translation", true), KeyPath(path, "translation"), 3);
    if (r && t) {
      cam_from_world->rotation = RotationFromVector({(*r)[0], (*r)[1], (*r)[2]});
      cam_from_world->translation = {(*t)[0], (*t)[1], (*t)[2]};
    }
    return;
  }
  const auto x0 = c_.Numbers(c_.Get(node, path, "center", true), KeyPath(path, "center"), 3);
  const auto opk = c_.Numbers(c_.Get(node, path, "omega_phi_kappa_deg", true),
                              KeyPath(path, "omega_phi_kappa_deg"), 3);
  if (x0 && opk) {
    const Eigen::Vector3d opk_rad = Eigen::Vector3d((*opk)[0], (*opk)[1], (*opk)[2]) * kPi / 180;
    cam_from_world->rotation = CamFromWorldRotationFromM(MFromOmegaPhiKappa(opk_rad));
    cam_from_world->translation =
        -(cam_from_world->rotation * Eigen::Vector3d((*x0)[0], (*x0)[1], (*x0)[2]));
  }
}

void CellParser::ParseDetection(const YAML::Node& node, const std::string& path,
                                DetectionConfig* d) {
  if (!c_.Mapping(node, path,
                  {"threshold", "min_diameter_px", "max_diameter_px", "min_circularity",
                   "max_targets_per_camera"})) {
    return;
  }
  auto get = [&](std::string_view key) { return c_.Get(node, path, key); };
  Set(c_.Integer(get("threshold"), KeyPath(path, "threshold"), 1, 65535), &d->threshold);
  Set(c_.Number(get("min_diameter_px"), KeyPath(path, "min_diameter_px"), NumberRule::Positive()),
      &d->min_diameter_px);
  const YAML::Node max_node = get("max_diameter_px");
  const auto max_d = c_.Number(max_node, KeyPath(path, "max_diameter_px"), NumberRule::Positive());
  Set(max_d, &d->max_diameter_px);
  Set(c_.Number(get("min_circularity"), KeyPath(path, "min_circularity"),
                NumberRule::Range(0, 1, /*lo_open=*/true)),
      &d->min_circularity);
  Set(c_.Integer(get("max_targets_per_camera"), KeyPath(path, "max_targets_per_camera"), 1, 100000),
      &d->max_targets_per_camera);
  if (d->max_diameter_px <= d->min_diameter_px) {
    c_.Report(max_node.IsDefined() ? max_node.Mark() : node.Mark(),
              KeyPath(path, "max_diameter_px"),
              "must be larger than min_diameter_px (" + std::to_string(d->min_diameter_px) + ")");
  }
}

void CellParser::ParseTargetList(const YAML::Node& node, const std::string& path,
                                 const TargetList& list) {
  if (!c_.Mapping(node, path, {"points", "file", "diameter"})) {
    *list.read_ok = false;
    return;
  }
  Set(c_.Number(c_.Get(node, path, "diameter"), KeyPath(path, "diameter"), NumberRule::Positive()),
      list.diameter);
  const bool has_points = c_.Has(node, "points"), has_file = c_.Has(node, "file");
  if (has_points == has_file) {
    c_.Report(node.Mark(), path,
              has_points ? "give either points or file, not both"
                         : "expected points (a sequence) or file (a CSV file)");
    *list.read_ok = false;
    return;
  }
  std::vector<ControlTarget>& out = *list.out;
  if (has_file) {
    const YAML::Node file_node = c_.Get(node, path, "file");
    const auto resolved = ExistingPath(file_node, KeyPath(path, "file"), false);
    if (!resolved) {
      *list.read_ok = false;
      return;
    }
    *list.file = *resolved;
    ReadTargetCsv(file_node, KeyPath(path, "file"), *resolved, list);
    return;
  }
  const YAML::Node points = c_.Get(node, path, "points");
  const std::string ppath = KeyPath(path, "points");
  if (!points.IsSequence()) {
    c_.Report(points.Mark(), ppath, "expected a sequence, got " + YamlChecker::Describe(points));
    *list.read_ok = false;
    return;
  }
  for (size_t i = 0; i < points.size(); ++i) {
    const std::string p = IndexPath(ppath, i);
    const YAML::Node pt = points[i];
    const bool is_map =
        list.control ? c_.Mapping(pt, p, {"id", "xyz", "sigma"}) : c_.Mapping(pt, p, {"id", "xyz"});
    if (!is_map) {
      *list.read_ok = false;
      continue;
    }
    ControlTarget t;
    const auto id = c_.Integer(c_.Get(pt, p, "id", true), KeyPath(p, "id"), INT64_MIN, INT64_MAX);
    const auto xyz = c_.Numbers(c_.Get(pt, p, "xyz", true), KeyPath(p, "xyz"), 3);
    const auto sigma = list.control ? c_.Numbers(c_.Get(pt, p, "sigma"), KeyPath(p, "sigma"), 3,
                                                 NumberRule::NonNegative())
                                    : std::nullopt;
    if (!id || !xyz) {
      *list.read_ok = false;
      continue;
    }
    t.id = *id;
    t.xyz = {(*xyz)[0], (*xyz)[1], (*xyz)[2]};
    if (sigma) t.sigma = {(*sigma)[0], (*sigma)[1], (*sigma)[2]};
    for (size_t j = 0; j < out.size(); ++j) {
      if (out[j].id == t.id) {
        c_.Report(pt.Mark(), KeyPath(p, "id"),
                  std::string("duplicate ") + list.Kind() + " id " + std::to_string(t.id) +
                      " (also " + IndexPath(ppath, j) + ")");
      }
    }
    out.push_back(t);
    if (list.places) list.places->push_back({pt.Mark(), KeyPath(p, "id"), ""});
  }
}

// CSV: one target a line, "id,x,y,z" or (control only) "id,x,y,z,sx,sy,sz";
// '#' starts a comment; a first line whose first field is "id" is a header.
void CellParser::ReadTargetCsv(const YAML::Node& at, const std::string& path,
                               const std::string& file, const TargetList& list) {
  std::vector<ControlTarget>* out = list.out;
  std::ifstream in(file);
  if (!in) {
    c_.Report(at.Mark(), path, file + ": cannot be read");
    *list.read_ok = false;
    return;
  }
  const std::string name = fs::path(file).filename().string();
  std::string line;
  int line_no = 0;
  bool first = true;
  while (std::getline(in, line)) {
    ++line_no;
    if (const size_t hash = line.find('#'); hash != std::string::npos) line.erase(hash);
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.find_first_not_of(" \t") == std::string::npos) continue;
    std::vector<std::string> fields;
    std::stringstream ss(line);
    for (std::string f; std::getline(ss, f, ',');) {
      const size_t b = f.find_first_not_of(" \t"), e = f.find_last_not_of(" \t");
      fields.push_back(b == std::string::npos ? "" : f.substr(b, e - b + 1));
    }
    const bool header = first && !fields.empty() && fields[0] == "id";
    first = false;
    if (header) continue;
    const std::string where = name + ":" + std::to_string(line_no);
    if (list.control ? fields.size() != 4 && fields.size() != 7 : fields.size() != 4) {
      c_.Report(at.Mark(), path,
                where +
                    (list.control ? ": expected 4 or 7 columns (id, x, y, z[, sx, sy, sz]), got "
                                  : ": expected 4 columns (id, x, y, z; part targets have no "
                                    "sigma), got ") +
                    std::to_string(fields.size()));
      *list.read_ok = false;
      continue;
    }
    static constexpr const char* kColumns[] = {"id", "x", "y", "z", "sx", "sy", "sz"};
    ControlTarget t;
    bool good = true;
    for (size_t i = 0; i < fields.size(); ++i) {
      char* end = nullptr;
      const std::string& f = fields[i];
      double v = 0;
      bool parsed = false;
      if (i == 0) {
        const long long id = std::strtoll(f.c_str(), &end, 10);
        parsed = !f.empty() && end == f.c_str() + f.size();
        t.id = id;
      } else {
        v = std::strtod(f.c_str(), &end);
        parsed = !f.empty() && end == f.c_str() + f.size() && std::isfinite(v) && (i < 4 || v >= 0);
        (i < 4 ? t.xyz[i - 1] : t.sigma[i - 4]) = v;
      }
      if (!parsed) {
        c_.Report(at.Mark(), path,
                  where + ": column " + std::to_string(i + 1) + " (" + kColumns[i] +
                      "): expected " +
                      (i == 0  ? "an integer"
                       : i < 4 ? "a number"
                               : "a number >= 0") +
                      ", got '" + f + "'");
        good = false;
      }
    }
    if (!good) {
      *list.read_ok = false;
      continue;
    }
    for (const ControlTarget& o : *out) {
      if (o.id == t.id) {
        c_.Report(at.Mark(), path,
                  where + ": duplicate " + list.Kind() + " id " + std::to_string(t.id));
        good = false;
      }
    }
    if (good) {
      out->push_back(t);
      if (list.places) list.places->push_back({at.Mark(), path, where + ": "});
    }
  }
}

void CellParser::ParseScene(const YAML::Node& node, const std::string& path, SceneConfig* scene) {
  if (!c_.Mapping(node, path,
                  {"motion", "signal_e", "background_e", "read_noise_e", "psf_sigma_px",
                   "pixel_format", "bit_depth", "full_well_e"})) {
    return;
  }
  auto get = [&](std::string_view key) { return c_.Get(node, path, key); };
  auto at = [&](std::string_view key) { return KeyPath(path, key); };
  if (const YAML::Node m = get("motion"); m.IsDefined()) {
    ParseMotion(m, at("motion"), &scene->motion);
  }
  Set(c_.Number(get("signal_e"), at("signal_e"), NumberRule::Positive()), &scene->signal_e);
  Set(c_.Number(get("background_e"), at("background_e"), NumberRule::NonNegative()),
      &scene->background_e);
  Set(c_.Number(get("read_noise_e"), at("read_noise_e"), NumberRule::NonNegative()),
      &scene->read_noise_e);
  Set(c_.Number(get("psf_sigma_px"), at("psf_sigma_px"), NumberRule::Range(0.25, 20)),
      &scene->psf_sigma_px);
  Set(c_.Word(get("pixel_format"), at("pixel_format"), {"Mono8", "Mono16"}), &scene->pixel_format);
  const bool mono8 = scene->pixel_format == "Mono8";
  scene->bit_depth = mono8 ? 8 : 16;
  Set(mono8 ? c_.Integer(get("bit_depth"), at("bit_depth"), 8, 8)
            : c_.Integer(get("bit_depth"), at("bit_depth"), 9, 16),
      &scene->bit_depth);
  const YAML::Node well = get("full_well_e");
  Set(c_.Number(well, at("full_well_e"), NumberRule::Positive()), &scene->full_well_e);
  if (scene->signal_e + scene->background_e >= scene->full_well_e) {
    c_.Report(well.IsDefined() ? well.Mark() : node.Mark(), at("full_well_e"),
              "must be larger than signal_e + background_e (" +
                  std::to_string(scene->signal_e + scene->background_e) +
                  " e-), or every target saturates");
  }
}

void CellParser::ParseMotion(const YAML::Node& node, const std::string& path, PartMotion* m) {
  if (!c_.Mapping(
          node, path,
          {"center", "axis", "rotation_deg_per_s", "oscillation_mm", "oscillation_period_s"})) {
    return;
  }
  auto get = [&](std::string_view key) { return c_.Get(node, path, key); };
  auto at = [&](std::string_view key) { return KeyPath(path, key); };
  auto vec = [](const std::vector<double>& v) { return Eigen::Vector3d(v[0], v[1], v[2]); };
  if (auto v = c_.Numbers(get("center"), at("center"), 3)) m->center = vec(*v);
  const YAML::Node axis = get("axis");
  if (auto v = c_.Numbers(axis, at("axis"), 3)) {
    if (vec(*v).norm() == 0) {
      c_.Report(axis.Mark(), at("axis"), "must not be the zero vector (the rotation axis)");
    } else {
      m->axis = vec(*v).normalized();
    }
  }
  Set(c_.Number(get("rotation_deg_per_s"), at("rotation_deg_per_s")), &m->rotation_deg_per_s);
  const YAML::Node amplitude = get("oscillation_mm");
  if (auto v = c_.Numbers(amplitude, at("oscillation_mm"), 3)) m->oscillation_amplitude = vec(*v);
  const YAML::Node period = get("oscillation_period_s");
  Set(c_.Number(period, at("oscillation_period_s"), NumberRule::Positive()),
      &m->oscillation_period_s);
  if (!m->oscillation_amplitude.isZero() && !period.IsDefined()) {
    c_.Report(amplitude.Mark(), at("oscillation_period_s"),
              "required when oscillation_mm is not zero");
  }
}

void CellParser::ParseSolver(const YAML::Node& node, const std::string& path, SolverConfig* s) {
  if (!c_.Mapping(node, path,
                  {"method", "max_iterations", "time_budget_us", "tolerance", "datum",
                   "outlier_threshold", "drop_outliers"})) {
    return;
  }
  auto get = [&](std::string_view key) { return c_.Get(node, path, key); };
  if (auto m =
          c_.Word(get("method"), KeyPath(path, "method"), {"separate", "accelerated", "bundle"})) {
    s->method = *m == "separate"      ? Method::kSeparate
                : *m == "accelerated" ? Method::kAccelerated
                                      : Method::kBundle;
  }
  Set(c_.Integer(get("max_iterations"), KeyPath(path, "max_iterations"), 1, 100000),
      &s->max_iterations);
  Set(c_.Number(get("time_budget_us"), KeyPath(path, "time_budget_us"), NumberRule::NonNegative()),
      &s->time_budget_us);
  Set(c_.Number(get("tolerance"), KeyPath(path, "tolerance"), NumberRule::Range(0, 1, true, true)),
      &s->tolerance);
  if (auto d =
          c_.Word(get("datum"), KeyPath(path, "datum"), {"control", "fixed-cameras", "free"})) {
    s->datum = *d == "control" ? Datum::kControl
               : *d == "free"  ? Datum::kFree
                               : Datum::kFixedCameras;
  }
  Set(c_.Number(get("outlier_threshold"), KeyPath(path, "outlier_threshold"),
                NumberRule::Positive()),
      &s->outlier_threshold);
  Set(c_.Bool(get("drop_outliers"), KeyPath(path, "drop_outliers")), &s->drop_outliers);
}

void CellParser::ParseSync(const YAML::Node& node, const std::string& path, SyncConfig* s) {
  if (!c_.Mapping(node, path,
                  {"mode", "tolerance_us", "max_wait_ms", "incomplete", "min_cameras"})) {
    return;
  }
  auto get = [&](std::string_view key) { return c_.Get(node, path, key); };
  Set(c_.Word(get("mode"), KeyPath(path, "mode"), {"sequence", "timestamp"}), &s->mode);
  const YAML::Node tol = get("tolerance_us");
  Set(c_.Number(tol, KeyPath(path, "tolerance_us"), NumberRule::Positive()), &s->tolerance_us);
  if (tol.IsDefined() && s->mode == "sequence") {
    c_.Report(tol.Mark(), KeyPath(path, "tolerance_us"),
              "only used with mode 'timestamp' (mode is 'sequence')");
  }
  Set(c_.Number(get("max_wait_ms"), KeyPath(path, "max_wait_ms"), NumberRule::Positive()),
      &s->max_wait_ms);
  Set(c_.Word(get("incomplete"), KeyPath(path, "incomplete"), {"drop", "partial"}), &s->incomplete);
  Set(c_.Integer(get("min_cameras"), KeyPath(path, "min_cameras"), 2, 1000), &s->min_cameras);
}

void CellParser::ParseCorrespondence(const YAML::Node& node, const std::string& path,
                                     CorrespondenceConfig* c) {
  if (!c_.Mapping(node, path,
                  {"gate_px", "new_targets", "new_target_timeout", "max_ray_residual_ratio"})) {
    return;
  }
  auto get = [&](std::string_view key) { return c_.Get(node, path, key); };
  Set(c_.Number(get("gate_px"), KeyPath(path, "gate_px"), NumberRule::Positive()), &c->gate_px);
  Set(c_.Integer(get("new_targets"), KeyPath(path, "new_targets"), 0, 4096), &c->new_targets);
  Set(c_.Integer(get("new_target_timeout"), KeyPath(path, "new_target_timeout"), 1, 100000),
      &c->new_target_timeout);
  const YAML::Node ratio = get("max_ray_residual_ratio");
  const std::string ratio_path = KeyPath(path, "max_ray_residual_ratio");
  if (const std::optional<double> v = c_.Number(ratio, ratio_path, NumberRule::NonNegative())) {
    if (*v != 0 && *v <= 1) {
      c_.Report(ratio.Mark(), ratio_path,
                "expected 0 (off) or a ratio above 1, got '" + ratio.as<std::string>() + "'");
    } else {
      c->max_ray_residual_ratio = *v;
    }
  }
}

void CellParser::ParseOutputs(const YAML::Node& node, const std::string& path, OutputsConfig* o) {
  if (!c_.Mapping(node, path, {"dds", "results_file"})) return;
  if (const YAML::Node dds = c_.Get(node, path, "dds"); dds.IsDefined()) {
    const std::string p = KeyPath(path, "dds");
    if (c_.Mapping(dds, p,
                   {"enabled", "domain", "topic_prefix", "reliability", "history_depth",
                    "deadline_ms", "profile", "queue_capacity"})) {
      auto get = [&](std::string_view key) { return c_.Get(dds, p, key); };
      DdsConfig& d = o->dds;
      Set(c_.Bool(get("enabled"), KeyPath(p, "enabled")), &d.enabled);
      Set(c_.Integer(get("domain"), KeyPath(p, "domain"), 0, 232), &d.domain);
      const YAML::Node prefix = get("topic_prefix");
      if (auto v = c_.String(prefix, KeyPath(p, "topic_prefix"))) {
        const bool valid_start = std::isalpha(static_cast<unsigned char>((*v)[0])) != 0;
        bool valid = valid_start;
        for (char ch : *v) {
          valid = valid && (std::isalnum(static_cast<unsigned char>(ch)) || ch == '_' || ch == '/');
        }
        if (!valid) {
          c_.Report(prefix.Mark(), KeyPath(p, "topic_prefix"),
                    "expected a letter followed by letters, digits, '_' or '/', got '" + *v + "'");
        } else {
          d.topic_prefix = *v;
        }
      }
      Set(c_.Word(get("reliability"), KeyPath(p, "reliability"), {"reliable", "best-effort"}),
          &d.reliability);
      Set(c_.Integer(get("history_depth"), KeyPath(p, "history_depth"), 1, 10000),
          &d.history_depth);
      Set(c_.Number(get("deadline_ms"), KeyPath(p, "deadline_ms"), NumberRule::NonNegative()),
          &d.deadline_ms);
      Set(ExistingPath(get("profile"), KeyPath(p, "profile"), false), &d.profile);
      Set(c_.Integer(get("queue_capacity"), KeyPath(p, "queue_capacity"), 1, 4096),
          &d.queue_capacity);
    }
  }
  if (const YAML::Node rf = c_.Get(node, path, "results_file"); rf.IsDefined()) {
    if (auto v = c_.String(rf, KeyPath(path, "results_file"))) {
      const std::string resolved = Resolve(*v);
      const fs::path dir = fs::path(resolved).parent_path();
      std::error_code ec;
      if (!fs::is_directory(dir, ec)) {
        c_.Report(rf.Mark(), KeyPath(path, "results_file"),
                  "directory '" + dir.string() + "' does not exist");
      } else {
        o->results_file = resolved;
      }
    }
  }
}

void CellParser::ParseLogging(const YAML::Node& node, const std::string& path, LoggingConfig* l) {
  if (!c_.Mapping(node, path, {"level", "frame_messages_per_s"})) return;
  Set(c_.Word(c_.Get(node, path, "level"), KeyPath(path, "level"),
              {"trace", "debug", "info", "warn", "error", "critical", "off"}),
      &l->level);
  Set(c_.Number(c_.Get(node, path, "frame_messages_per_s"), KeyPath(path, "frame_messages_per_s"),
                NumberRule::Positive()),
      &l->frame_messages_per_s);
}

void CellParser::CheckConsistency(const YAML::Node& root, const CellConfig& cell) {
  if (!cameras_read_) return;
  const YAML::Node solver = c_.Get(root, "", "solver");
  const YAML::Node datum_node =
      solver.IsMap() ? c_.Get(solver, "solver", "datum") : YAML::Node(YAML::NodeType::Undefined);
  const YAML::Mark datum_mark =
      datum_node.IsDefined() ? datum_node.Mark() : (solver.IsDefined() ? solver : root).Mark();
  std::vector<std::string> fixed;
  for (const CameraConfig& camera : cell.cameras) {
    if (camera.camera.fixed) fixed.push_back(camera.id);
  }
  std::string fixed_list;
  for (const std::string& id : fixed) fixed_list += (fixed_list.empty() ? "" : ", ") + id;
  const int n_control = static_cast<int>(cell.control.size());
  switch (cell.solver.datum) {
    case Datum::kControl:
      if (control_read_ && n_control < 3) {
        c_.Report(datum_mark, "solver.datum",
                  "'control' needs at least 3 control targets, the cell has " +
                      std::to_string(n_control) +
                      " (add control.points or control.file, or choose datum 'fixed-cameras' "
                      "or 'free')");
      }
      break;
    case Datum::kFixedCameras:
      if (fixed.size() < 2) {
        c_.Report(datum_mark, "solver.datum",
                  "'fixed-cameras' needs at least 2 cameras with fixed: true (their base fixes "
                  "the scale), the cell has " +
                      std::to_string(fixed.size()));
      }
      break;
    case Datum::kFree:
      if (!fixed.empty() || n_control > 0) {
        c_.Report(datum_mark, "solver.datum",
                  "'free' takes no fixed camera and no control target, but " +
                      (fixed.empty() ? std::string()
                                     : "cameras " + fixed_list + " are fixed" +
                                           (n_control > 0 ? " and " : "")) +
                      (n_control > 0 ? std::to_string(n_control) + " control targets are given"
                                     : std::string()));
      }
      break;
  }
  const YAML::Node sync = c_.Get(root, "", "sync");
  if (cell.sync.min_cameras > static_cast<int>(cell.cameras.size())) {
    const YAML::Node mc =
        sync.IsMap() ? c_.Get(sync, "sync", "min_cameras") : YAML::Node(YAML::NodeType::Undefined);
    c_.Report((mc.IsDefined()     ? mc
               : sync.IsDefined() ? sync
                                  : root)
                  .Mark(),
              "sync.min_cameras",
              std::to_string(cell.sync.min_cameras) +
                  " cameras needed per frame set, but the cell "
                  "has " +
                  std::to_string(cell.cameras.size()));
  }
}

}  // namespace

Result<CellConfig> ParseCellConfig(const std::string& yaml_text, const std::string& source_name,
                                   const std::string& base_dir) {
  CellParser parser(source_name, base_dir);
  return parser.Parse(yaml_text);
}

Result<CellConfig> LoadCellConfig(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::error_code ec;
  if (!in || fs::is_directory(path, ec)) {
    return Error{path + ": cannot be read (" +
                 (fs::exists(path, ec) ? "not a readable file" : "no such file") + ")"};
  }
  std::stringstream text;
  text << in.rdbuf();
  const std::string base = fs::absolute(fs::path(path)).parent_path().string();
  return ParseCellConfig(text.str(), path, base);
}

Network CalibrationSnapshot(const CellConfig& cell) {
  Network n;
  for (const CameraConfig& c : cell.cameras) n.cameras.push_back(c.camera);
  for (const ControlTarget& t : cell.control) {
    Point p;
    p.id = t.id;
    p.xyz = t.xyz;
    p.is_control = true;
    p.control.xyz = t.xyz;
    p.control.sigma = t.sigma;
    n.points.push_back(p);
  }
  n.meta = {{"kind", "cell snapshot"}, {"cell", cell.source}, {"system_id", cell.system_id}};
  return n;
}

}  // namespace sepadj::config
