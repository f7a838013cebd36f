// sepadj: the command-line tool (solve, simulate, render, detect, record,
// info, replay, listen). Each subcommand lives in its own cmd_*.cc and
// registers itself here.
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>

#include "daemon/cli/commands.h"

int main(int argc, char** argv) {
  // Logs go to stderr: stdout carries the commands' output (tables, JSON).
  spdlog::set_default_logger(spdlog::stderr_color_mt("sepadj"));
  CLI::App app{"sepadj: separate adjustment for real-time 3D measurement"};
  app.require_subcommand(1);
  for (const auto& command : sepadj::cli::Commands()) command.add(app);
  CLI11_PARSE(app, argc, argv);
  return sepadj::cli::ExitCode();
}
