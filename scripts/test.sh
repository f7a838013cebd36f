#!/usr/bin/env bash
# Every test: installs what is missing (Debian packages, build/venv with the
# Python cyclonedds package), builds the release tree and runs all
# tests through ctest, checks formatting, then builds and runs the tests
# again under AddressSanitizer + UndefinedBehaviorSanitizer.
set -euo pipefail
cd "$(dirname "$0")/.."
# Each phase's start, in seconds since this script began (CI time).
phase() { echo "== $1 (at ${SECONDS} s)"; }
phase "packages (scripts/install-deps.sh --tests)"
bash scripts/install-deps.sh --tests
# The Python cyclonedds package for the Python subscriber's DDS test, made
# (downloaded, its C extension compiled) while the release tree builds.
phase "Python venv (in the background)"
mkdir -p build
bash scripts/python-venv.sh > build/python-venv.log 2>&1 &
venv=$!
jobs=$(nproc)
# Two tests more than cores: the process, DDS and camera tests spend much
# of their time waiting (recorded pace, discovery, streaming).
test_jobs=$((jobs + 2))

phase "format check (clang-format, .clang-format)"
mapfile -t sources < <(git ls-files '*.h' '*.cc')
clang-format --dry-run --Werror "${sources[@]}"

# The release tree as CI builds it (preset ci: build/ci, without the
# benchmarks, which `cmake --preset release` builds; CI time).
phase "release build"
cmake --preset ci >/dev/null
cmake --build --preset ci -j"$jobs"
venv_status=0
wait "$venv" || venv_status=$?
cat build/python-venv.log
if ((venv_status != 0)); then
  echo "test.sh: scripts/python-venv.sh failed (its output above)" >&2
  exit 1
fi
# The ASan + UBSan tree (preset asan, built with Clang: its front end takes
# about half GCC's time on the Eigen code; the release tree above is GCC's,
# as installed) builds beside the release tests, at the lowest CPU priority:
# the tests spend much of their time waiting (recorded pace, discovery,
# streaming), the build takes the idle cores and yields them at once.
phase "release tests, the ASan + UBSan tree (Clang) building beside them (nice 19)"
asan_log=build/asan-build.log
( cmake --preset asan >/dev/null && nice -n 19 cmake --build --preset asan -j"$jobs" ) \
  >"$asan_log" 2>&1 &
asan_build=$!
# A failing ctest ends the script (set -e): the build's processes with it.
kill_tree() {
  local child
  for child in $(pgrep -P "$1"); do kill_tree "$child"; done
  kill "$1" 2>/dev/null || true
}
trap 'kill_tree "$asan_build"' EXIT
ctest --preset ci -j"$test_jobs"
phase "release tests done; waiting for the ASan + UBSan build"
asan_status=0
wait "$asan_build" || asan_status=$?
trap - EXIT
cat "$asan_log"
if ((asan_status != 0)); then
  echo "test.sh: the ASan + UBSan build failed (its output above)" >&2
  exit 1
fi
phase "ASan + UBSan tests"
ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1 \
  ctest --preset asan -j"$test_jobs"
phase "done"
