// sepadj: the command-line tool (solve, simulate; later record, replay,
// listen). Each subcommand lives in its own cmd_*.cc and registers itself
// here.
#include <CLI/CLI.hpp>

#include "daemon/cli/commands.h"

int main(int argc, char** argv) {
  CLI::App app{"sepadj: separate adjustment for real-time 3D measurement"};
  app.require_subcommand(1);
  for (const auto& command : sepadj::cli::Commands()) command.add(app);
  CLI11_PARSE(app, argc, argv);
  return sepadj::cli::ExitCode();
}
