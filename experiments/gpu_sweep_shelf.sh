#!/usr/bin/env bash
# One device call on an offline GPU host: install the carried wheelhouse, then the genetic
# algorithm over the shelf recipe (experiments/spaces/shelf_gpu.yaml; the recipe itself is
# generation 0's member 0), everything under $OUT/sweep (sweep.json, generations/, results.csv,
# fitness.png, best.yaml) and the console in $OUT/sweep.log. About 7 minutes on one H100 with the
# defaults (see the space file's budget). A call cut off keeps every finished generation: carry
# the returned folder back and continue it with `python3 -m td3x.cli sweep --resume DIR`.
#   bash experiments/gpu_sweep_shelf.sh            (POPULATION=8 GENERATIONS=3 SEEDS=2)
set -uo pipefail
OUT=${OUT:-gpu_out}; mkdir -p "$OUT"
POPULATION=${POPULATION:-8}; GENERATIONS=${GENERATIONS:-3}; SEEDS=${SEEDS:-2}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
source benchmarks/install_wheelhouse.sh || exit 1
python3 -c "import jax; print('jax', jax.__version__, jax.devices())"
python3 -m td3x.cli sweep --space experiments/spaces/shelf_gpu.yaml --population "$POPULATION" \
  --generations "$GENERATIONS" --seeds-per-member "$SEEDS" --out "$OUT/sweep" "$@" 2>&1 \
  | grep -v warp | tee "$OUT/sweep.log"
