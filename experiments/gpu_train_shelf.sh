#!/usr/bin/env bash
# One device call on an offline GPU host: install the carried wheelhouse, train the shelf scene
# with the GPU recipe under a wall-clock limit, score the exported policy, keep logs in $OUT/$NAME.
#   MINUTES=7 NAME=shelf bash experiments/gpu_train_shelf.sh [extra td3x train flags]
set -uo pipefail
OUT=${OUT:-gpu_out}; NAME=${NAME:-shelf}; mkdir -p "$OUT/$NAME"
MINUTES=${MINUTES:-7}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
source benchmarks/install_wheelhouse.sh || exit 1
python3 -c "import jax; print('jax', jax.__version__, jax.devices())"
python3 -m td3x.cli train --config experiments/configs/shelf_gpu.yaml --out "$OUT/$NAME/run" \
  --time-limit-min "$MINUTES" "$@" 2>&1 | grep -v "warp" > "$OUT/$NAME/train.log"
grep -v "^step" "$OUT/$NAME/train.log"; grep "eval/success" "$OUT/$NAME/train.log" | tail -3 | cut -c1-80
python3 -m td3x.cli eval "$OUT/$NAME/run" --episodes 1024 2>&1 | grep -v warp | tee "$OUT/$NAME/eval.log"
rm -rf "$OUT/$NAME/run/checkpoints" "$OUT/$NAME/run/tb"
