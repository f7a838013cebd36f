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
phase "release tests"
ctest --preset ci -j"$test_jobs"

# Built with Clang (preset asan): its front end takes about half GCC's
# time on the Eigen code; the release tree above is GCC's, as installed.
phase "ASan + UBSan build (Clang)"
cmake --preset asan >/dev/null
cmake --build --preset asan -j"$jobs"
phase "ASan + UBSan tests"
ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1 \
  ctest --preset asan -j"$test_jobs"
phase "done"
