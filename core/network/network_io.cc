#include "core/network/network_io.h"

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <climits>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <map>
#include <numbers>
#include <optional>
#include <set>
#include <span>
#include <sstream>
#include <string_view>
#include <system_error>
#include <unordered_map>
#include <utility>
#include <vector>

#include "core/camera/camera_model.h"
#include "core/geometry/rotation.h"
#include "core/network/validate.h"

namespace sepadj {
namespace {

using internal::FormatNumber;
using internal::Problem;
using nlohmann::json;

constexpr double kDegPerRad = 180.0 / std::numbers::pi;

// strerror(errno), thread-safe.
std::string ErrnoText() { return std::error_code(errno, std::generic_category()).message(); }

// Never throws: invalid UTF-8 (possible in in-memory ids) is replaced.
std::string Dump(const json& v) { return v.dump(-1, ' ', false, json::error_handler_t::replace); }

std::string Quoted(const std::string& s) { return Dump(json(s)); }

std::string Truncated(std::string s, size_t max_chars = 40) {
  if (s.size() > max_chars) s = s.substr(0, max_chars) + "...";
  return s;
}

// "a string ("12")", "a number (3.5)", "an array of 2", ... for messages.
std::string Describe(const json& v) {
  switch (v.type()) {
    case json::value_t::null:
      return "null";
    case json::value_t::boolean:
      return v.get<bool>() ? "true" : "false";
    case json::value_t::number_integer:
    case json::value_t::number_unsigned:
      return "a number (" + Dump(v) + ")";
    case json::value_t::number_float:
      return "a number (" + FormatNumber(v.get<double>()) + ")";
    case json::value_t::string:
      return "a string (" + Truncated(Dump(v)) + ")";
    case json::value_t::array:
      return "an array of " + std::to_string(v.size());
    case json::value_t::object:
      return "an object";
    default:
      return "an unsupported value";
  }
}

bool IsIdentifier(const std::string& key) {
  if (key.empty()) return false;
  for (char ch : key) {
    if (!(std::isalnum(static_cast<unsigned char>(ch)) || ch == '_')) return false;
  }
  return true;
}

std::string KeyPath(const std::string& path, const std::string& key) {
  if (!IsIdentifier(key)) return path + "[" + Quoted(key) + "]";
  return path.empty() ? key : path + "." + key;
}

std::string IndexPath(const std::string& path, size_t i) {
  return path + "[" + std::to_string(i) + "]";
}

size_t EditDistance(std::string_view a, std::string_view b) {
  std::vector<size_t> row(b.size() + 1);
  for (size_t j = 0; j <= b.size(); ++j) row[j] = j;
  for (size_t i = 1; i <= a.size(); ++i) {
    size_t diagonal = row[0];
    row[0] = i;
    for (size_t j = 1; j <= b.size(); ++j) {
      const size_t up = row[j];
      row[j] = std::min({row[j] + 1, row[j - 1] + 1, diagonal + (a[i - 1] != b[j - 1] ? 1 : 0)});
      diagonal = up;
    }
  }
  return row[b.size()];
}

template <class Names>
std::string JoinNames(const Names& names) {
  std::string out;
  for (const auto& n : names) out += (out.empty() ? "" : ", ") + std::string(n);
  return out;
}

template <class Names>
std::string Suggestion(const std::string& key, const Names& names) {
  std::string best;
  size_t best_distance = 3;  // suggest only close misspellings
  for (const auto& n : names) {
    const std::string_view name(n);
    // A truncated or extended key ("sigma" for "sigma_px") is as close.
    const bool prefix =
        key.size() >= 3 && (name.starts_with(key) || std::string_view(key).starts_with(name));
    size_t d = prefix ? 1 : EditDistance(key, n);
    if (d >= key.size()) continue;  // "c" is no misspelling of "k1"
    if (d < best_distance) {
      best_distance = d;
      best = std::string(n);
    }
  }
  return best.empty() ? "" : "; did you mean " + Quoted(best) + "?";
}

std::string ListIds(const std::vector<std::string>& ids) {
  constexpr size_t kMaxListed = 10;
  std::string out;
  for (size_t i = 0; i < ids.size() && i < kMaxListed; ++i) out += (i ? ", " : "") + ids[i];
  if (ids.size() > kMaxListed) out += " and " + std::to_string(ids.size() - kMaxListed) + " more";
  return out;
}

class Parser {
 public:
  explicit Parser(std::vector<Problem>* problems) : problems_(problems) {}

  void Add(std::string path, std::string message) {
    problems_->push_back({std::move(path), std::move(message)});
  }
  size_t count() const { return problems_->size(); }

  bool Object(const json& v, const std::string& path, const std::string& what) {
    if (v.is_object()) return true;
    Add(path, "expected " + what + " (a JSON object), got " + Describe(v));
    return false;
  }

  // Unknown keys are errors: a typo must not be silently ignored.
  void Keys(const json& obj, const std::string& path, std::span<const std::string_view> allowed,
            const std::string& what) {
    for (const auto& [key, value] : obj.items()) {
      if (std::find(allowed.begin(), allowed.end(), key) != allowed.end()) continue;
      Add(KeyPath(path, key), "unknown key in " + what + " (allowed: " + JoinNames(allowed) + ")" +
                                  Suggestion(key, allowed));
    }
  }

  const json* Required(const json& obj, const std::string& path, const std::string& key,
                       const std::string& why = "") {
    const auto it = obj.find(key);
    if (it != obj.end()) return &*it;
    Add(KeyPath(path, key), "missing" + (why.empty() ? std::string(" (required)") : ": " + why));
    return nullptr;
  }

