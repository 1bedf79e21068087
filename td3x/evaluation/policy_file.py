"""A trained policy on disk: one small msgpack file with the actor, the normalizer and its settings.

Training runs write it (`td3x.training.runner`: ``policy.msgpack`` whenever a call ends,
``policy_best.msgpack`` for the best evaluation); everything that scores a policy reads it here,
with no training loop: `load_policy` rebuilds the deterministic actor pi(s), `env_for_policy` the
env it was trained on (on the scene's own starts), `score_policy` a quick score.

The file is ``flax.serialization`` msgpack of ``{"format", "metadata", "params"}``: the params a
flax state dict of numpy arrays (``{"actor": ..., "normalizer": ...}``), the metadata a JSON
string holding what rebuilds the actor and its env (``obs_size``, ``action_size``,
``actor_hidden``, ``activation``, ``normalize_obs``; ``scene``, ``mode``, ``env``, ``reward``),
plus "param_shapes" and "versions".
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from td3x import files
from td3x.agent import networks
from td3x.evaluation import problems, scoring
from td3x.files import as_tuples
from td3x.sim import criteria, reward
from td3x.sim import env as env_lib
from td3x.sim import servo as servo_lib

POLICY_FORMAT = "td3x-policy/1"
"""Format tag stored in every policy file written by `export_policy`."""
POLICY_FILE = "policy.msgpack"
"""The policy file's name in a run directory (`load_policy` accepts the directory)."""
_VERSIONED_PACKAGES = ("jax", "jaxlib", "numpy", "flax")


def export_policy(path: str | os.PathLike, params: Any, metadata: Mapping[str, Any]) -> Path:
    """Writes a policy's parameters and metadata to one msgpack file, atomically.

    Args:
        path: file to write (parent directories are created); an existing file is replaced.
        params: pytree of arrays, e.g. ``{"actor": actor_params, "normalizer": normalizer}``.
        metadata: JSON-serializable dict holding what rebuilds the actor and its env (see the
            module docstring). The keys "param_shapes" (``"/"``-joined leaf path -> shape) and
            "versions" are set here.

    Returns:
        The written path.

    Raises:
        TypeError: a PRNG-key leaf, or metadata that is not a mapping.
        ValueError: metadata that is not JSON-serializable.
    """
    path = Path(path)
    if not isinstance(metadata, Mapping):
        raise TypeError(f"metadata must be a mapping, got {type(metadata).__name__}")
    for leaf_path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        if jax.dtypes.issubdtype(getattr(leaf, "dtype", np.float32), jax.dtypes.prng_key):
            raise TypeError(
                f"leaf {jax.tree_util.keystr(leaf_path)} is a PRNG key; a policy file holds only "
                "parameters"
            )
    state = jax.tree_util.tree_map(np.asarray, serialization.to_state_dict(params))
    shapes = {
        jax.tree_util.keystr(p, simple=True, separator="/"): list(np.shape(leaf))
        for p, leaf in jax.tree_util.tree_flatten_with_path(state)[0]
    }
    record = {
        **metadata,
        "param_shapes": shapes,
        "versions": files.package_versions(_VERSIONED_PACKAGES),
    }
    try:
        text = json.dumps(record, indent=2, sort_keys=True)
    except (TypeError, ValueError) as e:
        raise ValueError(f"metadata is not JSON-serializable: {e}") from e
    payload = {"format": POLICY_FORMAT, "metadata": text, "params": state}
    path.parent.mkdir(parents=True, exist_ok=True)
    return files.write_atomic(path, serialization.msgpack_serialize(payload))


def read_policy(path: str | os.PathLike) -> tuple[Any, dict[str, Any]]:
    """Reads a policy file written by `export_policy`.

    Args:
        path: the policy file.

    Returns:
        ``(params, metadata)``: the params as a flax state dict (nested dicts of numpy arrays;
        ``flax.serialization.from_state_dict`` maps it onto another structure) and the metadata
        dict (the writer's keys plus "param_shapes" and "versions").

    Raises:
        ValueError: the file is not a td3x policy file of a known format.
    """
    payload = serialization.msgpack_restore(Path(path).read_bytes())
    if not isinstance(payload, dict) or payload.get("format") != POLICY_FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise ValueError(f"{path} is not a {POLICY_FORMAT} policy file (format: {found!r})")
    return payload["params"], json.loads(payload["metadata"])


def load_policy(path: str | os.PathLike) -> tuple[networks.ActorPolicy, dict[str, Any]]:
    """Loads an exported policy (a ``policy.msgpack`` or a run directory holding one).

    Args:
      path: the policy file or its run directory.

    Returns:
      ``(policy, metadata)`` where ``policy(obs) -> action`` is the deterministic actor, jittable.

    Raises:
      ValueError: no policy file there, or not a td3x policy file.
    """
    path = Path(path)
    if path.is_dir():
        path = path / POLICY_FILE
    if not path.exists():
        raise ValueError(f"no exported policy at '{path}' (runs write it when they finish)")
    params, meta = read_policy(path)
    nets = networks.make_networks(
        meta["obs_size"],
        meta["action_size"],
        tuple(meta["actor_hidden"]),
        activation=meta["activation"],
    )
    norm = networks.ObsNormalizer(**{k: jnp.asarray(v) for k, v in params["normalizer"].items()})
    actor = jax.tree.map(jnp.asarray, params["actor"])
    return networks.ActorPolicy(nets, bool(meta["normalize_obs"]), actor, norm), meta


