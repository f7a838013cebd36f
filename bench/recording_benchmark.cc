// Recorder write rate and player read rate, each against the plain
// operation on the same bytes in the same run (DESIGN.md: a claim "as fast
// as X" measures X beside it):
//   PlainWrite    write(2) of the frame bytes appended to one file
//   RecorderWrite Recorder::Write: one PGM file per frame (open, writev,
//                 close), CRC-32, an index line, byte swap for Mono16
//   PlainRead     pread(2) of the same bytes from one file
//   PlayerRead    PlayerSource::Next, fast pace, CRC checked
// Files go to $SEPADJ_BENCH_DIR (default /tmp), so the figures are those
// of that file system and its page cache (no fsync: neither side syncs).
//
//   build/release/bench/recording_benchmark --benchmark_counters_tabular=true
#include <benchmark/benchmark.h>
#include <fcntl.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "drivers/frame_pool.h"
#include "drivers/player/player_source.h"
#include "drivers/player/recorder.h"

namespace sepadj::drivers {
namespace {

namespace fs = std::filesystem;

constexpr int kFrames = 200;  // per iteration batch

fs::path BenchDir(const std::string& name) {
  const char* base = std::getenv("SEPADJ_BENCH_DIR");
  fs::path dir = fs::path(base != nullptr ? base : "/tmp") /
                 ("sepadj_bench_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  return dir;
}

Frame MakeFrame(FramePool& pool, int width, int height, PixelFormat format) {
  Frame f = pool.Acquire();
  f.width = width;
  f.height = height;
  f.pixel_format = format;
  f.significant_bits = format == PixelFormat::kMono8 ? 8 : 12;
  f.stride_bytes = width * BytesPerPixel(format);
  for (std::size_t i = 0; i < f.size_bytes(); ++i) f.mutable_data()[i] = std::byte(i * 7 % 251);
  return f;
}

void PlainWrite(benchmark::State& state) {
  const int w = static_cast<int>(state.range(0)), h = w;
  const auto format = state.range(1) == 8 ? PixelFormat::kMono8 : PixelFormat::kMono16;
  auto pool = FramePool::Create(1, static_cast<std::size_t>(w) * h * 2);
  Frame f = MakeFrame(**pool, w, h, format);
  const fs::path dir = BenchDir("plain_write");
  fs::create_directories(dir);
  const std::string path = (dir / "all.raw").string();
  for (auto _ : state) {
    const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    for (int i = 0; i < kFrames; ++i) {
      if (::write(fd, f.row(0), f.size_bytes()) != static_cast<ssize_t>(f.size_bytes())) {
        state.SkipWithError("write failed");
      }
    }
    ::close(fd);
  }
  state.SetBytesProcessed(state.iterations() * kFrames * static_cast<int64_t>(f.size_bytes()));
  state.counters["frames/s"] = benchmark::Counter(static_cast<double>(state.iterations() * kFrames),
                                                  benchmark::Counter::kIsRate);
  fs::remove_all(dir);
}

void RecorderWrite(benchmark::State& state) {
  const int w = static_cast<int>(state.range(0)), h = w;
  const auto format = state.range(1) == 8 ? PixelFormat::kMono8 : PixelFormat::kMono16;
  auto pool = FramePool::Create(1, static_cast<std::size_t>(w) * h * 2);
  Frame f = MakeFrame(**pool, w, h, format);
  const fs::path dir = BenchDir("recorder_write");
  int batch = 0;
  for (auto _ : state) {
    state.PauseTiming();
    const fs::path rec = dir / std::to_string(batch++);
    auto recorder = Recorder::Create(rec.string(), {});
    StreamDescription d{"cam", w, h, format, f.significant_bits, 0};
    (void)(*recorder)->AddCamera("cam", "bench", d);
    state.ResumeTiming();
    for (int i = 0; i < kFrames; ++i) {
      f.sequence = static_cast<uint64_t>(i);
      if (!(*recorder)->Write(0, f).ok()) state.SkipWithError("recorder write failed");
    }
    state.PauseTiming();
    fs::remove_all(rec);
    state.ResumeTiming();
  }
  state.SetBytesProcessed(state.iterations() * kFrames * static_cast<int64_t>(f.size_bytes()));
  state.counters["frames/s"] = benchmark::Counter(static_cast<double>(state.iterations() * kFrames),
                                                  benchmark::Counter::kIsRate);
  fs::remove_all(dir);
}

void PlainRead(benchmark::State& state) {
  const int w = static_cast<int>(state.range(0)), h = w;
  const std::size_t bytes = static_cast<std::size_t>(w) * h * (state.range(1) == 8 ? 1 : 2);
  std::vector<std::byte> buffer(bytes);
  const fs::path dir = BenchDir("plain_read");
  fs::create_directories(dir);
  const std::string path = (dir / "all.raw").string();
  {
    const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    for (int i = 0; i < kFrames; ++i) (void)!::write(fd, buffer.data(), bytes);
    ::close(fd);
  }
  for (auto _ : state) {
    const int fd = ::open(path.c_str(), O_RDONLY);
    for (int i = 0; i < kFrames; ++i) {
      if (::pread(fd, buffer.data(), bytes, static_cast<off_t>(i * bytes)) !=
          static_cast<ssize_t>(bytes)) {
        state.SkipWithError("read failed");
      }
    }
    ::close(fd);
    benchmark::DoNotOptimize(buffer.data());
  }
  state.SetBytesProcessed(state.iterations() * kFrames * static_cast<int64_t>(bytes));
  fs::remove_all(dir);
}

void PlayerRead(benchmark::State& state) {
  const int w = static_cast<int>(state.range(0)), h = w;
  const auto format = state.range(1) == 8 ? PixelFormat::kMono8 : PixelFormat::kMono16;
  auto pool = FramePool::Create(1, static_cast<std::size_t>(w) * h * 2);
  Frame f = MakeFrame(**pool, w, h, format);
  const fs::path dir = BenchDir("player_read");
  {
    auto recorder = Recorder::Create(dir.string(), {});
    StreamDescription d{"cam", w, h, format, f.significant_bits, 0};
    (void)(*recorder)->AddCamera("cam", "bench", d);
    for (int i = 0; i < kFrames; ++i) {
      f.sequence = static_cast<uint64_t>(i);
      f.timestamp_ns = i * 1000;
      (void)(*recorder)->Write(0, f);
    }
    (void)(*recorder)->Finish({});
  }
  PlayerOptions o;
  o.directory = dir.string();
  o.loop = true;
  PlayerSource player(o);
  if (!player.Open().ok() || !player.Start().ok()) state.SkipWithError("player");
  for (auto _ : state) {
    for (int i = 0; i < kFrames; ++i) {
      FrameResult r = player.Next(HostClock::now() + std::chrono::seconds(10));
      if (!r.ok()) state.SkipWithError(r.message().c_str());
    }
  }
  state.SetBytesProcessed(state.iterations() * kFrames * static_cast<int64_t>(f.size_bytes()));
  player.Close();
  fs::remove_all(dir);
}

// 1024 x 1024 (1 MPix), Mono8 and Mono16.
BENCHMARK(PlainWrite)
    ->Args({1024, 8})
    ->Args({1024, 16})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(RecorderWrite)
    ->Args({1024, 8})
    ->Args({1024, 16})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(PlainRead)
    ->Args({1024, 8})
    ->Args({1024, 16})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(PlayerRead)
    ->Args({1024, 8})
    ->Args({1024, 16})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

}  // namespace
}  // namespace sepadj::drivers

BENCHMARK_MAIN();