  static const json* Optional(const json& obj, const std::string& key) {
    const auto it = obj.find(key);
    return it == obj.end() ? nullptr : &*it;
  }

  std::optional<double> Number(const json& v, const std::string& path) {
    if (!v.is_number()) {
      Add(path, "expected a number, got " + Describe(v));
      return std::nullopt;
    }
    const double x = v.get<double>();
    if (!std::isfinite(x)) {
      Add(path, "must be a finite number (got " + FormatNumber(x) + ")");
      return std::nullopt;
    }
    return x;
  }

  // Integers; an integral float (2048.0, as some tools write) is accepted.
  std::optional<int64_t> Integer(const json& v, const std::string& path, const std::string& what) {
    if (v.is_number_unsigned()) {
      if (v.get<uint64_t>() <= static_cast<uint64_t>(INT64_MAX)) {
        return static_cast<int64_t>(v.get<uint64_t>());
      }
    } else if (v.is_number_integer()) {
      return v.get<int64_t>();
    } else if (v.is_number_float()) {
      const double x = v.get<double>();
      if (std::isfinite(x) && x == std::floor(x) && std::abs(x) < 9e15) {
        return static_cast<int64_t>(x);
      }
    }
    Add(path, "expected " + what + " (an integer), got " + Describe(v));
    return std::nullopt;
  }

  std::optional<int> Int(const json& v, const std::string& path, const std::string& what) {
    const auto x = Integer(v, path, what);
    if (!x) return std::nullopt;
    if (*x < INT_MIN || *x > INT_MAX) {
      Add(path, "is out of range (got " + std::to_string(*x) + ")");
      return std::nullopt;
    }
    return static_cast<int>(*x);
  }

  std::optional<std::string> String(const json& v, const std::string& path,
                                    const std::string& what) {
    if (v.is_string()) return v.get<std::string>();
    Add(path, "expected " + what + " (a string), got " + Describe(v));
    return std::nullopt;
  }

  std::optional<bool> Bool(const json& v, const std::string& path) {
    if (v.is_boolean()) return v.get<bool>();
    Add(path, "expected true or false, got " + Describe(v));
    return std::nullopt;
  }

  template <int N>
  std::optional<Eigen::Matrix<double, N, 1>> Vector(const json& v, const std::string& path,
                                                    const std::string& what) {
    if (!v.is_array() || v.size() != N) {
      Add(path, "expected " + what + ", got " + Describe(v));
      return std::nullopt;
    }
    Eigen::Matrix<double, N, 1> out;
    bool ok = true;
    for (int i = 0; i < N; ++i) {
      const auto x = Number(v[i], IndexPath(path, i));
      if (x) out[i] = *x;
      ok = ok && x.has_value();
    }
    if (!ok) return std::nullopt;
    return out;
  }

