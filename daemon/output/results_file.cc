#include "daemon/output/results_file.h"

#include <cerrno>
#include <chrono>
#include <cstring>

#include "daemon/output/frame_json.h"

namespace sepadj::output {

Result<std::unique_ptr<ResultsFile>> ResultsFile::Create(const std::string& path,
                                                         const std::string& system_id) {
  std::unique_ptr<ResultsFile> f(new ResultsFile());
  f->file_ = std::fopen(path.c_str(), "w");
  if (!f->file_) return Error{path + ": cannot be created: " + std::strerror(errno)};
  f->path_ = path;
  f->system_id_ = system_id;
  return f;
}

ResultsFile::~ResultsFile() {
  if (file_) std::fclose(file_);
}

bool ResultsFile::WriteFrame(const FrameOutput& frame) {
  FrameOutput copy_time = frame;  // publication time: when it was written here
  copy_time.publication_time_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(
                                      std::chrono::system_clock::now().time_since_epoch())
                                      .count();
  const std::string line = FrameToJson(system_id_, copy_time).dump() + "\n";
  const bool ok = std::fwrite(line.data(), 1, line.size(), file_) == line.size();
  return std::fflush(file_) == 0 && ok;
}

}  // namespace sepadj::output
