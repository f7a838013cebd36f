// sepadj record and sepadj info, end to end on the in-process fake camera:
// record, describe (text and JSON), verify, and name damaged files.
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

namespace {

namespace fs = std::filesystem;

struct CliRun {
  int exit_code;
  std::string out;
};

CliRun Cli(const std::string& args) {
  const std::string command = std::string(SEPADJ_CLI) + " " + args + " 2>&1";
  FILE* pipe = popen(command.c_str(), "r");
  std::string out;
  char buffer[4096];
  while (std::fgets(buffer, sizeof buffer, pipe) != nullptr) out += buffer;
  const int status = pclose(pipe);
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, out};
}

fs::path TempDir(const std::string& name) {
  fs::path dir =
      fs::temp_directory_path() / ("sepadj_cli_" + name + "_" + std::to_string(getpid()));
  fs::remove_all(dir);
  return dir;
}

// `sepadj info DIR --json [--verify]`: its JSON, null when it failed.
nlohmann::json InfoJson(const fs::path& dir, bool verify) {
  CliRun info = Cli("info " + dir.string() + " --json" + (verify ? " --verify" : ""));
  EXPECT_EQ(info.exit_code, 0) << info.out;
  const size_t brace = info.out.find('{');
  if (info.exit_code != 0 || brace == std::string::npos) return nullptr;
  return nlohmann::json::parse(info.out.substr(brace));
}

TEST(RecordCli, RecordsTwoFakeCamerasAndInfoDescribesThem) {
  const fs::path dir = TempDir("two");
  CliRun rec =
      Cli("record --camera aravis:fake --camera aravis:fake:GV02 --frames 12 "
          "--frame-rate 100 -o " +
          dir.string());
  ASSERT_EQ(rec.exit_code, 0) << rec.out;
  const nlohmann::json j = InfoJson(dir, false);
  ASSERT_FALSE(j.is_null());
  ASSERT_EQ(j["cameras"].size(), 2u);
  EXPECT_EQ(j["cameras"][0]["id"], "GV01");
  EXPECT_EQ(j["cameras"][1]["id"], "GV02");
  for (const auto& c : j["cameras"]) {
    EXPECT_EQ(c["frames"], 12);
    EXPECT_EQ(c["width"], 512);
    EXPECT_EQ(c["pixel_format"], "Mono8");
    EXPECT_EQ(c["incomplete"], 0);
    EXPECT_GT(c["rate_hz"].get<double>(), 0);
    EXPECT_GT(c["span_s"].get<double>(), 0);
  }
  CliRun text = Cli("info " + dir.string() + " --verify");
  EXPECT_EQ(text.exit_code, 0) << text.out;
  EXPECT_NE(text.out.find("GV01"), std::string::npos);
  EXPECT_NE(text.out.find("verified 12 frames, 0 damaged"), std::string::npos) << text.out;
  fs::remove_all(dir);
}

TEST(RecordCli, VerifyNamesEachDamagedFile) {
  const fs::path dir = TempDir("damaged");
  ASSERT_EQ(
      Cli("record --camera aravis:fake --frames 6 --frame-rate 100 -o " + dir.string()).exit_code,
      0);
  fs::resize_file(dir / "GV01" / "frame_00000002.pgm", 1000);
  {
    std::fstream f(dir / "GV01" / "frame_00000004.pgm",
                   std::ios::binary | std::ios::in | std::ios::out);
    f.seekp(5000);
    f.put('\x01');
    f.seekp(5001);
    f.put('\x02');
  }
  CliRun plain = Cli("info " + dir.string());
  EXPECT_EQ(plain.exit_code, 0) << plain.out;  // without --verify, frames are not read
  CliRun verify = Cli("info " + dir.string() + " --verify");
  EXPECT_EQ(verify.exit_code, 1) << verify.out;
  EXPECT_NE(verify.out.find("GV01/frame_00000002.pgm: truncated"), std::string::npos) << verify.out;
  EXPECT_NE(verify.out.find("GV01/frame_00000004.pgm: pixel data damaged"), std::string::npos)
      << verify.out;
  EXPECT_NE(verify.out.find("verified 4 frames, 2 damaged"), std::string::npos) << verify.out;
  // The player still plays the rest.
  const fs::path copy = TempDir("copy");
  CliRun again = Cli("record --camera player:" + dir.string() + " --frames 4 -o " + copy.string());
  EXPECT_EQ(again.exit_code, 0) << again.out;
  EXPECT_NE(again.out.find("frame_00000002.pgm"), std::string::npos) << again.out;
  fs::remove_all(dir);
  fs::remove_all(copy);
}