 private:
  std::vector<Problem>* problems_;
};

constexpr std::string_view kTopKeys[] = {"format", "cameras", "points", "observations", "meta"};
constexpr std::string_view kCameraKeys[] = {"id",
                                            "width",
                                            "height",
                                            "model",
                                            "intrinsics",
                                            "pose",
                                            "fixed",
                                            "adjust_intrinsics",
                                            "intrinsics_group"};
constexpr std::string_view kPoseKeys[] = {"rotation_vector", "translation", "center",
                                          "omega_phi_kappa_deg"};
constexpr std::string_view kPointKeys[] = {"id", "xyz", "control"};
constexpr std::string_view kControlKeys[] = {"sigma"};
constexpr std::string_view kObservationKeys[] = {"camera", "point", "uv", "sigma_px"};

CameraModel OtherModel(CameraModel m) {
  return m == CameraModel::kOpenCv ? CameraModel::kPhotogrammetric : CameraModel::kOpenCv;
}

std::vector<std::string_view> RequiredIntrinsics(CameraModel model) {
  if (model == CameraModel::kOpenCv) return {"fx", "fy", "cx", "cy"};
  return {"pixel_size_mm", "c_mm", "xp_mm", "yp_mm"};
}

std::string IntrinsicsKeysText(CameraModel model) {
  if (model == CameraModel::kOpenCv) {
    return "fx, fy, cx, cy required; k1, k2, p1, p2, k3 optional";
  }
  return "pixel_size_mm, c_mm, xp_mm, yp_mm required; k1, k2, k3, p1, p2, b1, b2 optional";
}

void ParseIntrinsics(const json& v, const std::string& path, CameraModel model, Parser* p,
                     Intrinsics* k) {
  k->model = model;
  if (!p->Object(v, path, "the intrinsics")) return;
  const std::string model_name(ModelName(model));
  for (const auto& [key, value] : v.items()) {
    const std::string key_path = KeyPath(path, key);
    if (const auto index = IntrinsicIndex(model, key)) {
      if (const auto x = p->Number(value, key_path)) k->values[*index] = *x;
    } else if (key == "pixel_size_mm") {
      if (model == CameraModel::kPhotogrammetric) {
        if (const auto s = p->Vector<2>(value, key_path, "[sx, sy] (mm)")) k->pixel_size_mm = *s;
      } else {
        p->Add(key_path,
               "the opencv model has no pixel size (its intrinsics are in pixels): "
               "remove it, or use \"model\": \"photogrammetric\"");
      }
    } else if (IntrinsicIndex(OtherModel(model), key)) {
      std::string message = "is not a key of the " + model_name;
      message += " model (it belongs to the ";
      message += ModelName(OtherModel(model));
      message += " model); the " + model_name + " keys are: " + IntrinsicsKeysText(model);
      p->Add(key_path, std::move(message));
    } else {
      std::vector<std::string> names;
      for (auto n : IntrinsicNames(model)) names.emplace_back(n);
      if (model == CameraModel::kPhotogrammetric) names.emplace_back("pixel_size_mm");
      p->Add(key_path, "unknown key of the " + model_name + " model (keys: " +
                           IntrinsicsKeysText(model) + ")" + Suggestion(key, names));
    }
  }
  for (std::string_view key : RequiredIntrinsics(model)) {
    p->Required(v, path, std::string(key),
                "required by the " + model_name + " model (" + IntrinsicsKeysText(model) + ")");
  }
}

void ParsePose(const json& v, const std::string& path, Parser* p, Rigid3* pose) {
  if (!p->Object(v, path, "a pose")) return;
  p->Keys(v, path, kPoseKeys, "a pose");
  const bool opencv_form = v.contains("rotation_vector") || v.contains("translation");
  const bool photogrammetric_form = v.contains("center") || v.contains("omega_phi_kappa_deg");
  if (opencv_form && photogrammetric_form) {
    p->Add(path,
           "gives both forms (rotation_vector/translation and center/omega_phi_kappa_deg): "
           "give one of them");
    return;
  }
  if (!opencv_form && !photogrammetric_form) {
    p->Add(path,
           "gives no pose: give \"rotation_vector\" and \"translation\" (OpenCV camera "
           "frame) or \"center\" and \"omega_phi_kappa_deg\" (photogrammetric)");
    return;
  }
  if (opencv_form) {
    const json* rv = p->Required(v, path, "rotation_vector",
                                 "the pose has a translation; give "
                                 "rotation_vector [rx, ry, rz] too");
    const json* t = p->Required(v, path, "translation",
                                "the pose has a rotation_vector; give "
                                "translation [tx, ty, tz] too");
    std::optional<Eigen::Vector3d> r_vec, t_vec;
    if (rv) r_vec = p->Vector<3>(*rv, KeyPath(path, "rotation_vector"), "[rx, ry, rz] (radians)");
    if (t) t_vec = p->Vector<3>(*t, KeyPath(path, "translation"), "[tx, ty, tz]");
    if (r_vec && t_vec) {
      pose->rotation = RotationFromVector(*r_vec);
      pose->translation = *t_vec;
    }
    return;
  }
  const json* c = p->Required(v, path, "center",
                              "the pose has omega_phi_kappa_deg; give "
                              "center [X0, Y0, Z0] too");
  const json* opk = p->Required(v, path, "omega_phi_kappa_deg",
                                "the pose has a center; give omega_phi_kappa_deg [w, p, k] too");
  std::optional<Eigen::Vector3d> c_vec, opk_vec;
  if (c) c_vec = p->Vector<3>(*c, KeyPath(path, "center"), "[X0, Y0, Z0]");
  if (opk) {
    opk_vec =
        p->Vector<3>(*opk, KeyPath(path, "omega_phi_kappa_deg"), "[omega, phi, kappa] (degrees)");
  }
  if (c_vec && opk_vec) {
    pose->rotation = CamFromWorldRotationFromM(MFromOmegaPhiKappa(*opk_vec / kDegPerRad));
    pose->translation = -(pose->rotation * *c_vec);
  }
}

// Returns whether the id was read.
bool ParseCamera(const json& v, const std::string& path, Parser* p, Camera* c) {
  if (!p->Object(v, path, "a camera")) return false;
  p->Keys(v, path, kCameraKeys, "a camera");
  bool id_read = false;
  if (const json* id = p->Required(v, path, "id")) {
    if (const auto s = p->String(*id, KeyPath(path, "id"), "a camera id")) {
      c->id = *s;
      id_read = true;
    }
  }
  if (const json* w = p->Required(v, path, "width")) {
    if (const auto x = p->Int(*w, KeyPath(path, "width"), "the image width in pixels"))
      c->width = *x;
  }
  if (const json* h = p->Required(v, path, "height")) {
    if (const auto x = p->Int(*h, KeyPath(path, "height"), "the image height in pixels")) {
      c->height = *x;
    }
  }
  std::optional<CameraModel> model;
  if (const json* m = p->Required(v, path, "model", "give \"opencv\" or \"photogrammetric\"")) {
    if (const auto name = p->String(*m, KeyPath(path, "model"), "a camera model")) {
      model = ModelFromName(*name);
      if (!model) {
        p->Add(KeyPath(path, "model"), "unknown camera model " + Quoted(*name) +
                                           " (the models are \"opencv\" and \"photogrammetric\")");
      }
    }
  }
  if (const json* k = p->Required(v, path, "intrinsics")) {
    if (model) ParseIntrinsics(*k, KeyPath(path, "intrinsics"), *model, p, &c->intrinsics);
  }
  if (const json* pose = p->Required(v, path, "pose")) {
    ParsePose(*pose, KeyPath(path, "pose"), p, &c->cam_from_world);
  }
  if (const json* f = Parser::Optional(v, "fixed")) {
    if (const auto b = p->Bool(*f, KeyPath(path, "fixed"))) c->fixed = *b;
  }
  if (const json* a = Parser::Optional(v, "adjust_intrinsics")) {
    const std::string a_path = KeyPath(path, "adjust_intrinsics");
    if (!a->is_array()) {
      p->Add(a_path, "expected an array of intrinsics key names (e.g. [\"c_mm\", \"k1\"]), got " +
                         Describe(*a));
    } else if (model) {
      const std::string model_name(ModelName(*model));
      for (size_t i = 0; i < a->size(); ++i) {
        const std::string item = IndexPath(a_path, i);
        const auto name = p->String((*a)[i], item, "an intrinsics key name");
        if (!name) continue;
        if (const auto index = IntrinsicIndex(*model, *name)) {
          c->adjust_intrinsics.push_back(*index);
        } else if (*name == "pixel_size_mm") {
          p->Add(item,
                 "pixel_size_mm is a property of the sensor and is never adjusted: remove "
                 "it from adjust_intrinsics");
        } else {
          p->Add(item, Quoted(*name) + " is not an intrinsics key of the " + model_name +
                           " model (its keys: " + JoinNames(IntrinsicNames(*model)) + ")" +
                           Suggestion(*name, IntrinsicNames(*model)));
        }
      }
    }
  }
  if (const json* g = Parser::Optional(v, "intrinsics_group")) {
    const std::string g_path = KeyPath(path, "intrinsics_group");
    if (const auto s = p->String(*g, g_path, "a group name")) {
      if (s->empty()) {
        p->Add(g_path, "must not be empty: name the group, or leave the key out for none");
      } else {
        c->intrinsics_group = *s;
      }
    }
  }
  return id_read;
}

// Returns whether the id was read.
bool ParsePoint(const json& v, const std::string& path, Parser* p, Point* pt) {
  if (!p->Object(v, path, "a point")) return false;
  p->Keys(v, path, kPointKeys, "a point");
  bool id_read = false;
  if (const json* id = p->Required(v, path, "id")) {
    if (const auto x = p->Integer(*id, KeyPath(path, "id"), "a point id")) {
      pt->id = *x;
      id_read = true;
    }
  }
  if (const json* xyz = p->Required(v, path, "xyz")) {
    if (const auto x = p->Vector<3>(*xyz, KeyPath(path, "xyz"), "[x, y, z]")) pt->xyz = *x;
  }
  if (const json* control = Parser::Optional(v, "control")) {
    const std::string c_path = KeyPath(path, "control");
    pt->is_control = true;
    pt->control.xyz = pt->xyz;
    if (p->Object(*control, c_path, "control ({\"sigma\": [sx, sy, sz]})")) {
      p->Keys(*control, c_path, kControlKeys, "control");
      if (const json* s = p->Required(*control, c_path, "sigma",
                                      "give [sx, sy, sz] (0 holds a coordinate fixed)")) {
        if (const auto x = p->Vector<3>(*s, KeyPath(c_path, "sigma"), "[sx, sy, sz]")) {
          pt->control.sigma = *x;
        }
      }
    }
  }
  return id_read;
}

struct IdMaps {
  std::unordered_map<std::string, int> cameras;
  std::unordered_map<int64_t, int> points;
  std::vector<std::string> camera_ids;  // for messages
  std::vector<std::string> point_ids;
  // False when some id could not be read: an id that does not resolve may
  // be that one, so it is not reported (the unread id is).
  bool all_camera_ids = true;
  bool all_point_ids = true;
};

// Returns false when a reference stays unresolved without a message (see
// IdMaps): the observation must then be left out of every check.
bool ParseObservation(const json& v, const std::string& path, const IdMaps& ids, Parser* p,
                      Observation* o) {
  o->camera = -1;
  o->point = -1;
  bool resolved = true;
  if (!p->Object(v, path, "an observation")) return true;
  p->Keys(v, path, kObservationKeys, "an observation");
  if (const json* c = p->Required(v, path, "camera")) {
    const std::string c_path = KeyPath(path, "camera");
    if (c->is_string()) {
      const auto it = ids.cameras.find(c->get<std::string>());
      if (it != ids.cameras.end()) {
        o->camera = it->second;
      } else if (!ids.all_camera_ids) {
        resolved = false;
      } else {
        p->Add(c_path,
               "unknown camera " + Quoted(c->get<std::string>()) +
                   (ids.camera_ids.empty() ? " (the network has no cameras)"
                                           : " (cameras are: " + ListIds(ids.camera_ids) + ")"));
      }
    } else {
      p->Add(c_path, "expected a camera id (a string, as in cameras[].id), got " + Describe(*c));
    }
  }
  if (const json* pt = p->Required(v, path, "point")) {
    const std::string p_path = KeyPath(path, "point");
    if (const auto id = p->Integer(*pt, p_path, "a point id, as in points[].id")) {
      const auto it = ids.points.find(*id);
      if (it != ids.points.end()) {
        o->point = it->second;
      } else if (!ids.all_point_ids) {
        resolved = false;
      } else {
        p->Add(p_path,
               "unknown point " + std::to_string(*id) +
                   (ids.point_ids.size() <= 10 ? " (points are: " + ListIds(ids.point_ids) + ")"
                                               : " (no point has this id)"));
      }
    }
  }
  if (const json* uv = p->Required(v, path, "uv")) {
    if (const auto x = p->Vector<2>(*uv, KeyPath(path, "uv"), "[u, v] (pixels)")) o->uv = *x;
  }
  if (const json* s = Parser::Optional(v, "sigma_px")) {
    const std::string s_path = KeyPath(path, "sigma_px");
    if (s->is_number()) {
      if (const auto x = p->Number(*s, s_path)) o->sigma_px = Eigen::Vector2d(*x, *x);
    } else if (s->is_array()) {
      if (const auto x = p->Vector<2>(*s, s_path, "a number or [su, sv] (pixels)"))
        o->sigma_px = *x;
    } else {
      p->Add(s_path, "expected a number or [su, sv] (pixels), got " + Describe(*s));
    }
  }
  return resolved;
}

// "cameras[3].intrinsics.fx" -> ("cameras", 3); "format" -> ("format", -1).
std::pair<std::string, long> ItemOf(const std::string& path) {
  const size_t end = path.find_first_of(".[");
  const std::string head = path.substr(0, end);
  if (end == std::string::npos || path[end] != '[') return {head, -1};
  const size_t close = path.find(']', end);
  if (close == std::string::npos) return {head, -1};
  try {
    return {head, std::stol(path.substr(end + 1, close - end - 1))};
  } catch (const std::exception&) {
    return {head, -1};
  }
}

// Whether `path` is `outer` or inside it ("cameras[1].fx" is within
// "cameras[1]", "cameras[10]" is not).
bool PathWithin(const std::string& path, const std::string& outer) {
  if (outer.empty() || !path.starts_with(outer)) return false;
  return path.size() == outer.size() || path[outer.size()] == '.' || path[outer.size()] == '[';
}

Result<Network> ParseNetwork(const json& j, const std::string& source,
                             std::vector<Problem> problems) {
  Parser p(&problems);
  auto fail = [&]() -> Result<Network> {
    return Error{internal::FormatProblems(problems, source)};
  };
  if (!j.is_object()) {
    p.Add("", "expected a sepadj.network/1 document (a JSON object), got " + Describe(j));
    return fail();
  }
  // A wrong or missing format would drown its own message in unknown keys.
  const json* format = Parser::Optional(j, "format");
  if (format == nullptr) {
    p.Add("format", std::string("missing: a network file starts with \"format\": \"") +
                        kNetworkFormat + "\"");
    return fail();
  }
  if (!format->is_string() || format->get<std::string>() != kNetworkFormat) {
    std::string message =
        "is " + (format->is_string() ? Quoted(format->get<std::string>()) : Describe(*format)) +
        std::string(", expected \"") + kNetworkFormat + "\"";
    if (format->is_string() && format->get<std::string>() == kResultFormat) {
      message += ": this is a result file, not a network file";
    } else {
      message += ": this reader understands only that format";
    }
    p.Add("format", message);
    return fail();
  }
  p.Keys(j, "", kTopKeys, "a network file");

  Network net;
  if (const json* meta = Parser::Optional(j, "meta")) {
    if (meta->is_object()) {
      net.meta = *meta;
    } else {
      p.Add("meta", "expected a JSON object (provenance, notes), got " + Describe(*meta));
    }
  }
  auto array = [&](const char* key, const char* what) -> const json* {
    const json* a = p.Required(j, "", key);
    if (a == nullptr) return nullptr;
    if (!a->is_array()) {
      p.Add(key, std::string("expected an array of ") + what + ", got " + Describe(*a));
      return nullptr;
    }
    return a;
  };
  // Ids resolve to the first item that has them; duplicates are reported by
  // the field checks.
  IdMaps ids;
  const json* cameras = array("cameras", "cameras");
  ids.all_camera_ids = cameras != nullptr;
  if (cameras != nullptr) {
    net.cameras.resize(cameras->size());
    for (size_t i = 0; i < cameras->size(); ++i) {
      Camera& c = net.cameras[i];
      if (!ParseCamera((*cameras)[i], IndexPath("cameras", i), &p, &c)) {
        ids.all_camera_ids = false;
      } else if (!c.id.empty() && ids.cameras.emplace(c.id, static_cast<int>(i)).second) {
        ids.camera_ids.push_back(c.id);
      }
    }
  }
  const json* points = array("points", "points");
  ids.all_point_ids = points != nullptr;
  if (points != nullptr) {
    net.points.resize(points->size());
    for (size_t i = 0; i < points->size(); ++i) {
      Point& pt = net.points[i];
      if (!ParsePoint((*points)[i], IndexPath("points", i), &p, &pt)) {
        ids.all_point_ids = false;
      } else if (ids.points.emplace(pt.id, static_cast<int>(i)).second) {
        ids.point_ids.push_back(std::to_string(pt.id));
      }
    }
  }
  std::vector<bool> unresolved;
  if (const json* observations = array("observations", "observations")) {
    net.observations.resize(observations->size());
    unresolved.assign(observations->size(), false);
    for (size_t i = 0; i < observations->size(); ++i) {
      unresolved[i] = !ParseObservation((*observations)[i], IndexPath("observations", i), ids, &p,
                                        &net.observations[i]);
    }
  }

  if (problems.empty()) {
    internal::CollectNetworkProblems(net, internal::CheckScope::kAll, nullptr, &problems);
    if (!problems.empty()) return fail();
    return net;
  }
  // Structural problems: add the field checks of what could be read (so
  // that one run reports as much as it can), never a message that depends
  // on something we could not read.
  const size_t n_parse_problems = problems.size();
  internal::SkipItems skip;
  skip.cameras.assign(net.cameras.size(), false);
  skip.camera_groups.assign(net.cameras.size(), false);
  skip.points.assign(net.points.size(), false);
  skip.point_ids.assign(net.points.size(), false);
  skip.observations = unresolved;
  skip.observations.resize(net.observations.size(), false);
  std::set<std::string> broken_arrays;
  for (size_t k = 0; k < n_parse_problems; ++k) {
    const std::string& path = problems[k].path;
    const auto [head, index] = ItemOf(path);
    const size_t i = static_cast<size_t>(index);
    const std::string item = index >= 0 ? IndexPath(head, i) : head;
    if (head == "cameras" && index >= 0 && i < net.cameras.size()) {
      skip.camera_groups[i] = true;
      // Without a model nothing of the camera can be checked.
      if (path == item || path.starts_with(item + ".model")) skip.cameras[i] = true;
    } else if (head == "points" && index >= 0 && i < net.points.size()) {
      if (path == item) skip.points[i] = true;
      if (path.starts_with(item + ".id")) skip.point_ids[i] = true;
    } else if (head == "observations" && index >= 0 && i < net.observations.size()) {
      if (path == item) skip.observations[i] = true;
    } else {
      broken_arrays.insert(head);
    }
  }
  std::vector<Problem> field_problems;
  internal::CollectNetworkProblems(net, internal::CheckScope::kFields, &skip, &field_problems);
  for (Problem& problem : field_problems) {
    if (broken_arrays.count(ItemOf(problem.path).first) > 0) continue;
    bool unread = false;
    for (size_t k = 0; k < n_parse_problems && !unread; ++k) {
      unread =
          PathWithin(problem.path, problems[k].path) || PathWithin(problems[k].path, problem.path);
    }
    if (!unread) problems.push_back(std::move(problem));
  }
  // In document order: top level, then cameras, points, observations by index.
  auto rank = [](const Problem& problem) {
    const auto [head, index] = ItemOf(problem.path);
    const int section = head == "cameras"        ? 1
                        : head == "points"       ? 2
                        : head == "observations" ? 3
                                                 : 0;
    return std::make_pair(section, index);
  };
  std::stable_sort(problems.begin(), problems.end(),
                   [&](const Problem& a, const Problem& b) { return rank(a) < rank(b); });
  return fail();
}

// Records keys that appear twice in one object (nlohmann keeps the last one
// silently), with their JSON path.
class DuplicateKeyFinder {
 public:
  explicit DuplicateKeyFinder(std::vector<Problem>* problems) : problems_(problems) {}

