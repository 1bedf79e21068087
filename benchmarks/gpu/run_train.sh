#!/usr/bin/env bash
# One device call: install the carried wheelhouse, then training throughput (td3x against brax SAC
# with matched settings, one process per size so that each peak-memory figure is its own) and
# wall-clock time to a success rate (td3x, brax SAC, brax PPO). Run from the repo root on the GPU
# host; results go to $OUT (or ./gpu_out). Budget knobs: TTS_SEEDS and TTS_FIRST_SEED (seeds
# TTS_FIRST_SEED ... +TTS_SEEDS-1), TTS_LIMIT_S (per run), TTS_METHODS (empty: no time to
# solve), THROUGHPUT_ENVS (empty: no throughput), THROUGHPUT_S (per throughput process).
set -uo pipefail
OUT=${OUT:-gpu_out}; mkdir -p "$OUT"
TTS_SEEDS=${TTS_SEEDS:-1}; TTS_FIRST_SEED=${TTS_FIRST_SEED:-0}
TTS_LIMIT_S=${TTS_LIMIT_S:-150}
TTS_METHODS=${TTS_METHODS-td3x sac ppo}
THROUGHPUT_S=${THROUGHPUT_S:-150}
THROUGHPUT_ENVS=${THROUGHPUT_ENVS-1024 4096}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
source benchmarks/install_wheelhouse.sh || exit 1
python3 -c "import jax, brax; print('jax', jax.__version__, jax.devices(), 'brax', brax.__version__)" 2>&1 | grep -v warp
for envs in $THROUGHPUT_ENVS; do
  for impl in td3x brax-sac; do
    timeout "$THROUGHPUT_S" python3 benchmarks/train_throughput.py --scene shelf --impls "$impl" \
      --num-envs "$envs" --batch-sizes 8192 --utd 1 8 --steps-per-epoch 20 --epochs 3 \
      --prefill 65536 --buffer-capacity 4000000 --critic-hidden 512 512 \
      --json "$OUT/train_${impl}_${envs}.json" 2>&1 | grep -v warp | tee -a "$OUT/train.log"
  done
done
[ -n "$TTS_METHODS" ] || exit 0
# shellcheck disable=SC2086
python3 benchmarks/time_to_solve.py --config experiments/configs/shelf_gpu.yaml --methods $TTS_METHODS \
  --seeds "$TTS_SEEDS" --first-seed "$TTS_FIRST_SEED" --time-limit-s "$TTS_LIMIT_S" \
  --json "$OUT/time_to_solve.json" 2>&1 \
  | grep -v warp | tee "$OUT/time_to_solve.log"
