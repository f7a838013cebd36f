// sepadj info: describes a recording (drivers/player/recording_info.h).
//
//   sepadj info DIR [--json] [--verify]
//
// Exit 0; 1 when --verify found a damaged frame or the index has damaged
// lines (each is named); 2 when DIR is not a readable recording.
#include <cstdio>
#include <memory>
#include <string>

#include "daemon/cli/commands.h"
#include "drivers/player/recording_info.h"

namespace sepadj::cli {
namespace {

struct InfoArgs {
  std::string directory;
  bool json = false;
  bool verify = false;
};

int RunInfo(const InfoArgs& args) {
  Result<drivers::RecordingSummary> summary =
      drivers::SummarizeRecording(args.directory, args.verify);
  if (!summary.ok()) {
    std::fprintf(stderr, "sepadj info: %s\n", summary.error().message.c_str());
    return 2;
  }
  const drivers::RecordingSummary& s = *summary;
  if (args.json) {
    std::printf("%s\n", s.ToJson().dump(2).c_str());
  } else {
    std::printf("recording %s (%s)\n", s.directory.c_str(),
                s.finished ? "finished" : "NOT finished: the recorder did not end normally");
    for (const drivers::CameraSummary& c : s.cameras) {
      std::printf(
          "  %-12s %dx%d %s/%d bit  %llu frames  %.3f s  %.2f Hz  incomplete %llu  lost %llu"
          "  sequence gaps %llu  reconnections %llu\n",
          c.camera.id.c_str(), c.camera.width, c.camera.height,
          std::string(drivers::PixelFormatName(c.camera.pixel_format)).c_str(),
          c.camera.significant_bits, static_cast<unsigned long long>(c.frames), c.span_s, c.rate_hz,
          static_cast<unsigned long long>(c.incomplete), static_cast<unsigned long long>(c.lost),
          static_cast<unsigned long long>(c.sequence_gaps),
          static_cast<unsigned long long>(c.camera.stats.reconnections));
      if (args.verify) {
        std::printf("  %-12s verified %llu frames, %zu damaged\n", "",
                    static_cast<unsigned long long>(c.verified), c.damaged.size());
      }
    }
  }
  for (const std::string& w : s.warnings) std::fprintf(stderr, "sepadj info: %s\n", w.c_str());
  for (const drivers::CameraSummary& c : s.cameras) {
    for (const std::string& d : c.damaged)
      std::fprintf(stderr, "sepadj info: damaged: %s\n", d.c_str());
  }
  return s.damaged() ? 1 : 0;
}

void AddInfo(CLI::App& app) {
  auto args = std::make_shared<InfoArgs>();
  CLI::App* cmd = app.add_subcommand("info", "Describe a recording: frames, span, rate, losses");
  cmd->add_option("directory", args->directory, "Recording folder")->required();
  cmd->add_flag("--json", args->json, "JSON: {\"cameras\": [{\"id\": ..., \"frames\": N, ...}]}");
  cmd->add_flag("--verify", args->verify, "Read every frame and name each damaged file");
  cmd->callback([args] { SetExitCode(RunInfo(*args)); });
}

}  // namespace

SEPADJ_REGISTER_COMMAND(AddInfo);

}  // namespace sepadj::cli
