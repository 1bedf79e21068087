"""Where an executable episode's time goes: the policy's approach, then the fine-positioning phase.

    python experiments/tools/servo_phase_probe.py POLICY [FIELD=VALUE ...]
    e.g. python experiments/tools/servo_phase_probe.py \
        experiments/results/open_executable_long_cpu/policy_best.msgpack gain=8

Rolls the policy out with its fine positioning (`td3x.evaluation.policy_file.phase_env`, the run's
shield as it evaluated) on 128 problems drawn with key 9137 from the run's own pool, 200
steps each, and prints the executable and collision rates and, over the executable arrivals, when
the servo took over, when the episode ended and the tool's pose error at the hand-over. FIELD=VALUE
replaces a `td3x.sim.servo.ServoConfig` field (capture_radius, gain, ...) for this scoring only.
"""

from __future__ import annotations

import sys
from typing import Any

import jax
import numpy as np

from td3x.evaluation import policy_file, rollout
from td3x.sim import servo


def main(path: str, servo_fields: dict[str, Any], episodes: int = 128, steps: int = 200) -> None:
    """Prints the table line for one policy and servo setting."""
    policy, meta = policy_file.load_policy(path)
    env = policy_file.phase_env(meta, servo=servo_fields)
    run = rollout.make_rollout(env, lambda obs, _: policy(obs), episodes, steps, auto_reset=False)
    _, m = run(jax.random.PRNGKey(9137))
    m = {k: np.asarray(v) for k, v in m.items()}
    columns = np.arange(episodes)
    ended = np.where(m["done"].any(0), m["done"].argmax(0), steps - 1)
    handed = np.where(m["servo"].any(0), m["servo"].argmax(0), steps - 1)
    ok = (m["done"].any(0)) & (m["executable"][ended, columns] > 0)
    collided = m["collision"][ended, columns] > 0
    dt = env.config.control_dt
    before = np.maximum(handed - 1, 0)
    print(
        f"{env.config.servo}, shield {'on' if env.config.shield else 'off'}: executable "
        f"{ok.mean():.3f}, collisions {collided.mean():.3f}; over the executable arrivals: "
        f"hand-over at {dt * handed[ok].mean():.2f} s, end at {dt * (ended[ok] + 1).mean():.2f} s "
        f"(fine positioning {dt * (ended[ok] + 1 - handed[ok]).mean():.2f} s); at the hand-over "
        f"{m['d_t'][before, columns][ok].mean():.3f} m and {m['angle'][before, columns][ok].mean():.2f} "
        "rad from the pose",
        flush=True,
    )


if __name__ == "__main__":
    main(sys.argv[1], servo.parse_fields(sys.argv[2:]))
