#!/usr/bin/env bash
# Creates build/venv with the `cyclonedds` Python package, for the Python
# subscriber example (tools/python/subscribe_targets.py) and its test.
# Idempotent. The PyPI release that matches Debian 12's Cyclone DDS C
# library (0.10.2) is a source distribution: it is built here against that
# library, found through CYCLONEDDS_HOME (a prefix of symlinks in the
# layout the package's build expects: include/, lib/, bin/).
set -euo pipefail
cd "$(dirname "$0")/.."
version=0.10.2
venv=build/venv
if [[ -x $venv/bin/python ]] && $venv/bin/python -c "import sys, importlib.metadata as m, cyclonedds.domain; sys.exit(0 if m.version('cyclonedds') == '$version' else 1)" 2>/dev/null; then
  echo "python-venv: $venv has cyclonedds $version"
  exit 0
fi
home=build/cyclonedds-home
multiarch=$(gcc -print-multiarch)
mkdir -p "$home/lib"
ln -sfn /usr/include "$home/include"
ln -sfn /usr/bin "$home/bin"
for lib in libddsc.so libcycloneddsidl.so; do
  ln -sf "/usr/lib/$multiarch/$lib" "$home/lib/$lib"
done
python3 -m venv "$venv"
CYCLONEDDS_HOME="$PWD/$home" "$venv/bin/pip" install --quiet "cyclonedds==$version"
"$venv/bin/python" -c "import importlib.metadata as m, cyclonedds.domain; print('python-venv: cyclonedds', m.version('cyclonedds'), 'in $venv')"
