"""td3x: jitted TD3 on thousands of MuJoCo MJX arm simulations at once.

The arm learns to plan its own trajectories to a target pose through a confined cell: collision-free,
smooth and fast (the improved-TD3 method for the Fairino FR5, on batched MJX rollouts).

The package is cut by layer (ARCHITECTURE.md): `td3x.sim` (the arm, its cell, the MDP),
`td3x.agent` (TD3), `td3x.evaluation`, `td3x.baselines`, `td3x.training`, `td3x.compare`,
`td3x.search` and `td3x.cli` on top. The names below load lazily, so ``import td3x.agent.replay``
does not pull in MuJoCo, MJX and brax.
"""

import importlib

__version__ = "0.1.0"
_EXPORTS = {
    "ArmReachEnv": "td3x.sim.env",
    "EnvConfig": "td3x.sim.env_config",
    "make_env": "td3x.sim.env",
    "list_scenes": "td3x.sim.scenes",
}
_MODULE_ALIASES = {"train": "td3x.training.loop"}
"""Short names of modules: ``td3x.train.make_train`` is `td3x.training.loop.make_train`."""
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    """Imports a top-level name's module, an alias, or a subpackage (``td3x.sim``) on first use."""
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    if name in _MODULE_ALIASES:
        return importlib.import_module(_MODULE_ALIASES[name])
    try:
        return importlib.import_module(f"td3x.{name}")
    except ModuleNotFoundError as err:
        if err.name != f"td3x.{name}":
            raise
        raise AttributeError(f"module 'td3x' has no attribute '{name}'") from err
