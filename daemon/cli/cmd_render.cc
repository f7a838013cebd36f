// sepadj render [options] -o FRAME.png [--truth TRUTH.json]
//
// Renders a field of retro-reflective targets (core/sim/target_renderer.h:
// MakeTargetField + Render) and writes the frame (8- or 16-bit; PNG, PGM or
// TIFF by the extension) and its ground truth:
//
//   {"format": "sepadj.render-truth/1", "width": W, "height": H,
//    "camera": {"model": "opencv", "intrinsics": {"fx": ...}},
//    "options": {...},
//    "targets": [{"id": 1, "kind": "target" | "occluded" | "border",
//                 "visible": true, "projected_center_px": [u, v],
//                 "region_centroid_px": [u, v], "eccentricity_px": [du, dv],
//                 "diameter_px": 8.3, "peak_snr": 61.2, "cut_by_border": false,
//                 "occluded_fraction": 0}],
//    "blobs": [{"center_px": [u, v], "semi_major_px": 12, "semi_minor_px": 1.5,
//               "angle_rad": 0.3}]}
//
// region_centroid_px is what a centroid should measure; projected_center_px
// the projection of the target's 3D centre (they differ by the eccentricity).
//
// Exit codes: 0 written; 2 invalid options; 1 a file cannot be written.
#include <cstdio>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>

#include "core/sim/target_renderer.h"
#include "daemon/cli/commands.h"

