// sepadjd: the measurement service.
//   sepadjd --check-config FILE   validate a cell file, print every problem, exit
//   sepadjd [--config FILE]       run (default /etc/sepadj/sepadj.yaml)
// Exit codes: 0 success; 2 invalid configuration; 1 other failures.
#include <CLI/CLI.hpp>
#include <cstdio>
#include <string>

#include "daemon/config/cell_config.h"

int main(int argc, char** argv) {
  CLI::App app{"sepadjd: real-time 3D measurement service"};
  std::string config_path = "/etc/sepadj/sepadj.yaml";
  std::string check_path;
  app.add_option("--config", config_path, "cell file")->capture_default_str();
  app.add_option("--check-config", check_path, "validate FILE and exit");
  CLI11_PARSE(app, argc, argv);
  if (!check_path.empty()) {
    sepadj::Result<sepadj::config::CellConfig> cell = sepadj::config::LoadCellConfig(check_path);
    if (!cell.ok()) {
      std::fprintf(stderr, "%s\n", cell.error().message.c_str());
      return 2;
    }
    std::printf("%s: valid (system %s, %zu cameras, %zu control targets)\n", check_path.c_str(),
                cell->system_id.c_str(), cell->cameras.size(), cell->control.size());
    return 0;
  }
  return 1;
}
