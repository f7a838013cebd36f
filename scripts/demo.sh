#!/usr/bin/env bash
# The main job on its embedded default, no cameras needed: installs what is
# missing, builds, simulates a 4-camera x 100-target network with the cold
# starting errors of Wang & Clarke's Table 4-1, and solves it with all three
# methods, printing the convergence table of each.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh
cmake --preset release >/dev/null
cmake --build --preset release -j"$(nproc)"
out=build/demo
mkdir -p "$out"
sepadj=build/release/daemon/sepadj
"$sepadj" simulate --cameras 4 --points 100 --start cold --seed 1 \
  -o "$out/network.json" --truth "$out/truth.json"
for method in separate accelerated bundle; do
  echo
  echo "=== sepadj solve --method $method"
  "$sepadj" solve "$out/network.json" --method "$method" --table -o "$out/result-$method.json"
done
echo
echo "results in $out/"
