#include "drivers/synthetic/synthetic_address.h"

#include <cmath>
#include <vector>

#include "core/sim/moving_scene.h"
#include "drivers/address_options.h"

namespace sepadj::drivers {

Result<SyntheticOptions> ParseSyntheticAddress(const std::string& address) {
  const std::string where = "synthetic:" + address + ": ";
  const std::size_t q = address.find('?');
  std::string id = address.substr(0, q);
  if (id.empty()) id = "synthetic";
  double width = 640, height = 480, targets = 20, rate = 30, seed = 1, frames = 0, fast = 0;
  if (q != std::string::npos) {
    Status parsed = ForEachAddressOption(
        std::string_view(address).substr(q + 1),
        [&](const std::string& key, const std::string& value) -> Status {
          double number = 0;
          if (!ParseAddressNumber(value, &number) || !(number >= 0)) {
            return Error{where + key + " \"" + value + "\": expected a number >= 0"};
          }
          if (key == "width") {
            width = number;
          } else if (key == "height") {
            height = number;
          } else if (key == "targets") {
            targets = number;
          } else if (key == "rate") {
            rate = number;
          } else if (key == "seed") {
            seed = number;
          } else if (key == "frames") {
            frames = number;
          } else if (key == "fast") {
            fast = number;
          } else {
            return Error{where + "unknown option \"" + key +
                         "\" (valid: width, height, targets, rate, seed, frames, fast)"};
          }
          return Status::Ok();
        });
    if (!parsed.ok()) return Error{parsed.message()};
  }
  if (width < 64 || height < 64 || width > 8192 || height > 8192) {
    return Error{where + "width and height must be 64..8192"};
  }
  if (targets < 1 || targets > 1000) return Error{where + "targets must be 1..1000"};
  if (!(rate > 0)) return Error{where + "rate must be > 0 Hz"};

  SyntheticOptions o;
  o.camera.id = id;
  o.camera.width = static_cast<int>(width);
  o.camera.height = static_cast<int>(height);
  o.camera.intrinsics.model = CameraModel::kOpenCv;
  o.camera.intrinsics[opencv_index::kFx] = width;
  o.camera.intrinsics[opencv_index::kFy] = width;
  o.camera.intrinsics[opencv_index::kCx] = (width - 1) / 2;
  o.camera.intrinsics[opencv_index::kCy] = (height - 1) / 2;
  // A grid over the middle 70 % of the view, 1000 mm away (the view at
  // that distance spans 1000 mm across the width).
  const int n = static_cast<int>(targets);
  const int columns = static_cast<int>(std::ceil(std::sqrt(n * width / height)));
  const int rows = (n + columns - 1) / columns;
  const double span_x = 0.7 * 1000, span_y = 0.7 * 1000 * height / width;
  std::vector<MovingTarget> scene_targets;
  for (int k = 0; k < n; ++k) {
    MovingTarget t;
    t.id = k + 1;
    const int a = k % columns, b = k / columns;
    t.xyz = Eigen::Vector3d(span_x * ((a + 0.5) / columns - 0.5), span_y * ((b + 0.5) / rows - 0.5),
                            1000);
    t.normal = Eigen::Vector3d(0, 0, -1);
    t.diameter = 10;
    t.on_part = true;
    scene_targets.push_back(t);
  }
  PartMotion motion;
  motion.center = Eigen::Vector3d(0, 0, 1000);
  motion.axis = Eigen::Vector3d::UnitZ();
  motion.rotation_deg_per_s = 5;
  Result<MovingScene> scene = MovingScene::Create(std::move(scene_targets), motion);
  if (!scene.ok()) return Error{where + scene.error().message};
  o.scene = std::make_shared<const MovingScene>(std::move(scene.value()));
  o.frame_rate_hz = rate;
  o.seed = static_cast<uint64_t>(seed);
  o.frames = static_cast<int64_t>(frames);
  o.real_time = fast == 0;
  if (Status s = o.Validate(); !s.ok()) return Error{where + s.message()};
  return o;
}

Result<std::unique_ptr<FrameSource>> CreateSyntheticSourceFromAddress(const std::string& address) {
  Result<SyntheticOptions> o = ParseSyntheticAddress(address);
  if (!o.ok()) return o.error();
  return MakeSyntheticSource(std::move(o.value()));
}

}  // namespace sepadj::drivers