  bool operator()(int /*depth*/, json::parse_event_t event, json& parsed) {
    switch (event) {
      case json::parse_event_t::object_start:
        frames_.push_back({true, ChildPath(), {}, {}, -1});
        break;
      case json::parse_event_t::array_start:
        frames_.push_back({false, ChildPath(), {}, {}, -1});
        break;
      case json::parse_event_t::object_end:
      case json::parse_event_t::array_end:
        if (!frames_.empty()) frames_.pop_back();
        break;
      case json::parse_event_t::key: {
        if (frames_.empty() || !parsed.is_string()) break;
        Frame& f = frames_.back();
        f.key = parsed.get<std::string>();
        if (!f.keys.insert(f.key).second) {
          problems_->push_back({KeyPath(f.path, f.key),
                                "this key appears twice in one object (JSON keeps only the last "
                                "value): remove one of them"});
        }
        break;
      }
      case json::parse_event_t::value:
        ChildPath();
        break;
    }
    return true;
  }

 private:
  struct Frame {
    bool object;
    std::string path;
    std::set<std::string> keys;
    std::string key;
    long index;
  };

  // The path of the value that starts now (advances an array's index).
  std::string ChildPath() {
    if (frames_.empty()) return "";
    Frame& f = frames_.back();
    if (f.object) return KeyPath(f.path, f.key);
    return IndexPath(f.path, static_cast<size_t>(++f.index));
  }

