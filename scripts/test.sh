#!/usr/bin/env bash
# Every test: installs what is missing (Debian packages, build/venv with the
# Python cyclonedds package), builds the release tree and runs all
# tests through ctest, checks formatting, then builds and runs the tests
# again under AddressSanitizer + UndefinedBehaviorSanitizer.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh
# The Python cyclonedds package for the Python subscriber's DDS test.
bash scripts/python-venv.sh
jobs=$(nproc)
# Two tests more than cores: the process, DDS and camera tests spend much
# of their time waiting (recorded pace, discovery, streaming).
test_jobs=$((jobs + 2))

echo "== format check (clang-format, .clang-format)"
mapfile -t sources < <(git ls-files '*.h' '*.cc')
clang-format --dry-run --Werror "${sources[@]}"

# The release tree as CI builds it (preset ci: build/ci, without the
# benchmarks, which `cmake --preset release` builds; CI time).
echo "== release build + tests"
cmake --preset ci >/dev/null
cmake --build --preset ci -j"$jobs"
ctest --preset ci -j"$test_jobs"

echo "== ASan + UBSan build + tests"
cmake --preset asan >/dev/null
cmake --build --preset asan -j"$jobs"
ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1 \
  ctest --preset asan -j"$test_jobs"
