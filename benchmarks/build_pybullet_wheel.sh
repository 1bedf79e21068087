#!/usr/bin/env bash
# PyBullet (the env benchmark's baseline) publishes no wheel for Python 3.12, the GPU hosts'
# Python. This builds one from the PyPI sdist with a local interpreter of that version and slims
# it for carrying (the stripped extension only: no pybullet_data, envs or examples, which the
# baseline does not use; 8 MB instead of 100 MB), into ./.whl beside the other wheels.
#   bash benchmarks/build_pybullet_wheel.sh PYTHON [BUILT_WHEEL]
#   e.g. bash benchmarks/build_pybullet_wheel.sh ~/.pyenv/versions/3.12.1/bin/python3.12
# About 13 minutes of compiling on 2 cores; pass a wheel built before to only slim it.
set -euo pipefail
cd "$(dirname "$0")/.."
py=${1:?usage: build_pybullet_wheel.sh PYTHON [BUILT_WHEEL]}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
"$py" -m venv "$work/venv"
"$work/venv/bin/pip" install -q setuptools wheel
if [ $# -ge 2 ]; then
  cp "$2" "$work/"
else
  "$work/venv/bin/pip" wheel -q --no-deps --no-binary pybullet --no-build-isolation \
    "pybullet==3.2.7" -w "$work"
fi
"$work/venv/bin/python" -m wheel unpack "$work"/pybullet-*.whl -d "$work/unpacked"
root=$(echo "$work"/unpacked/pybullet-*)
rm -rf "$root"/pybullet_data "$root"/pybullet_envs "$root"/pybullet_examples \
  "$root"/pybullet_robots "$root"/eglRenderer*.so
strip --strip-unneeded "$root"/pybullet*.so
mkdir -p .whl
"$work/venv/bin/python" -m wheel pack "$root" -d .whl
ls -la .whl/pybullet-*