  std::vector<Problem>* problems_;
  std::vector<Frame> frames_;
};

std::string SyntaxErrorMessage(const std::string& path, const std::string& text,
                               const json::parse_error& e) {
  // e.byte is 1-based: the position of the last character read.
  const size_t position = std::min(e.byte > 0 ? e.byte - 1 : 0, text.size());
  size_t line = 1, line_start = 0;
  for (size_t i = 0; i < position; ++i) {
    if (text[i] == '\n') {
      ++line;
      line_start = i + 1;
    }
  }
  const size_t column = position - line_start + 1;
  std::string detail = e.what();
  const size_t at = detail.find("parse error");
  if (at != std::string::npos) {
    const size_t colon = detail.find(": ", at);
    if (colon != std::string::npos) detail = detail.substr(colon + 2);
  }
  return path + ":" + std::to_string(line) + ":" + std::to_string(column) +
         ": JSON syntax error: " + detail;
}

Status WriteText(const std::string& path, const std::string& text) {
  const std::string temporary = path + ".tmp";
  {
    std::ofstream out(temporary, std::ios::binary | std::ios::trunc);
    if (!out) return Error{path + ": cannot write " + temporary + ": " + ErrnoText()};
    out << text;
    out.flush();
    if (!out) {
      std::error_code ignored;
      std::filesystem::remove(temporary, ignored);
      return Error{path + ": write failed: " + ErrnoText()};
    }
  }
  std::error_code ec;
  std::filesystem::rename(temporary, path, ec);
  if (ec) {
    std::error_code ignored;
    std::filesystem::remove(temporary, ignored);
    return Error{path + ": cannot rename " + temporary + " to it: " + ec.message()};
  }
  return Status::Ok();
}

// JSON paths of non-finite numbers (nlohmann would write them as null).
void FindNonFinite(const json& v, const std::string& path, std::vector<std::string>* out) {
  if (v.is_number_float()) {
    if (!std::isfinite(v.get<double>())) out->push_back(path.empty() ? "(top level)" : path);
  } else if (v.is_object()) {
    for (const auto& [key, value] : v.items()) FindNonFinite(value, KeyPath(path, key), out);
  } else if (v.is_array()) {
    for (size_t i = 0; i < v.size(); ++i) FindNonFinite(v[i], IndexPath(path, i), out);
  }
}

Status CheckFinite(const json& j, const std::string& path, const std::string& what) {
  std::vector<std::string> bad;
  FindNonFinite(j, "", &bad);
  if (bad.empty()) return Status::Ok();
  std::string list;
  for (size_t i = 0; i < bad.size() && i < 5; ++i) list += (i ? ", " : "") + bad[i];
  if (bad.size() > 5) list += " and " + std::to_string(bad.size() - 5) + " more";
  return Error{path + ": not written: " + what + " has non-finite numbers at " + list};
}

template <class Vec>
json Array(const Vec& v) {
  json a = json::array();
  for (Eigen::Index i = 0; i < v.size(); ++i) a.push_back(v[i]);
  return a;
}

json IntrinsicsToJson(const Intrinsics& k) {
  json out = json::object();
  if (k.model == CameraModel::kPhotogrammetric) out["pixel_size_mm"] = Array(k.pixel_size_mm);
  const auto names = IntrinsicNames(k.model);
  for (size_t i = 0; i < names.size(); ++i) out[std::string(names[i])] = k.values[i];
  return out;
}

}  // namespace

// --- Public API -------------------------------------------------------------

Result<Network> NetworkFromJson(const nlohmann::json& j, const std::string& source_name) {
  try {
    return ParseNetwork(j, source_name, {});
  } catch (const std::exception& e) {  // our bug, but never an exception
    return Error{source_name + ": internal error while reading the network: " + e.what()};
  }
}

Result<Network> ReadNetworkFile(const std::string& path) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) {
    return Error{path + ": is a directory, not a network file"};
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) return Error{path + ": cannot open: " + ErrnoText()};
  std::ostringstream buffer;
  buffer << in.rdbuf();
  if (in.bad()) return Error{path + ": read failed: " + ErrnoText()};
  const std::string text = buffer.str();
  std::vector<Problem> duplicates;
  try {
    DuplicateKeyFinder finder(&duplicates);
    const json j = json::parse(text, [&finder](int depth, json::parse_event_t event, json& parsed) {
      return finder(depth, event, parsed);
    });
    return ParseNetwork(j, path, std::move(duplicates));
  } catch (const json::parse_error& e) {
    return Error{SyntaxErrorMessage(path, text, e)};
  } catch (const std::exception& e) {
    return Error{path + ": cannot read the network: " + e.what()};
  }
}

