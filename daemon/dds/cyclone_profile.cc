#include "daemon/dds/cyclone_profile.h"

#include <cstdlib>
#include <filesystem>
#include <fstream>

namespace sepadj::dds {

Status UseCycloneProfile(const std::string& path) {
  if (path.empty()) return Status::Ok();
  std::error_code ec;
  const std::filesystem::path absolute = std::filesystem::absolute(path, ec);
  if (ec || !std::ifstream(absolute).good()) {
    return Error{path + ": Cyclone DDS profile cannot be read"};
  }
  const std::string uri = "file://" + absolute.lexically_normal().string();
  if (::setenv("CYCLONEDDS_URI", uri.c_str(), 1) != 0) {
    return Error{"cannot set CYCLONEDDS_URI to " + uri};
  }
  return Status::Ok();
}

std::string LoopbackProfilePath(const std::string& source_dir) {
  return source_dir + "/config/cyclonedds-loopback.xml";
}

}  // namespace sepadj::dds
