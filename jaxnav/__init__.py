"""jaxnav: a JAX-vectorised LiDAR navigation simulator and SAC/TD3 training pipeline.

Names are imported lazily, so `import jaxnav.policy_numpy` works on a robot without JAX.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "EVAL_ENV": "jaxnav.config",
    "EnvConfig": "jaxnav.config",
    "fidelity_config": "jaxnav.config",
    "reward_constants": "jaxnav.config",
    "EnvParams": "jaxnav.env",
    "EnvState": "jaxnav.env",
    "NavEnv": "jaxnav.env",
    "make_env": "jaxnav.env",
    "MapBank": "jaxnav.mapbank",
    "Map": "jaxnav.maps",
    "MapError": "jaxnav.maps",
    "load_map": "jaxnav.maps",
    "save_map": "jaxnav.maps",
    "RewardInputs": "jaxnav.rewards",
    "RewardStrategy": "jaxnav.rewards",
    "available_rewards": "jaxnav.rewards",
    "get_reward": "jaxnav.rewards",
    "register_reward": "jaxnav.rewards",
    "decimate": "jaxnav.sim.lidar",
    "lidar_scan": "jaxnav.sim.lidar",
    "NumpyPolicy": "jaxnav.policy_numpy",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """Import a public name's module on first use."""
    if name not in _EXPORTS:
        raise AttributeError(f"module 'jaxnav' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
