#!/usr/bin/env bash
# The main job on its embedded default, no cameras needed (issue 4's demo):
#   1. installs what is missing and builds;
#   2. renders the demo cell (config/demo.yaml: 4 cameras, 6 control targets
#      on the fixture, 24 targets on a moving part) into a recording with
#      its ground truth (sepadj simulate --recording);
#   3. starts sepadjd on it (Type=notify service, loopback DDS profile),
#      shows the live targets through `sepadj listen`;
#   4. prints the accuracy summary against the ground truth (sepadj replay:
#      the identical pipeline, every frame set).
# Every DDS participant uses config/cyclonedds-loopback.xml (loopback only).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh
cmake --preset release >/dev/null
cmake --build --preset release -j"$(nproc)" --target sepadj sepadjd
out=build/demo
rm -rf "$out/recording"
mkdir -p "$out"
bin=build/release/daemon
export CYCLONEDDS_URI="file://$PWD/config/cyclonedds-loopback.xml"

echo "=== 1. the demo cell rendered: 4 cameras x 150 frame sets (5 s at 30 Hz)"
"$bin/sepadj" simulate --config config/demo.yaml --recording "$out/recording" --frames 150
"$bin/sepadj" info "$out/recording"

echo
echo "=== 2. sepadjd measures it, sepadj listen shows the live targets"
"$bin/sepadj" listen --format table --count 3 --timeout 30 &
listener=$!
sleep 1  # the listener joins first
"$bin/sepadjd" --config config/demo.yaml --recording "$out/recording" 2> "$out/sepadjd.log" &
daemon=$!
wait "$listener"
wait "$daemon"
echo "(sepadjd log: $out/sepadjd.log)"
tail -n 3 "$out/sepadjd.log"

echo
echo "=== 3. accuracy against the ground truth (sepadj replay, every frame set)"
"$bin/sepadj" replay "$out/recording" --config config/demo.yaml -o "$out/results.jsonl"
echo
echo "results in $out/results.jsonl"
