// sepadj detect FRAME... [detection options] -o DETECTIONS.json
//
// Reads 8- and 16-bit monochrome PNG, PGM or TIFF frames (OpenCV imgcodecs,
// IMREAD_UNCHANGED), finds the targets in each (core/detect) and writes
// `sepadj.detections/1`:
//
//   {"format": "sepadj.detections/1",
//    "frames": [{"file": "frame000.png", "width": 1024, "height": 768, "time_us": 210.5,
//                "targets": [{"uv": [412.318, 96.004], "sigma_px": [0.011, 0.012],
//                             "diameter_px": 8.1, "peak": 187, "area_px": 52}],
//                "rejected": {"elongated": 3, "too_small": 1}}]}
//
// uv in the network spec's convention (centre of the top-left pixel at
// (0, 0)); time_us is the detection alone (not the file reading); rejected
// lists the reasons with a non-zero count. Every frame is read and checked
// before anything is written.
//
// Exit codes: 0 done; 2 invalid input (a missing, unreadable, colour or
// wrong-depth frame; bad options), the message naming the file; 1 the output
// cannot be written.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/detect/centroid_detector.h"
#include "daemon/cli/commands.h"

namespace sepadj::cli {
namespace {

struct DetectArgs {
  std::vector<std::string> frames;
  std::string output_path;
  DetectorOptions options;
  std::string threshold = "local";
  std::string weighting = "intensity";
  int bit_depth = 16;  // of 16-bit frames
};

double Round(double x, double unit) { return std::round(x / unit) * unit; }

// The frame as a single-channel 8- or 16-bit image, or the reason it is not.
std::optional<cv::Mat> ReadFrame(const std::string& path, std::string* error) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) {
    *error = path + ": no such file";
    return std::nullopt;
  }
  cv::Mat image;
  try {
    image = cv::imread(path, cv::IMREAD_UNCHANGED);
  } catch (const cv::Exception& e) {
    *error = path + ": cannot be read as an image: " + e.what();
    return std::nullopt;
  }
  if (image.empty()) {
    *error = path + ": cannot be read as an image (8- or 16-bit PNG, PGM or TIFF expected)";
    return std::nullopt;
  }
  if (image.channels() != 1) {
    *error = path + ": a colour image (" + std::to_string(image.channels()) +
             " channels); sepadj detect needs monochrome frames";
    return std::nullopt;
  }
  if (image.depth() != CV_8U && image.depth() != CV_16U) {
    const char* names[] = {"8-bit unsigned", "8-bit signed", "16-bit unsigned", "16-bit signed",
                           "32-bit integer", "32-bit float", "64-bit float",    "16-bit float"};
    *error = path + ": " + names[image.depth()] +
             " pixels; sepadj detect reads 8- or 16-bit unsigned monochrome frames";
    return std::nullopt;
  }
  return image;
}

