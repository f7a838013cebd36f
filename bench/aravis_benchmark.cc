// The Aravis driver (drivers/aravis) at its highest rates, over loopback
// against arv-fake-gv-camera-0.8 (real GVCP/GVSP, opened by address
// 127.0.0.1, no discovery) and, as the reference in the same run, against
// Aravis's in-process fake camera (no network: what the driver itself
// costs).
//
// BM_AravisGv/W/H/RATE and BM_AravisInProcess/W/H/RATE: Mono8 W x H at
// RATE Hz requested, 1 ms exposure, frames taken for 2 s after 0.5 s of
// start-up, each released at once. Counters:
//   fps                   frames delivered per second
//   delivered_fraction    delivered / (fps requested x seconds)
//   incomplete, lost      the driver's counts (missing packets, id gaps)
//   cpu_us_per_frame      this process's CPU time (all threads: Aravis's
//                         stream thread and ours) per delivered frame
//   mbytes_per_s          pixel data delivered
// The GV camera runs in its own process (its CPU is not counted). The
// benchmark binds GVCP port 3956 on 127.0.0.1 (no other test or camera may
// use it at the same time).
//
//   build/release/bench/aravis_benchmark
#include <benchmark/benchmark.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include <chrono>
#include <string>
#include <thread>

#include "drivers/registry.h"

namespace sepadj::drivers {
namespace {

using std::chrono::milliseconds;
using std::chrono::seconds;

double ProcessCpuSeconds() {
  timespec t{};
  ::clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return static_cast<double>(t.tv_sec) + 1e-9 * static_cast<double>(t.tv_nsec);
}

class FakeGvCamera {
 public:
  FakeGvCamera() {
    pid_ = ::fork();
    if (pid_ == 0) {
      ::prctl(PR_SET_PDEATHSIG, SIGKILL);
      ::execlp("arv-fake-gv-camera-0.8", "arv-fake-gv-camera-0.8", "-i", "127.0.0.1",
               static_cast<char*>(nullptr));
      std::_Exit(127);
    }
  }
  ~FakeGvCamera() {
    if (pid_ <= 0) return;
    ::kill(pid_, SIGKILL);
    ::waitpid(pid_, nullptr, 0);
  }

 private:
  pid_t pid_ = -1;
};

void Run(benchmark::State& state, const std::string& spec) {
  const int width = static_cast<int>(state.range(0)), height = static_cast<int>(state.range(1));
  const double rate = static_cast<double>(state.range(2));
  std::unique_ptr<FrameSource> source;
  std::string last;
  const auto give_up = HostClock::now() + seconds(30);
  while (!source && HostClock::now() < give_up) {
    auto created = CreateSource(spec);
    if (!created.ok()) {
      state.SkipWithError(created.error().message.c_str());
      return;
    }
    if (Status s = (*created)->Open(); s.ok()) {
      source = std::move(*created);
    } else {
      last = s.message();
      std::this_thread::sleep_for(milliseconds(300));
    }
  }
  if (!source) {
    state.SkipWithError(("the camera did not answer: " + last).c_str());
    return;
  }
  CameraSettings s;
  s.pixel_format = CameraSettings::Format::kMono8;
  s.roi_width = width;
  s.roi_height = height;
  s.exposure_us = 1000;
  s.frame_rate_hz = rate;
  s.buffer_count = 32;
  if (auto r = source->Configure(s); !r.ok()) {
    state.SkipWithError(r.error().message.c_str());
    return;
  }
  if (Status st = source->Start(); !st.ok()) {
    state.SkipWithError(st.message().c_str());
    return;
  }
  // Start-up: the first frames, not measured.
  const auto settle = HostClock::now() + milliseconds(500);
  while (HostClock::now() < settle) source->Next(DeadlineIn(milliseconds(100)));
  const SourceStats before = source->stats();
  double seconds_run = 0, cpu = 0;
  uint64_t frames = 0, bytes = 0;
  for (auto _ : state) {
    const double cpu0 = ProcessCpuSeconds();
    const auto t0 = HostClock::now();
    const auto end = t0 + seconds(2);
    while (HostClock::now() < end) {
      FrameResult r = source->Next(DeadlineIn(milliseconds(100)));
      if (!r.ok()) continue;
      ++frames;
      bytes += r.frame().size_bytes();
    }
    seconds_run += std::chrono::duration<double>(HostClock::now() - t0).count();
    cpu += ProcessCpuSeconds() - cpu0;
    state.SetIterationTime(std::chrono::duration<double>(HostClock::now() - t0).count());
  }
  const SourceStats after = source->stats();
  source->Close();
  state.counters["fps"] = frames / seconds_run;
  state.counters["delivered_fraction"] = frames / (rate * seconds_run);
  state.counters["incomplete"] =
      static_cast<double>(after.frames_incomplete - before.frames_incomplete);
  state.counters["lost"] = static_cast<double>(after.frames_lost - before.frames_lost);
  state.counters["cpu_us_per_frame"] = frames > 0 ? 1e6 * cpu / frames : 0;
  state.counters["mbytes_per_s"] = bytes / seconds_run * 1e-6;
}

void BM_AravisGv(benchmark::State& state) {
  FakeGvCamera camera;
  Run(state, "aravis:127.0.0.1");
}

void BM_AravisInProcess(benchmark::State& state) { Run(state, "aravis:fake"); }

// 512 x 512 at 100 / 400 Hz, 1024 x 1024 at 100 Hz.
#define SEPADJ_ARAVIS_ARGS      \
  ->Args({512, 512, 100})       \
      ->Args({512, 512, 400})   \
      ->Args({1024, 1024, 100}) \
      ->UseManualTime()         \
      ->Iterations(1)           \
      ->Unit(benchmark::kMillisecond)
BENCHMARK(BM_AravisInProcess) SEPADJ_ARAVIS_ARGS;
BENCHMARK(BM_AravisGv) SEPADJ_ARAVIS_ARGS;

}  // namespace
}  // namespace sepadj::drivers

BENCHMARK_MAIN();
