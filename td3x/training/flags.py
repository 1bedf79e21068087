"""The flags of a run's settings, for every command line that trains (td3x train, compare, benchmarks).

One flag per field of `TrainConfig`, the hyperparameters, the env options and the reward
constants (``--num-envs 4096``, ``--actor-lr 1e-3``, ``--filter-cutoff-hz 2``,
``--reward-r-T 0.05``), each with its field's docstring and its default under every preset
(`td3x.training.settings.default_words`); `run_overrides` reads back the ones the user gave, and
`in_user_words` turns an error about a field into the flag and the config file key the user wrote.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import re
import textwrap
from typing import Any, get_type_hints

from td3x.agent import td3
from td3x.files import as_tuples
from td3x.sim import env_config, reward, servo
from td3x.training.config import HPARAM_FIELDS, Hparams, TrainConfig
from td3x.training.settings import SECTION_FIELDS, SECTIONS, default_words

_ENV_FLAGS = (
    "control_dt",
    "max_increment",
    "max_joint_jerk",
    "filter_order",
    "filter_cutoff_hz",
    "self_collision_margin",
    "min_target_distance",
    "obstacle_jitter",
    "observation",
    "filter_anti_windup",
    "pool_size",
    "pool_seed",
    "start_curriculum",
    "kinematics",
    "physics",
    "shield",
    "eval_shield",
    "shield_fractions",
    "shield_slide",
    "shield_slide_fractions",
)


def field_docs(cls: type) -> dict[str, str]:
    """The docs of a dataclass's fields by name: its ``Attributes:`` section, then field docstrings."""
    docs = _attribute_section(inspect.getdoc(cls) or "")
    for klass in reversed(cls.__mro__):
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for node, nxt in zip(body, body[1:], strict=False):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _attribute_section(doc: str) -> dict[str, str]:
    """``name: text`` entries of a Google-style ``Attributes:`` section, continuation lines joined."""
    docs: dict[str, str] = {}
    lines = doc.split("Attributes:", 1)[1].splitlines() if "Attributes:" in doc else []
    name = None
    for line in lines:
        entry = re.match(r"^  (\w+): (.*)$", line)
        if entry:
            name, docs[entry[1]] = entry[1], entry[2]
        elif name and line.startswith("    "):
            docs[name] += " " + line.strip()
        elif line.strip():
            break
    return docs


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_dataclass_flags(
    group, cls: type, dest_prefix: str, names=None, flag_prefix: str = ""
) -> None:
    """One flag per field; only flags the user gives land in the namespace.

    The help is the field's docstring without its markup (``x`` and `x` read as x).

    Each help ends with the field's default as the presets set it (`settings.default_words` of
    the section ``dest_prefix`` names).
    """
    hints = get_type_hints(cls)
    docs = field_docs(cls)
    defaults = default_words(dest_prefix.rstrip("."))
    for name in names or [f.name for f in dataclasses.fields(cls)]:
        if name not in hints:
            continue
        hint, doc = hints[name], re.sub(r"`+([^`]+)`+", r"\1", docs.get(name, ""))
        kwargs: dict[str, Any] = {"dest": f"{dest_prefix}{name}", "default": argparse.SUPPRESS}
        shown = f" (default: {defaults[name]})" if name in defaults else ""
        if hint is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif "tuple[str" in str(hint):
            kwargs.update(nargs="+", type=str, metavar="NAME")
        elif "tuple" in str(hint):
            kwargs.update(nargs="+", type=float if "float" in str(hint) else int, metavar="N")
        elif hint is int:
            kwargs.update(type=int, metavar="N")
        elif hint is str:
            kwargs.update(type=str, metavar="NAME")
        else:
            kwargs.update(type=float, metavar="X")
        group.add_argument(
            _flag(flag_prefix + name), help=(doc + shown).replace("%", "%%"), **kwargs
        )


def servo_field(pair: str) -> dict[str, Any]:
    """One ``--servo FIELD=VALUE``, checked (argparse reports a ValueError as a usage error)."""
    try:
        return servo.parse_fields([pair])
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