int RunDetect(DetectArgs& args) {
  if (args.threshold == "global") {
    args.options.threshold_mode = ThresholdMode::kGlobal;
  } else if (args.threshold != "local") {
    std::fprintf(stderr, "sepadj detect: --threshold: \"%s\" (valid: local, global)\n",
                 args.threshold.c_str());
    return 2;
  }
  if (args.weighting == "squared") {
    args.options.weighting = CentroidWeighting::kSquared;
  } else if (args.weighting != "intensity") {
    std::fprintf(stderr, "sepadj detect: --weighting: \"%s\" (valid: intensity, squared)\n",
                 args.weighting.c_str());
    return 2;
  }
  if (Status s = args.options.Validate(); !s.ok()) {
    std::fprintf(stderr, "sepadj detect: %s\n", s.message().c_str());
    return 2;
  }
  if (args.bit_depth < 9 || args.bit_depth > 16) {
    std::fprintf(stderr, "sepadj detect: --bit-depth %d: must be 9..16\n", args.bit_depth);
    return 2;
  }
  std::vector<cv::Mat> images;
  for (const std::string& path : args.frames) {
    std::string error;
    std::optional<cv::Mat> image = ReadFrame(path, &error);
    if (!image) {
      std::fprintf(stderr, "sepadj detect: %s\n", error.c_str());
      return 2;
    }
    images.push_back(std::move(*image));
  }
  nlohmann::ordered_json frames = nlohmann::ordered_json::array();
  std::optional<CentroidDetector> detector;
  int width = 0, height = 0;
  for (size_t f = 0; f < images.size(); ++f) {
    const cv::Mat& image = images[f];
    if (!detector || image.cols != width || image.rows != height) {
      Result<CentroidDetector> created =
          CentroidDetector::Create(args.options, image.cols, image.rows);
      if (!created.ok()) {
        std::fprintf(stderr, "sepadj detect: %s: %s\n", args.frames[f].c_str(),
                     created.error().message.c_str());
        return 2;
      }
      detector.emplace(std::move(created).value());
      width = image.cols;
      height = image.rows;
    }
    ImageView view;
    view.data = reinterpret_cast<const std::byte*>(image.data);
    view.width = image.cols;
    view.height = image.rows;
    view.stride_bytes = static_cast<std::ptrdiff_t>(image.step);
    view.format = image.depth() == CV_8U ? PixelFormat::kMono8 : PixelFormat::kMono16;
    view.bit_depth = image.depth() == CV_8U ? 8 : args.bit_depth;
    const auto start = std::chrono::steady_clock::now();
    const Status status = detector->Detect(view);
    const double time_us =
        std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - start).count();
    if (!status.ok()) {
      std::fprintf(stderr, "sepadj detect: %s: %s\n", args.frames[f].c_str(),
                   status.message().c_str());
      return 2;
    }
    nlohmann::ordered_json targets = nlohmann::ordered_json::array();
    for (const Detection& d : detector->detections()) {
      targets.push_back({{"uv", {Round(d.uv.x(), 1e-4), Round(d.uv.y(), 1e-4)}},
                         {"sigma_px", {Round(d.sigma_px.x(), 1e-5), Round(d.sigma_px.y(), 1e-5)}},
                         {"diameter_px", Round(d.diameter_px, 1e-2)},
                         {"peak", d.peak},
                         {"area_px", d.area_px}});
    }
    nlohmann::ordered_json rejected = nlohmann::ordered_json::object();
    const DetectionSummary& summary = detector->summary();
    for (int r = 0; r < kRejectReasonCount; ++r) {
      if (summary.rejected[r] > 0) {
        rejected[std::string(RejectReasonName(static_cast<RejectReason>(r)))] = summary.rejected[r];
      }
    }
    nlohmann::ordered_json frame = {
        {"file", args.frames[f]},        {"width", image.cols},
        {"height", image.rows},          {"time_us", Round(time_us, 0.1)},
        {"targets", std::move(targets)}, {"rejected", std::move(rejected)}};
    if (summary.overflow) frame["overflow"] = true;
    frames.push_back(std::move(frame));
    std::printf("%s: %d targets, %d blobs rejected, background %.1f DN, noise %.2f DN, %.1f us\n",
                args.frames[f].c_str(), summary.accepted, summary.blobs - summary.accepted,
                summary.background_dn, summary.noise_dn, time_us);
  }
  const nlohmann::ordered_json out = {{"format", "sepadj.detections/1"}, {"frames", frames}};
  std::ofstream file(args.output_path);
  file << out.dump(1) << "\n";
  file.close();
  if (!file) {
    std::fprintf(stderr, "sepadj detect: %s: cannot be written\n", args.output_path.c_str());
    return 1;
  }
  return 0;
}

void AddDetect(CLI::App& app) {
  auto args = std::make_shared<DetectArgs>();
  DetectorOptions& o = args->options;
  CLI::App* cmd = app.add_subcommand(
      "detect", "Find the targets in 8/16-bit monochrome frames (PNG, PGM, TIFF)");
  cmd->add_option("frames", args->frames, "Frames to read")->required();
  cmd->add_option("-o,--output", args->output_path, "Detections file (sepadj.detections/1)")
      ->required();
  cmd->add_option("--threshold", args->threshold, "local | global")->capture_default_str();
  cmd->add_option("--threshold-sigmas", o.threshold_sigmas, "Threshold above background (noise)")
      ->capture_default_str();
  cmd->add_option("--min-threshold-dn", o.min_threshold_dn, "Smallest threshold step (DN)")
      ->capture_default_str();
  cmd->add_option("--tile-px", o.tile_px, "Background tile size")->capture_default_str();
  cmd->add_option("--min-area", o.min_area_px, "Smallest blob (px)")->capture_default_str();
  cmd->add_option("--max-area", o.max_area_px, "Largest blob (px)")->capture_default_str();
  cmd->add_option("--max-aspect", o.max_aspect, "Largest aspect ratio")->capture_default_str();
  cmd->add_option("--min-fill", o.min_fill, "Smallest fill of the moment ellipse")
      ->capture_default_str();
  cmd->add_option("--max-asymmetry", o.max_asymmetry, "Largest normalised third moment")
      ->capture_default_str();
  cmd->add_option("--max-saturated", o.max_saturated_px, "Most saturated pixels")
      ->capture_default_str();
  cmd->add_option("--min-contrast", o.min_contrast_dn, "Smallest peak above background (DN)")
      ->capture_default_str();
  cmd->add_option("--weighting", args->weighting, "intensity | squared")->capture_default_str();
  cmd->add_option("--aperture-margin", o.aperture_margin_px, "Aperture beyond the blob (px)")
      ->capture_default_str();
  cmd->add_option("--electrons-per-dn", o.electrons_per_dn,
                  "Camera gain, for the shot noise in sigma_px (0: unknown)")
      ->capture_default_str();
  cmd->add_option("--bit-depth", args->bit_depth,
                  "Significant bits of 16-bit frames (12 for a 12-bit camera)")
      ->capture_default_str();
  cmd->callback([args] { SetExitCode(RunDetect(*args)); });
}

}  // namespace

SEPADJ_REGISTER_COMMAND(AddDetect);

}  // namespace sepadj::cli
