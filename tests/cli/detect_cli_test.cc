// sepadj render and sepadj detect, run as processes.
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>

namespace {

namespace fs = std::filesystem;

struct Outcome {
  int exit_code = -1;
  std::string err;
};

class DetectCli : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("sepadj_detect_cli_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  std::string Path(const std::string& name) const { return (dir_ / name).string(); }

  Outcome Run(const std::string& args) const {
    const std::string err = Path("stderr.txt");
    const std::string command =
        std::string(SEPADJ_CLI) + " " + args + " > " + Path("stdout.txt") + " 2> " + err;
    const int status = std::system(command.c_str());
    Outcome o;
    o.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
    std::ifstream in(err);
    std::stringstream s;
    s << in.rdbuf();
    o.err = s.str();
    return o;
  }

  static nlohmann::json Load(const std::string& path) {
    std::ifstream in(path);
    return nlohmann::json::parse(in);
  }

  fs::path dir_;
};

// Detections of the rendered targets against the truth: every target found
// within tolerance_px of its region centroid, nothing else.
void ExpectMatchesTruth(const nlohmann::json& frame, const nlohmann::json& truth,
                        double tolerance_px) {
  int targets = 0, matched = 0;
  double worst = 0;
  for (const auto& t : truth["targets"]) {
    if (t["kind"] != "target") continue;
    ++targets;
    const double u = t["region_centroid_px"][0], v = t["region_centroid_px"][1];
    for (const auto& d : frame["targets"]) {
      const double e = std::hypot(d["uv"][0].get<double>() - u, d["uv"][1].get<double>() - v);
      if (e < 0.5) {
        ++matched;
        worst = std::max(worst, e);
        EXPECT_GT(d["sigma_px"][0].get<double>(), 0);
        EXPECT_LT(d["sigma_px"][0].get<double>(), 0.05);
      }
    }
  }
  EXPECT_GT(targets, 0);
  EXPECT_EQ(matched, targets);
  EXPECT_EQ(frame["targets"].size(), static_cast<size_t>(targets));
  EXPECT_LT(worst, tolerance_px);
}

TEST_F(DetectCli, RendersAndDetects8And16BitFrames) {
  ASSERT_EQ(Run("render --width 640 --height 480 --targets 40 --glints 3 --elongated 3 "
                "--occluded 3 --border 3 --seed 5 -o " +
                Path("f8.png") + " --truth " + Path("t8.json"))
                .exit_code,
            0);
  ASSERT_EQ(Run("render --width 640 --height 480 --targets 40 --format mono16 --bit-depth 12 "
                "--model photogrammetric --seed 6 -o " +
                Path("f16.tif") + " --truth " + Path("t16.json"))
                .exit_code,
            0);
  const Outcome o = Run("detect " + Path("f8.png") + " " + Path("f16.tif") + " --bit-depth 12 -o " +
                        Path("d.json"));
  ASSERT_EQ(o.exit_code, 0) << o.err;
  const nlohmann::json d = Load(Path("d.json"));
  EXPECT_EQ(d["format"], "sepadj.detections/1");
  ASSERT_EQ(d["frames"].size(), 2u);
  const nlohmann::json& f8 = d["frames"][0];
  EXPECT_EQ(f8["file"], Path("f8.png"));
  EXPECT_EQ(f8["width"], 640);
  EXPECT_EQ(f8["height"], 480);
  EXPECT_GT(f8["time_us"].get<double>(), 0);
  ExpectMatchesTruth(f8, Load(Path("t8.json")), 0.05);
  EXPECT_EQ(f8["rejected"]["saturated"], 3);
  EXPECT_EQ(f8["rejected"]["elongated"], 3);
  EXPECT_EQ(f8["rejected"]["asymmetric"], 3);
  EXPECT_EQ(f8["rejected"]["border"], 3);
  for (const auto& [reason, count] : f8["rejected"].items()) EXPECT_GT(count.get<int>(), 0);
  const nlohmann::json& t0 = f8["targets"][0];
  for (const char* key : {"uv", "sigma_px", "diameter_px", "peak", "area_px"}) {
    EXPECT_TRUE(t0.contains(key)) << key;
  }
  ExpectMatchesTruth(d["frames"][1], Load(Path("t16.json")), 0.05);
}

TEST_F(DetectCli, BadFramesAreNamedAndNothingIsWritten) {
  {
    std::ofstream(Path("text.png")) << "not an image\n";
    // A colour PPM and a float PFM: readable images of the wrong kind.
    std::ofstream ppm(Path("colour.ppm"), std::ios::binary);
    ppm << "P6\n2 2\n255\n" << std::string(12, '\x40');
    std::ofstream pfm(Path("float.pfm"), std::ios::binary);
    pfm << "Pf\n2 2\n-1.0\n";
    const float pixels[4] = {0.1f, 0.2f, 0.3f, 0.4f};
    pfm.write(reinterpret_cast<const char*>(pixels), sizeof pixels);
  }
  struct Case {
    std::string file, message;
  };
  for (const Case& c :
       {Case{"missing.png", "no such file"}, Case{"text.png", "cannot be read"},
        Case{"colour.ppm", "colour image (3 channels)"}, Case{"float.pfm", "32-bit float"}}) {
    const Outcome o = Run("detect " + Path(c.file) + " -o " + Path("d.json"));
    EXPECT_EQ(o.exit_code, 2) << c.file;
    EXPECT_NE(o.err.find(Path(c.file)), std::string::npos) << o.err;
    EXPECT_NE(o.err.find(c.message), std::string::npos) << o.err;
    EXPECT_FALSE(fs::exists(Path("d.json"))) << c.file;
  }
  const Outcome bad_option =
      Run("detect " + Path("text.png") + " --threshold odd -o " + Path("d.json"));
  EXPECT_EQ(bad_option.exit_code, 2);
  EXPECT_NE(bad_option.err.find("--threshold"), std::string::npos);
}

}  // namespace