class _ServoAction(argparse.Action):
    """``--servo [FIELD=VALUE ...]``: True alone, else the mapping of the fields given."""

    def __call__(self, parser, namespace, values, option_string=None):
        fields = {k: v for field in values for k, v in field.items()}
        setattr(namespace, self.dest, fields or True)


def add_run_flags(parser: argparse.ArgumentParser, exclude: tuple[str, ...] = ()) -> None:
    """td3x train's flags of a run's settings: training, hyperparameters, env and reward groups.

    Args:
      parser: the parser to add them to.
      exclude: training fields the caller sets itself (e.g. ``("seed",)``), left without a flag.
    """
    names = [f.name for f in dataclasses.fields(TrainConfig) if f.name not in exclude]
    group = parser.add_argument_group("training (static)")
    add_dataclass_flags(group, TrainConfig, "train.", names)
    hp = parser.add_argument_group("hyperparameters (vmappable)")
    add_dataclass_flags(hp, td3.TD3Hparams, "hparams.")
    add_dataclass_flags(hp, Hparams, "hparams.", HPARAM_FIELDS)
    group = parser.add_argument_group("environment")
    add_dataclass_flags(group, env_config.EnvConfig, "env.", _ENV_FLAGS)
    group.add_argument(
        "--servo",
        dest="env.servo",
        default=argparse.SUPPRESS,
        nargs="*",
        type=servo_field,
        action=_ServoAction,
        metavar="FIELD=VALUE",
        help="the terminal fine-positioning phase (td3x.sim.servo) on; FIELD=VALUE pairs set "
        "td3x.sim.servo.ServoConfig fields on top of the preset's and the config file's "
        "(e.g. --servo clear_path_nodes=16 ik_iterations=12); --no-servo turns it off "
        f"(default: {default_words('env')['servo']})",
    )
    group.add_argument(
        "--no-servo",
        dest="env.servo",
        default=argparse.SUPPRESS,
        action="store_const",
        const=False,
        help="no fine-positioning phase (default: see --servo)",
    )
    add_reward_flags(parser.add_argument_group("reward (eqs. 9-17)"))


def add_reward_flags(group) -> None:
    """td3x train's reward flags (``--reward-v-T 1.0`` ...) on an argument group."""
    add_dataclass_flags(group, reward.RewardConfig, "reward.", flag_prefix="reward_")


def run_overrides(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """The settings the user gave through `add_run_flags`: ``{"train": {...}, "hparams": ...}``."""
    sections: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
    for key, value in vars(args).items():
        section, _, name = key.partition(".")
        if name and section in sections:
            sections[section][name] = as_tuples(value)
    return sections


_CLASS_SECTIONS = {
    "TrainConfig": "train",
    "Hparams": "hparams",
    "TD3Hparams": "hparams",
    "EnvConfig": "env",
    "RewardConfig": "reward",
}
"""The settings class a library message names -> the config file section of its fields."""


def setting_name(section: str, name: str) -> str:
    """A setting as the user writes it: its flag where it has one, and its config file key.

    E.g. ``--num-envs (config file: train.num_envs)``, ``--reward-r-T (config file: reward.r_T)``,
    ``env.shield_fractions in a config file`` (no flag).
    """
    key = f"{section}.{name}"
    has_flag = section in ("train", "hparams", "reward") or name in (*_ENV_FLAGS, "servo")
    if not has_flag:
        return f"{key} in a config file"
    flag = _flag(("reward_" if section == "reward" else "") + name)
    return f"{flag} (config file: {key})"


def in_user_words(message: str) -> str:
    """An error message in the user's words: the flag and config key they wrote (`setting_name`).

    Replaces the library's field names, ``TrainConfig.num_envs`` or an env check's leading
    ``pool_size``.
    """
    message = re.sub(
        r"\b(TrainConfig|TD3Hparams|Hparams|EnvConfig|RewardConfig)\.(\w+)",
        lambda m: setting_name(_CLASS_SECTIONS[m[1]], m[2]),
        message,
    )
    first = re.match(r"(\w+)( must |=)", message)
    if first and first[1] in SECTION_FIELDS["env"]:
        message = setting_name("env", first[1]) + message[len(first[1]) :]
    return message
