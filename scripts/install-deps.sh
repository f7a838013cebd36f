#!/usr/bin/env bash
# Installs the Debian 12 packages that sepadj's build, tests and benchmarks
# need. Idempotent: only what is missing is installed. Needs root (or sudo).
set -euo pipefail

packages=(
  build-essential cmake ninja-build pkg-config git
  libeigen3-dev
  libopencv-dev
  nlohmann-json3-dev libspdlog-dev libcli11-dev libyaml-cpp-dev
  libsystemd-dev
  libaravis-dev aravis-tools libusb-1.0-0-dev zlib1g-dev
  libcamera-dev
  cyclonedds-dev cyclonedds-tools
  libgtest-dev libgmock-dev libbenchmark-dev
  libceres-dev
  clang-format clang-tidy
  python3 python3-venv python3-dev systemd
)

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
