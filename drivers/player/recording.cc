#include "drivers/player/recording.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <sys/uio.h>
#include <unistd.h>
#include <zlib.h>

#include <cerrno>
#include <charconv>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <sstream>

namespace sepadj::drivers {
namespace {

std::string Errno() { return std::strerror(errno); }

nlohmann::json StatsToJson(const SourceStats& s) {
  return {{"frames_delivered", s.frames_delivered}, {"frames_incomplete", s.frames_incomplete},
          {"frames_lost", s.frames_lost},           {"timeouts", s.timeouts},
          {"device_losses", s.device_losses},       {"reconnections", s.reconnections}};
}

SourceStats StatsFromJson(const nlohmann::json& j) {
  SourceStats s;
  s.frames_delivered = j.value("frames_delivered", uint64_t{0});
  s.frames_incomplete = j.value("frames_incomplete", uint64_t{0});
  s.frames_lost = j.value("frames_lost", uint64_t{0});
  s.timeouts = j.value("timeouts", uint64_t{0});
  s.device_losses = j.value("device_losses", uint64_t{0});
  s.reconnections = j.value("reconnections", uint64_t{0});
  return s;
}

bool ValidCameraId(const std::string& id) {
  if (id.empty() || id == "." || id == "..") return false;
  for (char c : id) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
                    c == '_' || c == '-' || c == '.';
    if (!ok) return false;
  }
  return true;
}

// Writes all of [data, data + n) or fails.
bool WriteAll(int fd, const void* data, std::size_t n) {
  const char* p = static_cast<const char*>(data);
  while (n > 0) {
    const ssize_t w = ::write(fd, p, n);
    if (w < 0 && errno == EINTR) continue;
    if (w <= 0) return false;
    p += w;
    n -= static_cast<std::size_t>(w);
  }
  return true;
}

}  // namespace

std::string FrameFileName(uint64_t frame) {
  char name[32];
  std::snprintf(name, sizeof name, "frame_%08llu.pgm", static_cast<unsigned long long>(frame));
  return name;
}

Result<Manifest> ReadManifest(const std::string& directory) {
  const std::string path = directory + "/manifest.json";
  std::ifstream in(path);
  if (!in) return Error{path + ": cannot open (" + Errno() + "); is this a sepadj recording?"};
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(in);
  } catch (const nlohmann::json::exception& e) {
    return Error{path + ": not valid JSON: " + e.what()};
  }
  if (!j.is_object() || j.value("format", "") != kRecordingFormat) {
    return Error{path + ": \"format\" must be \"" + kRecordingFormat + "\""};
  }
  Manifest m;
  try {
    m.created_utc = j.value("created_utc", "");
    m.finished = j.value("finished", false);
    m.calibration = j.value("calibration", nlohmann::json());
    m.ground_truth = j.value("ground_truth", nlohmann::json());
    const nlohmann::json& cams = j.at("cameras");
    if (!cams.is_array() || cams.empty()) {
      return Error{path + ": \"cameras\" must be a non-empty array"};
    }
    for (std::size_t i = 0; i < cams.size(); ++i) {
      const nlohmann::json& c = cams[i];
      const std::string where = path + ": cameras[" + std::to_string(i) + "]";
      RecordedCamera cam;
      cam.id = c.at("id").get<std::string>();
      if (!ValidCameraId(cam.id)) {
        return Error{where + ".id \"" + cam.id + "\": use letters, digits, '_', '-', '.'"};
      }
      cam.source = c.value("source", "");
      cam.width = c.at("width").get<int>();
      cam.height = c.at("height").get<int>();
      if (cam.width <= 0 || cam.height <= 0 || cam.width > 65535 || cam.height > 65535) {
        return Error{where + ": width and height must be 1..65535"};
      }
      const std::string format = c.at("pixel_format").get<std::string>();
      auto pf = PixelFormatFromName(format);
      if (!pf) return Error{where + ".pixel_format \"" + format + "\": expected Mono8 or Mono16"};
      cam.pixel_format = *pf;
      cam.significant_bits = c.value("significant_bits", *pf == PixelFormat::kMono8 ? 8 : 16);
      if (cam.significant_bits < 1 || cam.significant_bits > 8 * BytesPerPixel(*pf)) {
        return Error{where + ".significant_bits out of range for " + format};
      }
      cam.nominal_rate_hz = c.value("nominal_rate_hz", 0.0);
      if (c.contains("stats")) cam.stats = StatsFromJson(c["stats"]);
      for (const RecordedCamera& other : m.cameras) {
        if (other.id == cam.id) return Error{where + ".id \"" + cam.id + "\" appears twice"};
      }
      m.cameras.push_back(std::move(cam));
    }
  } catch (const nlohmann::json::exception& e) {
    return Error{path + ": " + e.what()};
  }
  return m;
}