TEST(RecordCli, ConfigRecordsEveryCameraOfTheCell) {
  // The demo cell's four synthetic cameras at 30 Hz, 6 frames each, with
  // the cell as the calibration snapshot.
  const fs::path dir = TempDir("cell");
  CliRun run = Cli("record --config " + std::string(SEPADJ_SOURCE_DIR) +
                   "/config/demo.yaml --frames 6 -o " + dir.string());
  ASSERT_EQ(run.exit_code, 0) << run.out;
  const nlohmann::json j = InfoJson(dir, true);
  ASSERT_FALSE(j.is_null());
  ASSERT_EQ(j.at("cameras").size(), 4u);
  for (size_t i = 0; i < 4; ++i) {
    const nlohmann::json& c = j.at("cameras")[i];
    EXPECT_EQ(c.at("id"), "cam" + std::to_string(i));
    EXPECT_EQ(c.at("frames"), 6);
    EXPECT_EQ(c.at("width"), 1024);
  }
  std::ifstream manifest(dir / "manifest.json");
  const nlohmann::json m = nlohmann::json::parse(manifest);
  EXPECT_EQ(m.at("calibration").at("cameras").size(), 4u);
  EXPECT_EQ(m.at("calibration").at("points").size(), 6u);  // the control targets
  fs::remove_all(dir);
}

TEST(RecordCli, SyntheticCameraByAddress) {
  const fs::path dir = TempDir("synthetic");
  CliRun run =
      Cli("record --camera 'synthetic:look?width=320&height=240&targets=9&fast=1' "
          "--frames 5 -o " +
          dir.string());
  ASSERT_EQ(run.exit_code, 0) << run.out;
  const nlohmann::json j = InfoJson(dir, true);
  ASSERT_FALSE(j.is_null());
  ASSERT_EQ(j.at("cameras").size(), 1u);
  EXPECT_EQ(j.at("cameras")[0].at("id"), "look");
  EXPECT_EQ(j.at("cameras")[0].at("frames"), 5);
  EXPECT_EQ(j.at("cameras")[0].at("width"), 320);
  CliRun bad = Cli("record --camera 'synthetic:?colour=1' --frames 1 -o " + dir.string() + "_bad");
  EXPECT_EQ(bad.exit_code, 2);
  EXPECT_NE(bad.out.find("synthetic:?colour=1: unknown option \"colour\" (valid: width, height, "
                         "targets, rate, seed, frames, fast)"),
            std::string::npos)
      << bad.out;
  fs::remove_all(dir);
}

TEST(RecordCli, BadArgumentsAreRefused) {
  const fs::path dir = TempDir("bad");
  CliRun none = Cli("record --frames 3 -o " + dir.string());
  EXPECT_EQ(none.exit_code, 2);
  EXPECT_NE(none.out.find("give either --config CELL.yaml or at least one --camera"),
            std::string::npos)
      << none.out;
  CliRun config =
      Cli("record --config " + (dir / "nothing.yaml").string() + " --frames 3 -o " + dir.string());
  EXPECT_EQ(config.exit_code, 2);
  EXPECT_NE(config.out.find("nothing.yaml"), std::string::npos) << config.out;
  CliRun backend = Cli("record --camera usb:0 --frames 3 -o " + dir.string());
  EXPECT_EQ(backend.exit_code, 2);
  EXPECT_NE(backend.out.find("aravis, libcamera, player"), std::string::npos) << backend.out;
  CliRun format =
      Cli("record --camera aravis:fake --pixel-format Mono12 --frames 3 -o " + dir.string());
  EXPECT_EQ(format.exit_code, 2) << format.out;  // the fake camera has no Mono12
  EXPECT_NE(format.out.find("Mono12 refused"), std::string::npos) << format.out;
  CliRun missing = Cli("info " + dir.string() + "_nothing");
  EXPECT_EQ(missing.exit_code, 2);
  EXPECT_NE(missing.out.find("manifest.json: cannot open"), std::string::npos) << missing.out;
  fs::remove_all(dir);
}

}  // namespace
