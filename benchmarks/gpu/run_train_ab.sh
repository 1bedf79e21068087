#!/usr/bin/env bash
# One device call: the shelf recipe trained with today's defaults and with the PER sum tree + bf16
# matmuls (or the flags in VARIANT), MINUTES each, one after the other for every seed of SEEDS, on
# the same card: issue 29's check that the faster epoch learns as much per env step. Each run's
# metrics.jsonl and log tail land in $OUT (or ./gpu_out) as <name>_seed<s>.*, as soon as it ends.
#   SEEDS="1 2" MINUTES=2.5 OUT=$OUT bash benchmarks/gpu/run_train_ab.sh      # ~6.5 min per seed
set -uo pipefail
OUT=${OUT:-gpu_out}; SEEDS=${SEEDS:-0}; MINUTES=${MINUTES:-2.5}
VARIANT=${VARIANT:---per-sum-tree --matmul-dtype bfloat16}
CONFIG=${CONFIG:-experiments/configs/shelf_gpu.yaml}
mkdir -p "$OUT"
source benchmarks/install_wheelhouse.sh || exit 1  # also writes $OUT/host.txt
for seed in $SEEDS; do
  for name in base variant; do
    flags=""; [ "$name" = variant ] && flags=$VARIANT
    run=/tmp/ab_${name}_$seed
    python3 -m td3x.cli train --config "$CONFIG" --out "$run" --seed "$seed" \
      --time-limit-min "$MINUTES" $flags 2>&1 | grep -v warp | tail -8 > "$OUT/${name}_seed$seed.log"
    cp "$run/metrics.jsonl" "$OUT/${name}_seed$seed.metrics.jsonl"
  done
done