Status WriteManifest(const std::string& directory, const Manifest& m) {
  nlohmann::json cams = nlohmann::json::array();
  for (const RecordedCamera& c : m.cameras) {
    cams.push_back({{"id", c.id},
                    {"source", c.source},
                    {"width", c.width},
                    {"height", c.height},
                    {"pixel_format", std::string(PixelFormatName(c.pixel_format))},
                    {"significant_bits", c.significant_bits},
                    {"nominal_rate_hz", c.nominal_rate_hz},
                    {"directory", c.id},
                    {"index", c.id + "/index.csv"},
                    {"stats", StatsToJson(c.stats)}});
  }
  nlohmann::json j = {{"format", kRecordingFormat},   {"created_utc", m.created_utc},
                      {"finished", m.finished},       {"cameras", cams},
                      {"calibration", m.calibration}, {"ground_truth", m.ground_truth}};
  const std::string path = directory + "/manifest.json";
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::trunc);
    out << j.dump(2) << "\n";
    if (!out) return Error{tmp + ": cannot write (" + Errno() + ")"};
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    return Error{path + ": cannot replace (" + Errno() + ")"};
  }
  return Status::Ok();
}

Result<CameraIndex> ReadCameraIndex(const std::string& directory, const RecordedCamera& camera) {
  const std::string path = directory + "/" + camera.id + "/index.csv";
  std::ifstream in(path);
  if (!in) return Error{path + ": cannot open (" + Errno() + ")"};
  CameraIndex index;
  std::string line;
  int line_number = 0;
  bool header_seen = false;
  while (std::getline(in, line)) {
    ++line_number;
    if (!header_seen) {
      header_seen = true;
      if (line.rfind("frame,", 0) == 0) continue;
    }
    if (line.empty()) continue;
    const bool cut_off = in.eof();  // the last line had no newline: cut off mid-write
    IndexEntry e;
    const char* p = line.data();
    const char* end = line.data() + line.size();
    auto field = [&](auto& value) {
      auto [q, ec] = std::from_chars(p, end, value);
      if (ec != std::errc() || q == end || *q != ',') return false;
      p = q + 1;
      return true;
    };
    int64_t ts = 0;
    const bool ok = field(e.frame) && field(e.sequence) && field(ts) && field(e.flags) &&
                    field(e.crc32) && p < end;
    if (!ok || cut_off) {
      index.warnings.push_back(path + ":" + std::to_string(line_number) +
                               (cut_off ? ": line cut off (recording ended mid-write), skipped"
                                        : ": malformed line, skipped: \"" + line + "\""));
      continue;
    }
    e.timestamp_ns = ts;
    e.file.assign(p, end);
    if (e.file.find('/') != std::string::npos || e.file.empty()) {
      index.warnings.push_back(path + ":" + std::to_string(line_number) + ": bad file name \"" +
                               e.file + "\", skipped");
      continue;
    }
    index.entries.push_back(std::move(e));
  }
  return index;
}

PgmWriter::PgmWriter(std::string camera_id, int width, int height, PixelFormat format,
                     int significant_bits)
    : camera_id_(std::move(camera_id)),
      width_(width),
      height_(height),
      format_(format),
      max_value_((1 << significant_bits) - 1) {
  scratch_.resize(static_cast<std::size_t>(width) * static_cast<std::size_t>(height) *
                  static_cast<std::size_t>(BytesPerPixel(format)));
}

Result<uint32_t> PgmWriter::Write(const char* path, const Frame& frame) {
  if (frame.width != width_ || frame.height != height_ || frame.pixel_format != format_) {
    return Error{std::string(path) + ": frame " + std::to_string(frame.width) + "x" +
                 std::to_string(frame.height) + " " +
                 std::string(PixelFormatName(frame.pixel_format)) +
                 " does not match the recording's camera geometry"};
  }
  const std::size_t row_bytes =
      static_cast<std::size_t>(width_) * static_cast<std::size_t>(BytesPerPixel(format_));
  // PGM wants packed rows, 16-bit samples most significant byte first.
  const std::byte* pixels = frame.row(0);
  if (format_ == PixelFormat::kMono16 ||
      static_cast<std::size_t>(frame.stride_bytes) != row_bytes) {
    for (int y = 0; y < height_; ++y) {
      std::byte* dst = scratch_.data() + static_cast<std::size_t>(y) * row_bytes;
      if (format_ == PixelFormat::kMono16) {
        const auto* src = reinterpret_cast<const uint16_t*>(frame.row(y));
        auto* d = reinterpret_cast<uint16_t*>(dst);
        for (int x = 0; x < width_; ++x) d[x] = __builtin_bswap16(src[x]);
      } else {
        std::memcpy(dst, frame.row(y), row_bytes);
      }
    }
    pixels = scratch_.data();
  }
  const std::size_t n = row_bytes * static_cast<std::size_t>(height_);
  char header[160];
  const int header_len = std::snprintf(
      header, sizeof header, "P5\n# sepadj camera=%s sequence=%llu timestamp_ns=%lld\n%d %d\n%d\n",
      camera_id_.c_str(), static_cast<unsigned long long>(frame.sequence),
      static_cast<long long>(frame.timestamp_ns), width_, height_, max_value_);
  const uint32_t crc = static_cast<uint32_t>(
      crc32_z(0, reinterpret_cast<const Bytef*>(pixels), static_cast<z_size_t>(n)));
  const int fd = ::open(path, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) return Error{std::string(path) + ": cannot create (" + Errno() + ")"};
  iovec parts[2] = {{header, static_cast<std::size_t>(header_len)},
                    {const_cast<std::byte*>(pixels), n}};
  ssize_t written = ::writev(fd, parts, 2);
  bool ok = written == static_cast<ssize_t>(header_len + n);
  if (!ok && written >= 0) {  // a short write: finish it piecewise
    std::size_t done = static_cast<std::size_t>(written);
    ok = done < static_cast<std::size_t>(header_len)
             ? WriteAll(fd, header + done, header_len - done) && WriteAll(fd, pixels, n)
             : WriteAll(fd, pixels + (done - header_len), n - (done - header_len));
  }
  const std::string error = ok ? std::string() : Errno();
  if (::close(fd) != 0 && ok) return Error{std::string(path) + ": close failed (" + Errno() + ")"};
  if (!ok) return Error{std::string(path) + ": write failed (" + error + ")"};
  return crc;
}

