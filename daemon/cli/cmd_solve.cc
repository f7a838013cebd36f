// sepadj solve NET.json [--method separate|accelerated|bundle]
//   [--max-iterations N] [--time-budget-us T] [--tolerance X] [-o RESULT.json]
//
// Reads and validates a network, adjusts it and writes the result file. On
// a terminal (or with --table) it prints the columns of Wang & Clarke's
// Table 4-1 (iteration, largest correction, phi) and a summary. Without -o
// the result JSON goes to stdout when stdout is not a terminal.
//
// Exit codes: 0 converged; 3 solved but not converged (budget reached);
// 2 invalid input (the message names the file and the place); 1 other
// errors (e.g. the result cannot be written).
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <map>
#include <string>

#include "core/adjust/adjustment.h"
#include "core/network/network_io.h"
#include "daemon/cli/commands.h"

namespace sepadj::cli {
namespace {

struct SolveArgs {
  std::string network_path;
  std::string output_path;
  Method method = Method::kAccelerated;
  int max_iterations = AdjustmentOptions{}.max_iterations;
  double time_budget_us = 0;
  double tolerance = AdjustmentOptions{}.phi_tolerance;
  double outlier_threshold = AdjustmentOptions{}.outlier_threshold;
  bool drop_outliers = false;
  bool full_covariance = false;
  bool table = false;
  bool quiet = false;
};

void PrintTable(const Network& network, const Solution& solution, const std::string& path,
                std::FILE* out) {
  const Summary& s = solution.summary;
  std::fprintf(out, "%s: %zu cameras, %zu points, %zu observations, method %s\n\n", path.c_str(),
               network.cameras.size(), network.points.size(), network.observations.size(),
               std::string(MethodName(s.method)).c_str());
  std::fprintf(out, "%9s  %18s  %18s\n", "iteration", "largest correction", "phi");
  for (const IterationRecord& h : s.history) {
    std::fprintf(out, "%9d  %18.6g  %18.10g\n", h.iteration, h.max_correction, h.phi);
  }
  std::fprintf(out,
               "\n%s after %d iterations (%s)\n"
               "phi %.10g  redundancy %d  sigma0 %.6f  time %.1f us\n",
               s.converged ? "converged" : "NOT converged", s.iterations,
               std::string(TerminationName(s.termination)).c_str(), s.phi, s.redundancy, s.sigma0,
               s.time_us);
  if (s.outliers > 0) std::fprintf(out, "%d observations flagged as outliers\n", s.outliers);
  if (s.points_flagged > 0 || s.cameras_flagged > 0) {
    std::fprintf(out, "%d points and %d cameras flagged (singular or ill-conditioned)\n",
                 s.points_flagged, s.cameras_flagged);
  }
}

int RunSolve(const SolveArgs& args) {
  Result<Network> network = ReadNetworkFile(args.network_path);
  if (!network.ok()) {
    std::cerr << network.error().message << "\n";
    return 2;
  }
  AdjustmentOptions options;
  options.method = args.method;
  options.max_iterations = args.max_iterations;
  options.time_budget_us = args.time_budget_us;
  options.phi_tolerance = args.tolerance;
  options.outlier_threshold = args.outlier_threshold;
  options.drop_outliers = args.drop_outliers;
  options.full_covariance = args.full_covariance;
  if (Status s = options.Validate(); !s.ok()) {
    std::cerr << "sepadj solve: " << s.message() << "\n";
    return 2;
  }
  Result<Solution> solution = Adjust(&*network, options);
  if (!solution.ok()) {
    std::cerr << args.network_path << ": " << solution.error().message << "\n";
    return 2;
  }
  const bool tty = isatty(STDOUT_FILENO) != 0;
  const bool json_to_stdout = args.output_path.empty() && !tty;
  if ((tty || args.table) && !args.quiet) {
    PrintTable(*network, *solution, args.network_path, json_to_stdout ? stderr : stdout);
  }
  const Summary& summary = solution->summary;
  const bool failed = summary.termination == Termination::kNumericalFailure;
  if (failed) {
    // Said whatever the writer makes of it (it refuses non-finite numbers).
    std::cerr << args.network_path << ": the " << MethodName(summary.method)
              << " solve failed numerically after " << summary.iterations << " iteration(s) (phi "
              << summary.phi << " from " << summary.initial_phi
              << "): it diverged from this start or met a singular system";
    if (summary.method == Method::kSeparate) {
      std::cerr << "; the plain alternation (the paper's method) can diverge from a far start, "
                   "above all with interior parameters adjusted: try --method accelerated "
                   "(the default) or --method bundle";
    } else {
      std::cerr << "; try --method bundle, or better starting values";
    }
    std::cerr << "\n";
  }
  if (!args.output_path.empty()) {
    if (Status s = WriteResultFile(args.output_path, *network, *solution); !s.ok()) {
      std::cerr << s.message() << "\n";
      return 1;
    }
  } else if (json_to_stdout) {
    // Through WriteResultFile, which refuses a result with non-finite values.
    char tmp[] = "/tmp/sepadj-result-XXXXXX";
    const int fd = mkstemp(tmp);
    if (fd < 0) {
      std::cerr << "sepadj solve: cannot create a temporary file in /tmp\n";
      return 1;
    }
    close(fd);
    const Status s = WriteResultFile(tmp, *network, *solution);
    if (s.ok()) {
      std::ifstream in(tmp);
      std::cout << in.rdbuf();
    }
    std::remove(tmp);
    if (!s.ok()) {
      std::cerr << s.message() << "\n";
      return 1;
    }
  }
  if (failed) return 1;
  return summary.converged ? 0 : 3;
}

void AddSolve(CLI::App& app) {
  auto args = std::make_shared<SolveArgs>();
  CLI::App* cmd = app.add_subcommand("solve", "Adjust a network file and write the result");
  cmd->add_option("network", args->network_path, "network file (sepadj.network/1)")
      ->required()
      ->check(CLI::ExistingFile);
  cmd->add_option("-o,--output", args->output_path, "result file (sepadj.result/1)");
  const std::map<std::string, Method> methods = {{"separate", Method::kSeparate},
                                                 {"accelerated", Method::kAccelerated},
                                                 {"bundle", Method::kBundle}};
  cmd->add_option("--method", args->method, "separate | accelerated (default) | bundle")
      ->transform(CLI::CheckedTransformer(methods, CLI::ignore_case));
  cmd->add_option("--max-iterations", args->max_iterations, "iteration budget")
      ->check(CLI::PositiveNumber);
  cmd->add_option("--time-budget-us", args->time_budget_us, "time budget in microseconds (0: none)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--tolerance", args->tolerance,
                  "converged when phi decreases by less than this fraction in one iteration");
  cmd->add_option("--outlier-threshold", args->outlier_threshold,
                  "flag observations whose normalised residual exceeds this");
  cmd->add_flag("--drop-outliers", args->drop_outliers, "drop flagged observations and re-solve");
  cmd->add_flag("--full-covariance", args->full_covariance,
                "separate/accelerated: full-network covariance instead of the block approximation");
  cmd->add_flag("--table", args->table, "print the iteration table even when not on a terminal");
  cmd->add_flag("-q,--quiet", args->quiet, "no table");
  cmd->callback([args] { SetExitCode(RunSolve(*args)); });
}

}  // namespace

SEPADJ_REGISTER_COMMAND(AddSolve);

}  // namespace sepadj::cli
