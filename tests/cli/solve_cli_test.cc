// sepadj simulate and sepadj solve, run as processes: the exit codes and
// messages of README.md.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "tests/support/process.h"

namespace {

namespace fs = std::filesystem;

class SolveCli : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("sepadj_solve_cli_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  std::string Path(const std::string& name) const { return (dir_ / name).string(); }

  // Exit code; stdout and stderr together in output_.
  int Run(std::vector<std::string> args) {
    args.insert(args.begin(), SEPADJ_CLI);
    sepadj::testing::ChildProcess child(args, /*capture_stderr=*/true);
    if (child.pid() <= 0) return -1;
    output_ = child.ReadAll();
    return child.Wait();
  }
  // A network of 4 cameras x 100 points from the simulator.
  void Simulate(const std::string& path, std::vector<std::string> options) {
    std::vector<std::string> args = {"simulate", "--cameras", "4", "--points", "100"};
    args.insert(args.end(), options.begin(), options.end());
    args.insert(args.end(), {"-o", path, "--truth", Path("truth.json")});
    ASSERT_EQ(Run(args), 0) << output_;
  }

  fs::path dir_;
  std::string output_;
};

TEST_F(SolveCli, ConvergedBudgetAndInvalidInputExitCodes) {
  const std::string net = Path("net.json"), result = Path("result.json");
  Simulate(net, {"--datum", "fixed-control", "--start", "cold"});
  ASSERT_EQ(Run({"solve", net, "-o", result}), 0) << output_;
  std::ifstream in(result);
  const nlohmann::json r = nlohmann::json::parse(in);
  EXPECT_EQ(r["format"], "sepadj.result/1");
  EXPECT_TRUE(r["converged"].get<bool>());
  // One iteration from a cold start: the budget ends it.
  fs::remove(result);
  EXPECT_EQ(Run({"solve", net, "--max-iterations", "1", "-o", result}), 3) << output_;
  EXPECT_TRUE(fs::exists(result));
  // Invalid input: named, nothing written.
  std::ofstream(Path("bad.json")) << R"({"format": "sepadj.network/1", "cameras": 3})";
  EXPECT_EQ(Run({"solve", Path("bad.json"), "-o", Path("bad_result.json")}), 2);
  EXPECT_NE(output_.find("bad.json"), std::string::npos) << output_;
  EXPECT_FALSE(fs::exists(Path("bad_result.json")));
}

// The plain alternation from a cold start with interior parameters
// adjusted diverges (NOTES.md, issue 2): said, with what to try, exit 1,
// no result; the default method solves the same network.
TEST_F(SolveCli, DivergedSolveIsSaidWithWhatToTryAndNothingIsWritten) {
  const std::string net = Path("selfcal.json"), result = Path("result.json");
  Simulate(net, {"--datum", "weighted-control", "--start", "cold", "--adjust-intrinsics", "fx",
                 "fy", "cx", "cy", "k1", "k2"});
  EXPECT_EQ(Run({"solve", net, "--method", "separate", "-o", result}), 1) << output_;
  EXPECT_NE(output_.find("failed numerically"), std::string::npos) << output_;
  EXPECT_NE(output_.find("--method accelerated"), std::string::npos) << output_;
  EXPECT_FALSE(fs::exists(result));
  EXPECT_EQ(Run({"solve", net, "-o", result}), 0) << output_;
  EXPECT_TRUE(fs::exists(result));
}

}  // namespace
