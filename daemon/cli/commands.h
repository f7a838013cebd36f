// Registry of the sepadj CLI's subcommands. A cmd_*.cc file defines one
// static SEPADJ_REGISTER_COMMAND(AddFoo) where AddFoo(CLI::App&) adds its
// subcommand and callback; the callback reports its exit code with
// SetExitCode (CLI11 callbacks return void).
#pragma once

#include <CLI/CLI.hpp>
#include <functional>
#include <vector>

namespace sepadj::cli {

struct Command {
  std::function<void(CLI::App&)> add;
};

std::vector<Command>& Commands();
int ExitCode();
void SetExitCode(int code);

struct Registrar {
  explicit Registrar(std::function<void(CLI::App&)> add) { Commands().push_back({std::move(add)}); }
};

}  // namespace sepadj::cli

#define SEPADJ_REGISTER_COMMAND(fn) \
  static const ::sepadj::cli::Registrar sepadj_registrar_##fn { fn }
