"""td3x: jitted TD3 on thousands of MuJoCo MJX arm simulations at once.

The arm learns to plan its own trajectories to a target pose through a confined cell: collision-free,
smooth and fast (the improved-TD3 method for the Fairino FR5, on batched MJX rollouts).

The top-level names load lazily, so ``import td3x.replay`` does not pull in MuJoCo, MJX and brax.
"""

import importlib

__version__ = "0.1.0"
_EXPORTS = {
    "ArmReachEnv": "td3x.env",
    "EnvConfig": "td3x.env",
    "make_env": "td3x.env",
    "list_scenes": "td3x.scenes",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    """Imports a top-level name's module, or a submodule (``td3x.reward``), on first use."""
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    try:
        return importlib.import_module(f"td3x.{name}")
    except ModuleNotFoundError as err:
        if err.name != f"td3x.{name}":
            raise
        raise AttributeError(f"module 'td3x' has no attribute '{name}'") from err