Status ReadPgmInto(const char* path, const PgmExpectation& expected, std::span<std::byte> pixels) {
  const int fd = ::open(path, O_RDONLY | O_CLOEXEC);
  if (fd < 0) return Error{std::string(path) + ": cannot open (" + Errno() + ")"};
  struct Closer {
    int fd;
    ~Closer() { ::close(fd); }
  } closer{fd};
  char header[512];
  ssize_t got = ::pread(fd, header, sizeof header, 0);
  if (got < 0) return Error{std::string(path) + ": cannot read (" + Errno() + ")"};
  // Parse "P5", then width, height, maxval as whitespace-separated tokens,
  // '#' comments to end of line; exactly one whitespace byte before the data.
  std::size_t pos = 0;
  const std::size_t n = static_cast<std::size_t>(got);
  auto skip = [&] {
    while (pos < n) {
      if (header[pos] == '#') {
        while (pos < n && header[pos] != '\n') ++pos;
      } else if (header[pos] == ' ' || header[pos] == '\n' || header[pos] == '\r' ||
                 header[pos] == '\t') {
        ++pos;
      } else {
        break;
      }
    }
  };
  auto number = [&](long& value) {
    skip();
    auto [q, ec] = std::from_chars(header + pos, header + n, value);
    if (ec != std::errc()) return false;
    pos = static_cast<std::size_t>(q - header);
    return true;
  };
  long width = 0, height = 0, max_value = 0;
  if (n < 2 || header[0] != 'P' || header[1] != '5') {
    return Error{std::string(path) + ": not a binary PGM (no \"P5\" at the start)"};
  }
  pos = 2;
  if (!number(width) || !number(height) || !number(max_value) || pos >= n) {
    return Error{std::string(path) + ": PGM header is damaged or cut off"};
  }
  ++pos;  // the single whitespace byte that ends the header
  const int bpp = BytesPerPixel(expected.pixel_format);
  const long expected_max = (1L << expected.significant_bits) - 1;
  if (width != expected.width || height != expected.height || max_value != expected_max) {
    return Error{std::string(path) + ": PGM is " + std::to_string(width) + "x" +
                 std::to_string(height) + " maxval " + std::to_string(max_value) +
                 ", the manifest says " + std::to_string(expected.width) + "x" +
                 std::to_string(expected.height) + " maxval " + std::to_string(expected_max)};
  }
  const std::size_t data_bytes =
      static_cast<std::size_t>(width) * static_cast<std::size_t>(height) * bpp;
  if (pixels.size() < data_bytes) return Error{std::string(path) + ": buffer too small"};
  std::size_t done = 0;
  while (done < data_bytes) {
    const ssize_t r =
        ::pread(fd, pixels.data() + done, data_bytes - done, static_cast<off_t>(pos + done));
    if (r < 0 && errno == EINTR) continue;
    if (r < 0) return Error{std::string(path) + ": cannot read (" + Errno() + ")"};
    if (r == 0) {
      return Error{std::string(path) + ": truncated: " + std::to_string(done) + " of " +
                   std::to_string(data_bytes) + " pixel bytes"};
    }
    done += static_cast<std::size_t>(r);
  }
  if (expected.crc32 != nullptr) {
    const uint32_t crc = static_cast<uint32_t>(
        crc32_z(0, reinterpret_cast<const Bytef*>(pixels.data()), data_bytes));
    if (crc != *expected.crc32) {
      return Error{std::string(path) + ": pixel data damaged (CRC-32 does not match the index)"};
    }
  }
  if (expected.pixel_format == PixelFormat::kMono16) {
    auto* p = reinterpret_cast<uint16_t*>(pixels.data());
    for (std::size_t i = 0; i < data_bytes / 2; ++i) p[i] = __builtin_bswap16(p[i]);
  }
  return Status::Ok();
}

}  // namespace sepadj::drivers