namespace sepadj::cli {
namespace {

struct RenderArgs {
  TargetFieldOptions field;
  RenderOptions render;
  std::string output_path;
  std::string truth_path;
  std::string model = "opencv";
  std::string format = "mono8";
  bool no_distortion = false;
  double gradient_u = 0, gradient_v = 0;
};

nlohmann::ordered_json Pair(const Eigen::Vector2d& x) { return {x.x(), x.y()}; }

int RunRender(RenderArgs& args) {
  const auto model = ModelFromName(args.model);
  if (!model) {
    std::fprintf(stderr, "sepadj render: --model: \"%s\" (valid: opencv, photogrammetric)\n",
                 args.model.c_str());
    return 2;
  }
  args.field.model = *model;
  args.field.distortion = !args.no_distortion;
  if (args.format == "mono8") {
    args.render.format = PixelFormat::kMono8;
    args.render.bit_depth = 8;
  } else if (args.format == "mono16") {
    args.render.format = PixelFormat::kMono16;
    if (args.render.bit_depth == 8) args.render.bit_depth = 12;  // the default of mono16
  } else {
    std::fprintf(stderr, "sepadj render: --format: \"%s\" (valid: mono8, mono16)\n",
                 args.format.c_str());
    return 2;
  }
  args.render.background_gradient_e_per_px = {args.gradient_u, args.gradient_v};
  Result<TargetField> field = MakeTargetField(args.field);
  if (!field.ok()) {
    std::fprintf(stderr, "sepadj render: %s\n", field.error().message.c_str());
    return 2;
  }
  Result<RenderedScene> rendered = Render(field->camera, field->scene, args.render);
  if (!rendered.ok()) {
    std::fprintf(stderr, "sepadj render: %s\n", rendered.error().message.c_str());
    return 2;
  }
  const RenderedFrame& frame = rendered->frame;
  const cv::Mat image =
      frame.format == PixelFormat::kMono8
          ? cv::Mat(frame.height, frame.width, CV_8UC1, const_cast<uint8_t*>(frame.mono8.data()))
          : cv::Mat(frame.height, frame.width, CV_16UC1,
                    const_cast<uint16_t*>(frame.mono16.data()));
  bool written = false;
  try {
    written = cv::imwrite(args.output_path, image);
  } catch (const cv::Exception& e) {
    std::fprintf(stderr, "sepadj render: %s: %s\n", args.output_path.c_str(), e.what());
    return 1;
  }
  if (!written) {
    std::fprintf(stderr, "sepadj render: %s: cannot be written (extension .png, .pgm or .tif)\n",
                 args.output_path.c_str());
    return 1;
  }
  if (!args.truth_path.empty()) {
    nlohmann::ordered_json intrinsics = nlohmann::ordered_json::object();
    const Intrinsics& k = field->camera.intrinsics;
    const auto names = IntrinsicNames(k.model);
    for (size_t i = 0; i < names.size(); ++i) intrinsics[std::string(names[i])] = k[i];
    if (k.model == CameraModel::kPhotogrammetric) {
      intrinsics["pixel_size_mm"] = Pair(k.pixel_size_mm);
    }
    nlohmann::ordered_json targets = nlohmann::ordered_json::array();
    for (size_t t = 0; t < rendered->truth.size(); ++t) {
      const TargetTruth& tr = rendered->truth[t];
      const char* kind = static_cast<int>(t) < field->target_count ? "target"
                         : tr.occluded                             ? "occluded"
                                                                   : "border";
      targets.push_back({{"id", tr.id},
                         {"kind", kind},
                         {"visible", tr.visible},
                         {"projected_center_px", Pair(tr.projected_center_px)},
                         {"region_centroid_px", Pair(tr.region_centroid_px)},
                         {"eccentricity_px", Pair(tr.region_centroid_px - tr.projected_center_px)},
                         {"diameter_px", tr.diameter_px},
                         {"peak_snr", tr.peak_snr},
                         {"cut_by_border", tr.cut_by_border},
                         {"occluded_fraction", tr.occluded_fraction}});
    }
    nlohmann::ordered_json blobs = nlohmann::ordered_json::array();
    for (const ImageBlob& b : field->scene.blobs) {
      blobs.push_back({{"center_px", Pair(b.center_px)},
                       {"semi_major_px", b.semi_major_px},
                       {"semi_minor_px", b.semi_minor_px},
                       {"angle_rad", b.angle_rad}});
    }
    const nlohmann::ordered_json truth = {
        {"format", "sepadj.render-truth/1"},
        {"width", frame.width},
        {"height", frame.height},
        {"camera", {{"model", std::string(ModelName(k.model))}, {"intrinsics", intrinsics}}},
        {"options",
         {{"psf_sigma_px", args.render.psf_sigma_px},
          {"signal_e", args.field.signal_e},
          {"background_e", args.render.background_e},
          {"read_noise_e", args.render.read_noise_e},
          {"full_well_e", args.render.full_well_e},
          {"dn_per_e", args.render.DnPerE()},
          {"bit_depth", args.render.bit_depth},
          {"seed", args.render.seed}}},
        {"targets", targets},
        {"blobs", blobs}};
    std::ofstream file(args.truth_path);
    file << truth.dump(1) << "\n";
    file.close();
    if (!file) {
      std::fprintf(stderr, "sepadj render: %s: cannot be written\n", args.truth_path.c_str());
      return 1;
    }
  }
  std::printf("rendered %d targets, %zu distractor blobs, %zu occluded/border targets -> %s\n",
              field->target_count, field->scene.blobs.size(),
              rendered->truth.size() - field->target_count, args.output_path.c_str());
  return 0;
}

void AddRender(CLI::App& app) {
  auto args = std::make_shared<RenderArgs>();
  TargetFieldOptions& f = args->field;
  RenderOptions& r = args->render;
  CLI::App* cmd = app.add_subcommand(
      "render", "Render a frame of retro-reflective targets and write its ground truth");
  cmd->add_option("-o,--output", args->output_path, "Frame to write (.png, .pgm, .tif)")
      ->required();
  cmd->add_option("--truth", args->truth_path, "Ground truth to write (sepadj.render-truth/1)");
  cmd->add_option("--width", f.width, "Image width (px)")->capture_default_str();
  cmd->add_option("--height", f.height, "Image height (px)")->capture_default_str();
  cmd->add_option("--model", args->model, "opencv | photogrammetric")->capture_default_str();
  cmd->add_flag("--no-distortion", args->no_distortion, "All distortion coefficients zero");
  cmd->add_option("--targets", f.targets, "Number of targets")->capture_default_str();
  cmd->add_option("--min-diameter", f.min_diameter_px, "Smallest target (px)")
      ->capture_default_str();
  cmd->add_option("--max-diameter", f.max_diameter_px, "Largest target (px)")
      ->capture_default_str();
  cmd->add_option("--max-tilt-deg", f.max_tilt_deg, "Largest tilt from the line of sight")
      ->capture_default_str();
  cmd->add_option("--signal", f.signal_e, "Target signal (e- per pixel)")->capture_default_str();
  cmd->add_option("--glints", f.glints, "Saturated specks")->capture_default_str();
  cmd->add_option("--elongated", f.elongated, "Elongated blobs")->capture_default_str();
  cmd->add_option("--crosses", f.crosses, "Crossed bars")->capture_default_str();
  cmd->add_option("--occluded", f.occluded, "Targets occluded by 30-50%")->capture_default_str();
  cmd->add_option("--border", f.border, "Targets cut by the image border")->capture_default_str();
  cmd->add_option("--blur", r.psf_sigma_px, "PSF sigma (px)")->capture_default_str();
  cmd->add_option("--background", r.background_e, "Background (e-)")->capture_default_str();
  cmd->add_option("--gradient-u", args->gradient_u, "Background gradient (e-/px)");
  cmd->add_option("--gradient-v", args->gradient_v, "Background gradient (e-/px)");
  cmd->add_option("--read-noise", r.read_noise_e, "Read noise (e-)")->capture_default_str();
  cmd->add_option("--full-well", r.full_well_e, "Full well (e-)")->capture_default_str();
  cmd->add_option("--format", args->format, "mono8 | mono16")->capture_default_str();
  cmd->add_option("--bit-depth", r.bit_depth, "Significant bits of mono16 (9..16, default 12)");
  cmd->add_option("--seed", f.seed, "Random seed (geometry)")->capture_default_str();
  cmd->add_option("--noise-seed", r.seed, "Random seed (noise)")->capture_default_str();
  cmd->callback([args] { SetExitCode(RunRender(*args)); });
}

}  // namespace

SEPADJ_REGISTER_COMMAND(AddRender);

}  // namespace sepadj::cli
