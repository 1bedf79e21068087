#!/usr/bin/env bash
# One device call: install the carried wheelhouse, then the shelf recipe's epoch phase by phase
# (benchmarks/profile_epoch.py at UTD 8) for the PER sampler (CDF, sum tree) x the matmul precision
# (float32, bfloat16), a jax.profiler trace of the recipe's own epoch, and the kinematic env's
# throughput at 16k and 65k envs. Run from the repo root on the GPU host; results go to $OUT (or
# ./gpu_out), each written as soon as it exists.
set -uo pipefail
OUT=${OUT:-gpu_out}; mkdir -p "$OUT"
source benchmarks/install_wheelhouse.sh || exit 1  # also writes $OUT/host.txt
python3 benchmarks/profile_epoch.py --config experiments/configs/shelf_gpu.yaml --utd 8 \
  --replay cdf tree --matmul-dtype float32 bfloat16 --repeats 3 \
  --json "$OUT/profile_gpu.json" 2>&1 | grep -v warp | tee "$OUT/profile.log"
python3 benchmarks/env_throughput.py --scene shelf --modes kinematic --num-envs 16384 65536 \
  --steps 50 --repeats 3 --json "$OUT/env_gpu.json" 2>&1 | grep -v warp | tee "$OUT/env.log"
python3 benchmarks/profile_epoch.py --config experiments/configs/shelf_gpu.yaml --utd 8 \
  --repeats 1 --trace /tmp/trace 2>&1 | grep -v warp | tail -5 | tee -a "$OUT/profile.log"
tar czf "$OUT/trace.tgz" -C /tmp trace && ls -la "$OUT/trace.tgz"
