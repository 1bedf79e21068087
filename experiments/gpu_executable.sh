#!/usr/bin/env bash
# One device call on an offline GPU host: install the carried wheelhouse, then train the executable
# preset (experiments/configs/<scene>_executable_gpu.yaml) on SCENES for MINUTES each and score the
# exported policy on EPISODES held-out problems (seed 9137) without the shield, alone and with the fine
# positioning, both under the executable criterion and the paper's eq. 17 (the run's best policy by
# its training-time evaluation, policy_best.msgpack, where it wrote one); with SHIELD_EPISODES > 0
# it is scored again on that many problems with the safety shield on. With FUZZ_ENVS > 0 the scene's
# shield fuzz and cost follow (benchmarks/shield_throughput.py: FUZZ_ENVS envs x FUZZ_STEPS random
# steps, default 64, with the shield off and on) into $OUT/<scene>_shield_fuzz.json. With SERVO set
# (FIELD=VALUE settings of td3x.sim.servo.ServoConfig) the EPISODES problems are scored once more,
# shielded, with that fine positioning (`td3x eval --servo`). With SLIDE=1 every shielded evaluation
# also tries the shield's slide (`td3x eval --shield-slide`).
#   SCENES="shelf" MINUTES=5 EPISODES=512 SHIELD_EPISODES=4096 OUT=$OUT bash experiments/gpu_executable.sh
# With POLICY set (a policy file or run directory, e.g. a committed experiments/results/*/policy_best.msgpack)
# nothing trains: that policy is scored as above, for the one scene of SCENES.
#   SCENES=shelf POLICY=experiments/results/shelf_h100_executable/policy_best.msgpack EPISODES=512 \
#     SHIELD_EPISODES=10000 OUT=$OUT bash experiments/gpu_executable.sh
# The device returns at most 8 files, so each scene comes back as $OUT/<scene>.tgz (the run's
# metrics, policy and run.json, the evaluations' metrics and plots) beside its two logs
# $OUT/<scene>_train.log and $OUT/<scene>_eval.log. Extra arguments go to `td3x train`.
set -uo pipefail
OUT=${OUT:-gpu_out}; MINUTES=${MINUTES:-5}; SCENES=${SCENES:-shelf}; EPISODES=${EPISODES:-512}
SHIELD_EPISODES=${SHIELD_EPISODES:-0}
slide=""; [ "${SLIDE:-0}" = 1 ] && slide=--shield-slide
mkdir -p "$OUT"
source benchmarks/install_wheelhouse.sh || exit 1  # also writes $OUT/host.txt
if [ -n "${POLICY:-}" ] && [ "$(echo $SCENES | wc -w)" -ne 1 ]; then
  echo "POLICY scores one policy: give one scene in SCENES, not '$SCENES'" >&2; exit 2
fi
for scene in $SCENES; do
  run=/tmp/run_$scene; work=/tmp/result_$scene; mkdir -p "$work"
  if [ -n "${POLICY:-}" ]; then
    policy=$POLICY
  else
    python3 -m td3x.cli train --config "experiments/configs/${scene}_executable_gpu.yaml" \
      --out "$run" --time-limit-min "$MINUTES" "$@" 2>&1 | grep -v warp > "$OUT/${scene}_train.log"
    tail -25 "$OUT/${scene}_train.log"
    cp "$run"/metrics.jsonl "$run"/run.json "$run"/policy*.msgpack "$work"/ 2>/dev/null
    policy=$run/policy_best.msgpack; [ -f "$policy" ] || policy=$run
  fi
  python3 -m td3x.cli eval "$policy" --episodes "$EPISODES" --seed 9137 --no-shield --out "$work/eval" 2>&1 \
    | grep -v warp | tee "$OUT/${scene}_eval.log" | tail -30
  tar czf "$OUT/$scene.tgz" -C "$work" .  # again below: a run cut off at the limit still returns this
  if [ "$SHIELD_EPISODES" -gt 0 ]; then
    python3 -m td3x.cli eval "$policy" --episodes "$SHIELD_EPISODES" --seed 9137 --shield $slide \
      --out "$work/eval_shield" 2>&1 | grep -v warp | tee -a "$OUT/${scene}_eval.log" | tail -30
  fi
  if [ -n "${SERVO:-}" ]; then  # e.g. SERVO="law=time_optimal clear_path_nodes=16"
    python3 -m td3x.cli eval "$policy" --episodes "$EPISODES" --seed 9137 --shield $slide --servo $SERVO \
      --out "$work/eval_servo" 2>&1 | grep -v warp | tee -a "$OUT/${scene}_eval.log" | tail -30
  fi
  tar czf "$OUT/$scene.tgz" -C "$work" .
  if [ "${FUZZ_ENVS:-0}" -gt 0 ]; then
    python3 benchmarks/shield_throughput.py --scene "$scene" --num-envs "$FUZZ_ENVS" \
      --steps "${FUZZ_STEPS:-64}" --repeats 1 --json "$OUT/${scene}_shield_fuzz.json" 2>&1 \
      | grep -v warp | tail -8
  fi
done
