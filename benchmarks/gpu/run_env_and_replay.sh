#!/usr/bin/env bash
# One device call: install the carried wheelhouse, print versions, then time the env (both modes;
# kinematic mode with both forward-kinematics paths, tree and mjx)
# and the replay buffer. Run from the repo root on the GPU host; results go to $OUT (or ./gpu_out).
set -uo pipefail
OUT=${OUT:-gpu_out}; mkdir -p "$OUT"
python3 -V; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
source benchmarks/install_wheelhouse.sh || exit 1
python3 -c "import jax, mujoco, flax, optax, orbax.checkpoint as oc; from mujoco import mjx; import brax; print('jax', jax.__version__, jax.devices(), 'mujoco', mujoco.__version__, 'brax', brax.__version__, 'flax', flax.__version__, 'optax', optax.__version__)" 2>&1 | grep -v warp
timeout 330 python3 benchmarks/env_throughput.py --scene shelf --modes kinematic --kinematics tree mjx --num-envs 1024 4096 16384 65536 --steps 100 --repeats 3 --json "$OUT/env_kinematic.json" 2>&1 | tee "$OUT/env_kinematic.log"
timeout 150 python3 benchmarks/env_throughput.py --scene shelf --modes dynamic --num-envs 1024 8192 --steps 20 --repeats 3 --json "$OUT/env_dynamic.json" 2>&1 | tee "$OUT/env_dynamic.log"
timeout 90 python3 benchmarks/replay_sampling.py --capacities 100000 1000000 --batch-sizes 4096 32768 --insert-size 4096 --repeats 10 2>&1 | tee "$OUT/replay.log"
# Native baselines in the same run, on the same host's CPU cores (one simulation per process).
timeout 120 python3 benchmarks/env_throughput.py --scene shelf --modes kinematic --num-envs 1 \
  --steps 20 --repeats 1 --native mujoco pybullet --native-workers 1 "$(nproc)" --native-steps 5000 \
  --json "$OUT/env_native.json" 2>&1 | tee "$OUT/env_native.log"