nlohmann::json PoseToJson(const Rigid3& cam_from_world) {
  json pose = json::object();
  pose["rotation_vector"] = Array(VectorFromRotation(cam_from_world.rotation));
  pose["translation"] = Array(cam_from_world.translation);
  pose["center"] = Array(cam_from_world.Center());
  pose["omega_phi_kappa_deg"] = Array(Eigen::Vector3d(
      OmegaPhiKappaFromM(MFromCamFromWorldRotation(cam_from_world.rotation)) * kDegPerRad));
  return pose;
}

Result<Rigid3> PoseFromJson(const nlohmann::json& pose, const std::string& source_name) {
  try {
    std::vector<Problem> problems;
    Parser p(&problems);
    Rigid3 cam_from_world;
    ParsePose(pose, "pose", &p, &cam_from_world);
    if (!problems.empty()) return Error{internal::FormatProblems(problems, source_name)};
    return cam_from_world;
  } catch (const std::exception& e) {
    return Error{source_name + ": internal error while reading a pose: " + e.what()};
  }
}

nlohmann::json NetworkToJson(const Network& network) {
  json out = json::object();
  out["format"] = kNetworkFormat;
  json cameras = json::array();
  for (const Camera& c : network.cameras) {
    json jc = json::object();
    jc["id"] = c.id;
    jc["width"] = c.width;
    jc["height"] = c.height;
    jc["model"] = std::string(ModelName(c.intrinsics.model));
    jc["intrinsics"] = IntrinsicsToJson(c.intrinsics);
    json pose = json::object();
    pose["rotation_vector"] = Array(VectorFromRotation(c.cam_from_world.rotation));
    pose["translation"] = Array(c.cam_from_world.translation);
    jc["pose"] = std::move(pose);
    jc["fixed"] = c.fixed;
    if (!c.adjust_intrinsics.empty()) {
      const auto names = IntrinsicNames(c.intrinsics.model);
      json adjusted = json::array();
      for (int k : c.adjust_intrinsics) {
        // An invalid index stays visible (and is rejected when read back).
        if (k >= 0 && k < static_cast<int>(names.size())) {
          adjusted.push_back(std::string(names[k]));
        } else {
          adjusted.push_back(k);
        }
      }
      jc["adjust_intrinsics"] = std::move(adjusted);
    }
    if (!c.intrinsics_group.empty()) jc["intrinsics_group"] = c.intrinsics_group;
    cameras.push_back(std::move(jc));
  }
  out["cameras"] = std::move(cameras);
  json points = json::array();
  for (const Point& p : network.points) {
    json jp = json::object();
    jp["id"] = p.id;
    jp["xyz"] = Array(p.is_control ? p.control.xyz : p.xyz);
    if (p.is_control) {
      json control = json::object();
      control["sigma"] = Array(p.control.sigma);
      jp["control"] = std::move(control);
    }
    points.push_back(std::move(jp));
  }
  out["points"] = std::move(points);
  json observations = json::array();
  const int nc = static_cast<int>(network.cameras.size());
  const int np = static_cast<int>(network.points.size());
  for (const Observation& o : network.observations) {
    json jo = json::object();
    if (o.camera >= 0 && o.camera < nc) {
      jo["camera"] = network.cameras[o.camera].id;
    } else {
      jo["camera"] = o.camera;
    }
    if (o.point >= 0 && o.point < np) {
      jo["point"] = network.points[o.point].id;
    } else {
      jo["point"] = nullptr;
    }
    jo["uv"] = Array(o.uv);
    if (o.sigma_px[0] == o.sigma_px[1]) {
      jo["sigma_px"] = o.sigma_px[0];
    } else {
      jo["sigma_px"] = Array(o.sigma_px);
    }
    observations.push_back(std::move(jo));
  }
  out["observations"] = std::move(observations);
  if (!network.meta.is_null()) out["meta"] = network.meta;
  return out;
}

