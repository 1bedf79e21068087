#!/usr/bin/env bash
# Downloads what td3x needs beyond a GPU image that already has jax (CUDA), flax, optax and
# orbax-checkpoint, into ./.whl (git-ignored), for an offline GPU host.
#   bash benchmarks/make_wheelhouse.sh [python versions, default: 3.11 3.12 3.13]
# Then, on the host:  bash benchmarks/install_wheelhouse.sh  (installs into /tmp/site)
set -euo pipefail
cd "$(dirname "$0")/.."
dest=.whl
mkdir -p "$dest"
versions=${*:-3.11 3.12 3.13}
platforms=(--platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64
           --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64)
for v in $versions; do
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version "$v" \
    --implementation cp "${platforms[@]}" -d "$dest" "mujoco-core==4.0.1" "ompl==2.0.1" "toppra==0.6.10"
  # PyBullet (the env benchmark's baseline) has no binary wheel for every Python (none for 3.12).
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version "$v" \
    --implementation cp "${platforms[@]}" -d "$dest" "pybullet==3.2.7" \
    || echo "no pybullet wheel for Python $v: build one with benchmarks/build_pybullet_wheel.sh"
done
# Pure-Python wheels (one file serves every Python version).
python3 -m pip download -q --no-deps -d "$dest" "mujoco==4.0.1" "mujoco-mjx==3.17.0" \
  "brax==0.14.2" trimesh ml-collections jaxopt tensorboardX tyro docstring-parser typeguard flashbax
ls -1 "$dest"
