#!/usr/bin/env bash
# One device call on an offline GPU host: install the carried wheelhouse, then run the comparison
# (td3x, TD3, SAC, PPO, RRT-Connect + TOPP-RA, manual teaching, td3x path + TOPP-RA) on the shelf
# and pillars scenes within MINUTES of wall clock in all, everything under $OUT/<scene>.
#   MINUTES=9 bash experiments/gpu_compare.sh [extra experiments/compare.py flags]
#   MINUTES=9 SCENES=pillars bash experiments/gpu_compare.sh      (one scene per device call)
# Measured on one H200 (shelf, 32 problems, 3 seeds): about 4 min per scene go to everything but
# TD3 training (env, compiles, 8 rollouts, SAC and PPO at compare_gpu.yaml's step counts), so each
# TD3 variant trains for (MINUTES / scenes - 4) / 2 minutes after its compile, at least 0.25.
# Planners whose libraries the host lacks (OMPL and toppra: RRT, teaching, td3x path + TOPP-RA;
# matplotlib: plots) are left out, and said so.
set -uo pipefail
OUT=${OUT:-gpu_out}; MINUTES=${MINUTES:-9}; SCENES=${SCENES:-shelf pillars}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
source benchmarks/install_wheelhouse.sh || exit 1
python3 -c "import jax; print('jax', jax.__version__, jax.devices())"
extra=()
if ! python3 -c "import ompl, toppra" 2>/dev/null; then
  echo "ompl or toppra missing on this host: RRT, teaching and td3x path + TOPP-RA left out"
  extra+=(--skip rrt teaching td3x_toppra)
fi
python3 -c "import matplotlib" 2>/dev/null || { echo "matplotlib missing: no plots"; extra+=(--no-plots); }
count=$(echo $SCENES | wc -w)
train_min=$(python3 -c "print(round(max(0.25, ($MINUTES / $count - 4.0) / 2), 2))")
echo "budget: $MINUTES min for $SCENES; $train_min min of training per TD3 variant per scene"
for scene in $SCENES; do
  mkdir -p "$OUT/$scene"
  python3 experiments/compare.py --config experiments/configs/compare_gpu.yaml --scene "$scene" \
    --train-minutes "$train_min" --out "$OUT/$scene" "${extra[@]}" "$@" 2>&1 \
    | grep -v "warp" > "$OUT/$scene/compare.log"
  grep -v "^\[compare" "$OUT/$scene/compare.log" | grep -v "^wrote" | head -60
  grep "^\[compare" "$OUT/$scene/compare.log" | tail -4
  tar -C "$OUT/$scene" -czf "$OUT/$scene/trajectories.tgz" trajectories && rm -rf "$OUT/$scene/trajectories"
done
