#!/usr/bin/env bash
# One device call on an offline GPU host: install the carried wheelhouse, then run the ablation
# variants of VARIANTS ('|'-separated names of experiments/tools/ablation.py's FAMILY, default
# executable; paper for the paper's improvements) on CONFIG, each trained for MINUTES (SEEDS seeds,
# default 1) and scored without the shield on EPISODES held-out problems (seed 9137).
# After every variant the table so far ($OUT/ablation.md) and the runs' metrics, settings, policies
# and evaluation summaries ($OUT/ablation_runs.tgz, no checkpoints) are written, so a call cut off at
# the device's limit still returns what finished.
#   CONFIG=experiments/configs/pillars_executable_gpu.yaml MINUTES=2.5 EPISODES=512 \
#     VARIANTS="executable|observation + goal joint error" OUT=$OUT bash experiments/gpu_ablation.sh
#   FAMILY=paper CONFIG=experiments/configs/shelf_paper_gpu.yaml VARIANTS="paper preset|filter off" \
#     OUT=$OUT bash experiments/gpu_ablation.sh
set -uo pipefail
OUT=${OUT:-gpu_out}; MINUTES=${MINUTES:-2.5}; EPISODES=${EPISODES:-512}; SEEDS=${SEEDS:-1}
CONFIG=${CONFIG:-experiments/configs/pillars_executable_gpu.yaml}; FAMILY=${FAMILY:-executable}
VARIANTS=${VARIANTS:-executable|observation + goal joint error}
IFS='|' read -ra variants <<< "$VARIANTS"
runs=/tmp/ablation
mkdir -p "$OUT" "$runs"
source benchmarks/install_wheelhouse.sh || exit 1  # also writes $OUT/host.txt
finished=()
for variant in "${variants[@]}"; do
  finished+=("$variant")
  python3 experiments/tools/ablation.py "$runs" --family "$FAMILY" --config "$CONFIG" \
    --only "${finished[@]}" \
    --train-minutes "$MINUTES" --episodes "$EPISODES" --seeds "$SEEDS" 2>&1 | grep -v warp >> "$OUT/ablation.log"
  cp "$runs/ablation.md" "$OUT/" 2>/dev/null
  tar czf "$OUT/ablation_runs.tgz" -C "$runs" --exclude=checkpoints --exclude=trajectories \
    --exclude='*.png' --exclude='*.npz' .
  tail -4 "$OUT/ablation.md" 2>/dev/null
done
