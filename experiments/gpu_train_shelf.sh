#!/usr/bin/env bash
# One device call on an offline GPU host: install the carried wheelhouse, train the shelf scene
# with the GPU recipe under a wall-clock limit, score the exported policy, keep logs in $OUT.
set -uo pipefail
OUT=${OUT:-gpu_out}; mkdir -p "$OUT"
MINUTES=${MINUTES:-7}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
source benchmarks/install_wheelhouse.sh || exit 1
python3 -c "import jax; print('jax', jax.__version__, jax.devices())"
python3 -m td3x.cli train --config experiments/configs/shelf_gpu.yaml --out "$OUT/shelf" \
  --time-limit-min "$MINUTES" 2>&1 | grep -v "warp" | tee "$OUT/train.log"
cp "$OUT/shelf/metrics.jsonl" "$OUT/metrics.jsonl" 2>/dev/null
python3 -m td3x.cli eval "$OUT/shelf" --episodes 1024 2>&1 | grep -v warp | tee "$OUT/eval.log"
rm -rf "$OUT/shelf/checkpoints" "$OUT/shelf/tb"
