#include "drivers/player/recorder.h"

#include <sys/stat.h>

#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <thread>

namespace sepadj::drivers {

struct Recorder::Camera {
  std::string id;
  std::string folder;
  std::FILE* index = nullptr;
  std::unique_ptr<PgmWriter> writer;
  std::vector<char> path;  // folder + "/" + file name, reused per frame
  std::atomic<uint64_t> frames{0};
  ~Camera() {
    if (index != nullptr) std::fclose(index);
  }
};

namespace {
std::string UtcNow() {
  const std::time_t t = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char text[32];
  std::strftime(text, sizeof text, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return text;
}
}  // namespace

Recorder::Recorder(std::string directory, Options options) : directory_(std::move(directory)) {
  manifest_.calibration = std::move(options.calibration);
  manifest_.ground_truth = std::move(options.ground_truth);
  manifest_.created_utc = UtcNow();
}

Recorder::~Recorder() = default;

Result<std::unique_ptr<Recorder>> Recorder::Create(std::string directory, Options options) {
  std::error_code ec;
  if (std::filesystem::exists(directory, ec) && !std::filesystem::is_empty(directory, ec)) {
    return Error{directory + ": exists and is not empty; choose a new folder for the recording"};
  }
  std::filesystem::create_directories(directory, ec);
  if (ec) return Error{directory + ": cannot create (" + ec.message() + ")"};
  return std::unique_ptr<Recorder>(new Recorder(std::move(directory), std::move(options)));
}

Result<int> Recorder::AddCamera(std::string id, const std::string& source_spec,
                                const StreamDescription& d) {
  std::lock_guard lock(manifest_mutex_);
  for (const auto& c : cameras_) {
    if (c->id == id) return Error{"recording " + directory_ + ": camera id \"" + id + "\" twice"};
  }
  RecordedCamera rc;
  rc.id = id;
  rc.source = source_spec;
  rc.width = d.width;
  rc.height = d.height;
  rc.pixel_format = d.pixel_format;
  rc.significant_bits = d.significant_bits;
  rc.nominal_rate_hz = d.frame_rate_hz;
  auto cam = std::make_unique<Camera>();
  cam->id = id;
  cam->folder = directory_ + "/" + id;
  if (::mkdir(cam->folder.c_str(), 0755) != 0) {
    return Error{cam->folder + ": cannot create (" + std::strerror(errno) + ")"};
  }
  const std::string index_path = cam->folder + "/index.csv";
  cam->index = std::fopen(index_path.c_str(), "we");
  if (cam->index == nullptr) {
    return Error{index_path + ": cannot create (" + std::strerror(errno) + ")"};
  }
  std::fputs("frame,sequence,timestamp_ns,flags,crc32,file\n", cam->index);
  std::fflush(cam->index);
  cam->writer =
      std::make_unique<PgmWriter>(id, d.width, d.height, d.pixel_format, d.significant_bits);
  cam->path.resize(cam->folder.size() + 64);
  manifest_.cameras.push_back(rc);
  if (Status s = WriteManifest(directory_, manifest_); !s.ok()) return Error{s.message()};
  cameras_.push_back(std::move(cam));
  return static_cast<int>(cameras_.size()) - 1;
}

Status Recorder::Write(int camera, const Frame& frame) {
  Camera& c = *cameras_.at(static_cast<std::size_t>(camera));
  const uint64_t n = c.frames.load(std::memory_order_relaxed);
  char name[32];
  std::snprintf(name, sizeof name, "frame_%08llu.pgm", static_cast<unsigned long long>(n));
  std::snprintf(c.path.data(), c.path.size(), "%s/%s", c.folder.c_str(), name);
  Result<uint32_t> crc = c.writer->Write(c.path.data(), frame);
  if (!crc.ok()) return Status(crc.error());
  std::fprintf(c.index, "%llu,%llu,%lld,%u,%u,%s\n", static_cast<unsigned long long>(n),
               static_cast<unsigned long long>(frame.sequence),
               static_cast<long long>(frame.timestamp_ns), frame.flags, *crc, name);
  if (std::fflush(c.index) != 0) {
    return Error{c.folder + "/index.csv: cannot write (" + std::strerror(errno) + ")"};
  }
  c.frames.store(n + 1, std::memory_order_relaxed);
  bytes_written_.fetch_add(frame.size_bytes(), std::memory_order_relaxed);
  return Status::Ok();
}

uint64_t Recorder::frames_written(int camera) const {
  return cameras_.at(static_cast<std::size_t>(camera))->frames.load(std::memory_order_relaxed);
}

Status Recorder::Finish(const std::vector<SourceStats>& stats) {
  std::lock_guard lock(manifest_mutex_);
  for (std::size_t i = 0; i < stats.size() && i < manifest_.cameras.size(); ++i) {
    manifest_.cameras[i].stats = stats[i];
  }
  manifest_.finished = true;
  return WriteManifest(directory_, manifest_);
}

Status RecordSources(const std::vector<FrameSource*>& sources, Recorder& recorder,
                     const RecordOptions& options) {
  std::mutex report_mutex;
  RecordProgress progress;
  progress.frames.assign(sources.size(), 0);
  std::vector<std::string> errors(sources.size());
  std::atomic<bool> failed{false};
  auto report = [&](const std::string& event) {
    std::lock_guard lock(report_mutex);
    if (options.on_event) options.on_event(event);
  };
  auto stopped = [&] { return failed.load() || (options.stop != nullptr && options.stop->load()); };
  auto run = [&](std::size_t i) {
    FrameSource& source = *sources[i];
    const auto give_up = std::chrono::duration<double>(options.give_up_after_s);
    auto last_frame = HostClock::now();
    bool lost = false;
    while (recorder.frames_written(static_cast<int>(i)) < options.frames_per_camera && !stopped()) {
      FrameResult r = source.Next(DeadlineIn(std::chrono::milliseconds(200)));
      if (r.ok()) {
        if (lost) {
          report(source.spec() + ": frames again after the loss, recording goes on");
          lost = false;
        }
        if (Status s = recorder.Write(static_cast<int>(i), r.frame()); !s.ok()) {
          errors[i] = s.message();
          failed = true;
          return;
        }
        last_frame = HostClock::now();
        std::lock_guard lock(report_mutex);
        progress.frames[i] = recorder.frames_written(static_cast<int>(i));
        continue;
      }
      if (r.kind() == SourceErrorKind::kDeviceLost) {
        if (!lost) report(source.spec() + ": " + r.message());
        lost = true;
      } else if (r.kind() == SourceErrorKind::kCorruptFrame) {
        report(source.spec() + ": " + r.message() + " (skipped)");
      } else if (r.kind() != SourceErrorKind::kTimeout) {
        errors[i] = source.spec() + ": " + r.message();
        failed = true;
        return;
      }
      if (HostClock::now() - last_frame > give_up) {
        errors[i] = source.spec() + ": no frame for " + std::to_string(options.give_up_after_s) +
                    " s; recording abandoned";
        failed = true;
        return;
      }
    }
  };
  std::vector<std::thread> threads;
  for (std::size_t i = 0; i < sources.size(); ++i) threads.emplace_back(run, i);
  bool done = false;
  while (!done) {
    done = true;
    for (std::size_t i = 0; i < sources.size(); ++i) {
      if (recorder.frames_written(static_cast<int>(i)) < options.frames_per_camera) done = false;
    }
    if (stopped()) done = true;
    {
      std::lock_guard lock(report_mutex);
      progress.bytes = recorder.bytes_written();
      if (options.on_progress) options.on_progress(progress);
    }
    if (!done) std::this_thread::sleep_for(std::chrono::milliseconds(200));
  }
  for (std::thread& t : threads) t.join();
  std::vector<SourceStats> stats;
  for (FrameSource* s : sources) stats.push_back(s->stats());
  Status finish = recorder.Finish(stats);
  std::string message;
  for (const std::string& e : errors) {
    if (!e.empty()) message += (message.empty() ? "" : "\n") + e;
  }
  if (!message.empty()) return Error{message};
  return finish;
}

}  // namespace sepadj::drivers
