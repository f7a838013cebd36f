#!/usr/bin/env bash
# Installs the Debian 12 packages that sepadj needs. Idempotent: only what is
# missing is installed. Needs root (or sudo).
#   install-deps.sh          everything: build, tests, benchmarks (Google
#                            Benchmark, Ceres), clang-tidy
#   install-deps.sh --tests  what the build and the tests need
#                            (scripts/test.sh, CI): no benchmark libraries
set -euo pipefail

# OpenCV by module (cmake/OpenCVModules.cmake): the umbrella libopencv-dev
# brings every other module and VTK. Clang and its sanitizer runtime build
# the ASan + UBSan tree (CMakePresets.json, preset asan).
packages=(
  build-essential cmake ninja-build pkg-config git
  libeigen3-dev
  libopencv-core-dev libopencv-imgproc-dev libopencv-calib3d-dev libopencv-imgcodecs-dev
  libopencv-features2d-dev libopencv-flann-dev
  nlohmann-json3-dev libspdlog-dev libcli11-dev libyaml-cpp-dev
  libsystemd-dev
  libaravis-dev aravis-tools libusb-1.0-0-dev zlib1g-dev
  libcamera-dev
  cyclonedds-dev cyclonedds-tools
  libgtest-dev libgmock-dev
  clang-format clang-14 libclang-rt-14-dev
  python3 python3-venv python3-dev systemd
)
case "${1:-}" in
  --tests) ;;
  "") packages+=(libbenchmark-dev libceres-dev clang-tidy) ;;
  *) echo "install-deps: unknown option '$1' (none, or --tests)" >&2; exit 2 ;;
esac

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if ((${#missing[@]} == 0)); then
  echo "install-deps: all ${#packages[@]} packages present"
  exit 0
fi

sudo=""
if ((EUID != 0)); then sudo="sudo"; fi
echo "install-deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$sudo apt-get update -qq
$sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"