def env_for_policy(meta: Mapping[str, Any], **overrides) -> env_lib.ArmReachEnv:
    """The env an exported policy was trained on, from its metadata (`load_policy`), for scoring.

    Its `ArmReachEnv.evaluation_env`: the start curriculum, if any, is off (scoring uses the
    scene's own starts) and ``eval_shield`` puts the shield on.

    Args:
      meta: the policy's metadata.
      **overrides: env options to replace (e.g. ``pool_size``).
    """
    options = {k: as_tuples(v) for k, v in meta["env"].items()}
    options["start_curriculum"] = 0.0  # scoring uses the scene's own starts
    if meta["reward"]:
        options["reward"] = reward.RewardConfig(**meta["reward"])
    options.update(overrides)
    return env_lib.make_env(meta["scene"], mode=meta["mode"], **options).evaluation_env


PHASES: dict[str, bool] = {"policy alone": False, "policy + fine positioning": True}
"""The two ways every policy is scored: its own actions to the end, and with the terminal
fine-positioning servo taking over in its capture region (`td3x.sim.servo`)."""


def fine_positioning_task(trained: reward.RewardConfig) -> dict[str, Any]:
    """The env options of the fine-positioning phase for a policy trained on ``trained``'s task.

    Episodes end on the executable arrival (`criteria.EXECUTABLE.task`), while the policy still
    sees eq. 1's reached flags judged by its training task (`EnvConfig.flag_tolerances`).
    """
    return {
        "reward": trained.replace(**criteria.EXECUTABLE.task()),
        "flag_tolerances": (trained.r_T, trained.theta_T),
    }


def phase_env(
    meta: Mapping[str, Any],
    servo: bool | Mapping[str, Any],
    shield: bool | None = None,
    shield_slide: bool | None = None,
) -> env_lib.ArmReachEnv:
    """The env a policy is scored in: `env_for_policy` alone, or with the fine-positioning phase.

    With the phase (``servo``), the servo takes the run's own settings when it trained with one
    (else `td3x.sim.servo.ServoConfig`'s defaults; a mapping of its fields replaces those, to
    score the phase with other settings), and the task is `fine_positioning_task`'s: episodes end
    on the executable arrival, the servo's work being to finish what a looser task stops short
    of, while the policy still sees the reached flags of its training task, so until the servo
    takes over it acts as it learned to.
    ``shield`` switches the safety shield (`EnvConfig.shield`) on or off; None scores as the run
    evaluated: with the shield where it trained or evaluated with one (``eval_shield``).
    ``shield_slide`` switches the shield's slide candidate (`EnvConfig.shield_slide`) on or off;
    None keeps the run's.
    """
    extra = {} if shield is None else {"shield": bool(shield), "eval_shield": False}
    if shield_slide is not None:
        extra["shield_slide"] = bool(shield_slide)
    if not isinstance(servo, Mapping) and not servo:
        return env_for_policy(meta, servo=None, **extra)
    trained = reward.RewardConfig(**(meta["reward"] or {}))
    own = meta["env"].get("servo")
    setting = own or True
    if isinstance(servo, Mapping):
        setting = servo_lib.with_fields(own, servo)
    return env_for_policy(meta, servo=setting, **fine_positioning_task(trained), **extra)


def score_policy(
    path: str | os.PathLike,
    num_problems: int = 64,
    seed: int = 0,
    shield: bool | None = None,
    servo: Mapping[str, Any] | None = None,
    shield_slide: bool | None = None,
) -> dict[str, tuple[dict[str, float], dict[str, str]]]:
    """Scores an exported policy on fresh problems of its own scene, alone and with the servo.

    Args:
      path: the policy file or its run directory.
      num_problems: problems drawn (`problems.make_problem_set`), all rolled out at once.
      seed: seed of the draw.
      shield: the safety shield on or off in both phases (`phase_env`); None keeps the run's.
      servo: `td3x.sim.servo.ServoConfig` fields replacing the run's fine positioning.
      shield_slide: the shield's slide on or off in both phases (`phase_env`); None keeps the
        run's.

    Returns:
      For each of `PHASES`: ``(summary, criteria)``, `scoring.summarize`'s rates and means
      (``success_rate`` the executable arrival, ``success_eq17_rate`` the paper's,
      ``success_task_rate`` the policy's training task; ``conditions`` the filter, servo and
      shield in words, `scoring.conditions`) and the label of each of the three
      (`scoring.criteria_labels`). Both score the same problems.
    """
    policy, meta = load_policy(path)
    out = {}
    for phase, with_servo in PHASES.items():
        env = phase_env(meta, (servo or True) if with_servo else False, shield, shield_slide)
        problem_set = problems.make_problem_set(env, num_problems, seed)
        record, seconds = scoring.record_episodes(env, problem_set, policy)
        _, summary = scoring.score_record(env, problem_set, record, seconds)
        out[phase] = (
            {**summary, "conditions": scoring.conditions(env)},
            scoring.criteria_labels(env),
        )
    return out
