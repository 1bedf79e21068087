#!/usr/bin/env bash
# One device call: install the carried wheelhouse, then sweep throughput: agents trained per hour by
# one vmapped population of P members (td3x.search.population, the `td3x sweep` code path) against P runs
# of the P=1 program one after another, for P = 1, 8, 32, 128. Run from the repo root on the GPU
# host; results go to $OUT (or ./gpu_out).
#
# Sizes: about 5 minutes on one H100 (measured 2026-12-16: each width compiles in 45-55 s, then
# runs in 1.7 s at P=1, 4.1 s at P=8, 12.0 s at P=32, 45.5 s at P=128). Members are
# the shelf GA space's base run (experiments/spaces/shelf_gpu.yaml, the recipe that learned the
# shelf downsized: 256 envs each, 4 updates of batch 2048 per vectorized step, critic 512-512,
# PER, start curriculum 0.5), cut to STEPS = 204,800 env steps:
# 51,200 prefill + 6 epochs of 100 x 256, i.e. 2,400 gradient updates, plus 2 training evaluations
# of 256 episodes and the 512 held-out ones (another 204,800 eval steps). The buffer holds the
# whole run (262,144 slots), so plan_memory puts a member at about 0.1 GiB and P=128 at 13 GiB. At
# P=128 the card steps 32,768 envs and 128 x 2,048-row updates at once: the P at which vmapping
# must pay. The space file's 2M-step members would take tens of minutes at P=128; the ratio
# hardly depends on the run length, since compile is counted apart and every epoch after the
# prefill costs the same. Each P traces and compiles the whole run anew (four compiles, most of
# the fixed cost). BUDGET_S goes to --budget-s: a P whose compile + run, predicted from the
# previous P scaled linearly (an upper bound), would end past it is skipped with the reason;
# if P=128 is skipped, POPULATIONS="1 128" gives the headline with two compiles. The timeout keeps
# a hung call in bounds (the JSON is rewritten after every P).
# Budget knobs: STEPS (env steps per member), POPULATIONS, BUDGET_S (seconds for the script),
# SEQUENTIAL_MAX_P (P up to which the sequential runs are also made, not only P x the P=1 time).
set -uo pipefail
OUT=${OUT:-gpu_out}; mkdir -p "$OUT"
STEPS=${STEPS:-204800}
POPULATIONS=${POPULATIONS:-1 8 32 128}
BUDGET_S=${BUDGET_S:-360}
SEQUENTIAL_MAX_P=${SEQUENTIAL_MAX_P:-0}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
source benchmarks/install_wheelhouse.sh || exit 1
python3 -c "import jax, brax; print('jax', jax.__version__, jax.devices(), 'brax', brax.__version__)" 2>&1 | grep -v warp
# shellcheck disable=SC2086
timeout $((BUDGET_S + 60)) python3 benchmarks/sweep_throughput.py \
  --space experiments/spaces/shelf_gpu.yaml --scene shelf --populations $POPULATIONS \
  --num-envs 256 --total-env-steps "$STEPS" --prefill-env-steps 51200 --steps-per-epoch 100 \
  --eval-every 3 --buffer-capacity 262144 --budget-s "$BUDGET_S" \
  --sequential-measured "$SEQUENTIAL_MAX_P" --json "$OUT/sweep_throughput.json" 2>&1 \
  | grep -v warp | tee "$OUT/sweep_throughput.log"
