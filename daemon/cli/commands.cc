#include "daemon/cli/commands.h"

namespace sepadj::cli {
namespace {
int g_exit_code = 0;
}

std::vector<Command>& Commands() {
  static std::vector<Command> commands;
  return commands;
}
int ExitCode() { return g_exit_code; }
void SetExitCode(int code) { g_exit_code = code; }

}  // namespace sepadj::cli
