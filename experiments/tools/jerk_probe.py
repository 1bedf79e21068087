"""Which steps of a policy's episodes break the env's jerk limit, and what braked there.

    python experiments/tools/jerk_probe.py POLICY [FIELD=VALUE ...]
    e.g. python experiments/tools/jerk_probe.py \
        experiments/results/shelf_h100_executable/policy_best.msgpack clear_path_nodes=16

Rolls the policy out with its fine positioning (`td3x.evaluation.policy_file.phase_env`, the run's
shield as it evaluated; FIELD=VALUE replaces a `td3x.sim.servo.ServoConfig` field) on the 64
problems `td3x eval --seed 9137` draws, and finds every (step, joint) whose jerk, the third
difference of the joint angles as the scorer takes it, is above the env's jerk limit. Each is put
down to the shield when it intervened within the three steps the difference spans, else to a
position limit when the joint was within 0.6 rad of one, else to neither; the counts and the
trajectories with any are printed.
"""

from __future__ import annotations

import sys
from typing import Any

import jax
import numpy as np

from td3x.evaluation import policy_file, problems, trajectory
from td3x.sim import servo

PROBLEMS, SEED = 64, 9137
NEAR_LIMIT = 0.6
"""A joint this close to a position limit (rad) brakes for it under eq. 3 at full speed."""


def main(path: str, servo_fields: dict[str, Any]) -> dict[str, int]:
    """Prints and returns the counts of jerk-limit breaks by cause."""
    policy, meta = policy_file.load_policy(path)
    env = policy_file.phase_env(meta, servo=servo_fields or True)
    limit = env.config.max_joint_jerk
    problem_set = problems.make_problem_set(env, PROBLEMS, SEED)

    @jax.jit
    def run(tasks, layouts):
        def step(state, _):
            state = jax.vmap(env.step)(state, jax.vmap(policy)(state.obs))
            out = (state.pipeline_state.q, state.metrics["shield_intervened"], state.done)
            return state, out

        state = jax.vmap(env.reset_to_problem)(tasks, layouts)
        _, out = jax.lax.scan(step, state, None, length=env.max_steps)
        return state.pipeline_state.q, out

    start, (qs, shielded, done) = run(problem_set.problems, problem_set.obstacles)
    q = np.concatenate([np.asarray(start)[None], np.asarray(qs)]).swapaxes(0, 1)
    shielded, done = np.asarray(shielded).T > 0, np.asarray(done).T > 0
    low, high = np.asarray(env.limits.q_min), np.asarray(env.limits.q_max)
    causes = {"shield": 0, "position limit": 0, "neither": 0}
    broken = 0
    for i in range(PROBLEMS):
        end = int(np.argmax(done[i])) + 1 if done[i].any() else env.max_steps
        jerks = np.abs(trajectory.jerks(q[i, : end + 1], env.dt))
        found = np.argwhere(jerks > limit * (1 + 1e-3))
        broken += len(found) > 0
        for k, joint in found:
            sample = k + 3  # jerk k spans samples k .. k + 3, i.e. steps k .. k + 2
            gap = min(high[joint] - q[i, sample, joint], q[i, sample, joint] - low[joint])
            if shielded[i, k : k + 3].any():
                causes["shield"] += 1
            elif gap < NEAR_LIMIT:
                causes["position limit"] += 1
            else:
                causes["neither"] += 1
    print(
        f"{path}: {broken} of {PROBLEMS} trajectories break the jerk limit ({limit:g} rad/s^3); "
        f"samples above it by cause: {causes}",
        flush=True,
    )
    return causes


if __name__ == "__main__":
    main(sys.argv[1], servo.parse_fields(sys.argv[2:]))
