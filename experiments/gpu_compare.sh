#!/usr/bin/env bash
# One device call on an offline GPU host: install the carried wheelhouse, then train and score the
# learners of the comparison (PLANNERS, default td3x TD3 SAC PPO) under CONFIG (default
# experiments/configs/compare_gpu.yaml) on SCENES within MINUTES of wall clock in all. Each scene
# comes back as $OUT/<scene>.tgz (the device returns at most 8 files) beside $OUT/<scene>.log;
# unpack it into a folder for --reuse. Under the executable criterion (issue 31):
#   CONFIG=experiments/configs/compare_executable_gpu.yaml \
#     PLANNERS="td3x td3x_unshielded td3x_paper td3 sac ppo" MINUTES=9 SCENES=shelf \
#     OUT=$OUT bash experiments/gpu_compare.sh
# The geometric planners (RRT-Connect + TOPP-RA, manual teaching,
# td3x path + TOPP-RA) need no GPU: run them afterwards on any CPU, on the same problems, from the
# folder that came back (it holds problems.npz, results.json and every trajectory):
#   MINUTES=9 SCENES=shelf bash experiments/gpu_compare.sh          (one scene per device call)
#   python experiments/compare.py --config experiments/configs/compare_gpu.yaml --scene shelf \
#     --reuse <returned>/shelf [experiments/results/compare_shelf] --out /tmp/cmp_shelf
# (the second --reuse folder brings the planners measured there; then copy /tmp/cmp_shelf over it)
# Measured on one H100 (shelf, 32 problems, 3 seeds vmapped, 2026-12-16): about 4 min per scene go
# to everything but TD3 training (env 10 s; per TD3 variant 25 s of compile and prefill and 17 s
# of rollouts; SAC and PPO about 80 s each at the earlier budgets of 0.5M and 3M env steps; at
# the present 8M each, 71 s for SAC and 66 s for PPO on an H200, pillars, 2026-12-17), so each
# TD3 variant trains for (MINUTES / scenes - 4) / variants minutes after its compile, at least 0.25.
# MINUTES=6.5 took 441 s for the shelf at the earlier budgets. The outputs are
# rewritten after every planner, so a call cut off keeps the planners that finished.
# Where experiments/results/compare_executable_<scene>/problems.npz or, failing that,
# experiments/results/compare_<scene>/problems.npz exists, the learners are scored on that set
# (--problems), so their folder can be reused beside the planners already measured there: a
# set drawn afresh on the GPU differs from the CPU's in the last bit of a few coordinates, and
# reuse takes only runs of the very same set.
set -uo pipefail
OUT=${OUT:-gpu_out}; MINUTES=${MINUTES:-9}; SCENES=${SCENES:-shelf}
CONFIG=${CONFIG:-experiments/configs/compare_gpu.yaml}; PLANNERS=${PLANNERS:-td3x td3 sac ppo}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
source benchmarks/install_wheelhouse.sh || exit 1
python3 -c "import jax; print('jax', jax.__version__, jax.devices())"
count=$(echo $SCENES | wc -w)
variants=$(echo $PLANNERS | tr ' ' '\n' | grep -cxE 'td3x|td3x_paper|td3')  # TD3s that train
train_min=$(python3 -c "print(round(max(0.25, ($MINUTES / $count - 4.0) / max(1, $variants)), 2))")
echo "budget: $MINUTES min for $SCENES; $train_min min of training per TD3 variant per scene"
for scene in $SCENES; do
  work=/tmp/compare_$scene; mkdir -p "$work"
  problems=()
  for saved in experiments/results/compare_{executable_,}$scene/problems.npz; do
    [ -f "$saved" ] && problems=(--problems "$saved") && echo "scoring on $saved" && break
  done
  python3 experiments/compare.py --config "$CONFIG" --scene "$scene" \
    --planners $PLANNERS --train-minutes "$train_min" --no-plots --out "$work" \
    "${problems[@]}" "$@" \
    2>&1 | grep -v "warp" > "$OUT/$scene.log"
  tar czf "$OUT/$scene.tgz" -C "$work" .
  grep -v "^\[compare" "$OUT/$scene.log" | grep -v "^wrote" | head -40
  grep "^\[compare" "$OUT/$scene.log" | grep -v "epoch" | tail -14
done