Status WriteNetworkFile(const std::string& path, const Network& network) {
  try {
    const json j = NetworkToJson(network);
    if (Status s = CheckFinite(j, path, "the network"); !s.ok()) return s;
    return WriteText(path, j.dump(2, ' ', false, json::error_handler_t::replace) + "\n");
  } catch (const std::exception& e) {
    return Error{path + ": cannot write the network: " + e.what()};
  }
}

nlohmann::json ResultToJson(const Network& solved, const Solution& solution) {
  const Summary& s = solution.summary;
  json out = json::object();
  out["format"] = kResultFormat;
  out["method"] = std::string(MethodName(s.method));
  out["converged"] = s.converged;
  out["iterations"] = s.iterations;
  out["phi"] = s.phi;
  out["redundancy"] = s.redundancy;
  out["sigma0"] = s.sigma0;
  out["time_us"] = s.time_us;
  json history = json::array();
  for (const IterationRecord& h : s.history) {
    json jh = json::object();
    jh["iteration"] = h.iteration;
    jh["max_correction"] = h.max_correction;
    jh["phi"] = h.phi;
    history.push_back(std::move(jh));
  }
  out["history"] = std::move(history);

  json cameras = json::array();
  for (size_t i = 0; i < solved.cameras.size(); ++i) {
    const Camera& c = solved.cameras[i];
    const CameraSolution cs = i < solution.cameras.size() ? solution.cameras[i] : CameraSolution{};
    json jc = json::object();
    jc["id"] = c.id;
    jc["pose"] = PoseToJson(c.cam_from_world);
    jc["intrinsics"] = IntrinsicsToJson(c.intrinsics);
    // Flagged: the uncertainty is not meaningful (and may be NaN); zeros.
    const Eigen::Vector3d zero = Eigen::Vector3d::Zero();
    jc["sigma_center"] = Array(cs.flagged ? zero : cs.sigma_center);
    jc["sigma_omega_phi_kappa_deg"] =
        Array(cs.flagged ? zero : Eigen::Vector3d(kDegPerRad * cs.sigma_omega_phi_kappa_rad));
    json sigma_intrinsics = json::object();
    const auto names = IntrinsicNames(c.intrinsics.model);
    for (int k : c.adjust_intrinsics) {
      if (k < 0 || k >= static_cast<int>(names.size())) continue;
      sigma_intrinsics[std::string(names[k])] = cs.flagged ? 0.0 : cs.sigma_intrinsics[k];
    }
    jc["sigma_intrinsics"] = std::move(sigma_intrinsics);
    if (cs.flagged) jc["flagged"] = true;
    cameras.push_back(std::move(jc));
  }
  out["cameras"] = std::move(cameras);

  json points = json::array();
  for (size_t i = 0; i < solved.points.size(); ++i) {
    const Point& p = solved.points[i];
    const PointSolution ps = i < solution.points.size() ? solution.points[i] : PointSolution{};
    json jp = json::object();
    jp["id"] = p.id;
    jp["xyz"] = Array(p.xyz);
    const Eigen::Matrix3d q = ps.flagged ? Eigen::Matrix3d::Zero() : ps.covariance;
    jp["covariance"] = json::array({q(0, 0), q(0, 1), q(0, 2), q(1, 1), q(1, 2), q(2, 2)});
    jp["rays"] = ps.rays;
    if (ps.flagged) jp["flagged"] = true;
    points.push_back(std::move(jp));
  }
  out["points"] = std::move(points);

  json observations = json::array();
  const int nc = static_cast<int>(solved.cameras.size());
  const int np = static_cast<int>(solved.points.size());
  for (size_t i = 0; i < solved.observations.size(); ++i) {
    const Observation& o = solved.observations[i];
    const ObservationSolution os =
        i < solution.observations.size() ? solution.observations[i] : ObservationSolution{};
    json jo = json::object();
    if (o.camera >= 0 && o.camera < nc) {
      jo["camera"] = solved.cameras[o.camera].id;
    } else {
      jo["camera"] = nullptr;
    }
    if (o.point >= 0 && o.point < np) {
      jo["point"] = solved.points[o.point].id;
    } else {
      jo["point"] = nullptr;
    }
    Eigen::Vector2d r = os.residual_px;
    if (!os.used && !r.allFinite()) r.setZero();
    jo["residual_px"] = Array(r);
    jo["outlier"] = os.outlier;
    if (!os.used) jo["used"] = false;
    observations.push_back(std::move(jo));
  }
  out["observations"] = std::move(observations);
  return out;
}

Status WriteResultFile(const std::string& path, const Network& solved, const Solution& solution) {
  try {
    if (solution.cameras.size() != solved.cameras.size() ||
        solution.points.size() != solved.points.size() ||
        solution.observations.size() != solved.observations.size()) {
      return Error{path + ": not written: the solution does not match the network (" +
                   std::to_string(solution.cameras.size()) + "/" +
                   std::to_string(solved.cameras.size()) + " cameras, " +
                   std::to_string(solution.points.size()) + "/" +
                   std::to_string(solved.points.size()) + " points, " +
                   std::to_string(solution.observations.size()) + "/" +
                   std::to_string(solved.observations.size()) + " observations)"};
    }
    const json j = ResultToJson(solved, solution);
    if (Status s = CheckFinite(j, path, "the solution (a failed or diverged solve?)"); !s.ok()) {
      return s;
    }
    return WriteText(path, j.dump(2, ' ', false, json::error_handler_t::replace) + "\n");
  } catch (const std::exception& e) {
    return Error{path + ": cannot write the result: " + e.what()};
  }
}

}  // namespace sepadj
