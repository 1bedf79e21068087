#!/usr/bin/env bash
# One device call on an offline GPU host: install the carried wheelhouse, then train the executable
# preset (experiments/configs/<scene>_executable_gpu.yaml) on SCENES for MINUTES each and score the
# exported policy on EPISODES held-out problems (seed 9137), policy alone and with the fine
# positioning, both under the executable criterion and the paper's eq. 17. Everything goes to
# $OUT/<scene>: the run's metrics, policy and run.json, and the evaluation's metrics and plots.
#   SCENES="shelf" MINUTES=5 EPISODES=512 OUT=$OUT bash experiments/gpu_executable.sh
# Extra arguments go to `td3x train` (e.g. --no-servo for the ablation).
set -uo pipefail
OUT=${OUT:-gpu_out}; MINUTES=${MINUTES:-5}; SCENES=${SCENES:-shelf}; EPISODES=${EPISODES:-512}
mkdir -p "$OUT"
source benchmarks/install_wheelhouse.sh || exit 1  # also writes $OUT/host.txt
for scene in $SCENES; do
  run=/tmp/run_$scene; dest=$OUT/$scene; mkdir -p "$dest"
  python3 -m td3x.cli train --config "experiments/configs/${scene}_executable_gpu.yaml" \
    --out "$run" --time-limit-min "$MINUTES" "$@" 2>&1 | grep -v warp > "$dest/train.log"
  tail -25 "$dest/train.log"
  cp "$run"/metrics.jsonl "$run"/run.json "$run"/policy*.msgpack "$dest"/ 2>/dev/null
  python3 -m td3x.cli eval "$run" --episodes "$EPISODES" --seed 9137 --out "$dest/eval" 2>&1 \
    | grep -v warp | tee "$dest/eval.log" | tail -30
done
