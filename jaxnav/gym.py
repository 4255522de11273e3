"""A Gymnasium vector environment over the JAX NavEnv, for RL libraries outside JAX.

    from jaxnav.gym import NavVectorEnv
    envs = NavVectorEnv(["maps/train_small.yaml"], num_envs=16, seed=0)
    obs, info = envs.reset(seed=0)
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())

All robots step together in one jitted call; arrays cross to NumPy once per step. Finished
robots reset in the same step (Gymnasium's `AutoresetMode.SAME_STEP`): the returned observation
is the new episode's first one, and `info["final_obs"]` (with the mask `info["_final_obs"]`)
holds the observation each finished robot ended on. `info` also carries the per-robot
`success`, `collision`, `timeout`, `gain` and `distance` arrays of the step.

Actions are physical: (v m/s in [0, v_max], omega rad/s in [-w_max, w_max]); the simulator clips
anything outside. Needs the optional `gymnasium` package (`pip install jaxnav[gym]`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

try:
    import gymnasium
    from gymnasium.spaces import Box
    from gymnasium.vector import AutoresetMode
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "jaxnav.gym needs the gymnasium package: pip install 'jaxnav[gym]' (or gymnasium>=1.1)"
    ) from exc

import jax

from jaxnav.config import EnvConfig
from jaxnav.env import make_env

INFO_KEYS = ("success", "collision", "timeout", "gain", "distance")
"""Per-robot step outcomes copied from the JAX env's info into the Gymnasium info dict."""


class NavVectorEnv(gymnasium.vector.VectorEnv):
    """`num_envs` robots on `maps` as one Gymnasium VectorEnv (same-step autoreset)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        maps: Sequence[Any] = ("maps/train_small.yaml",),
        num_envs: int = 16,
        cfg: EnvConfig | None = None,
        seed: int = 0,
    ):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        self.env, self.params = make_env(list(maps), cfg)
        self.num_envs = num_envs
        c = self.env.cfg
        obs_dim = self.env.obs_dim
        low = np.zeros(obs_dim, np.float32)
        low[[1, 3]] = -1.0  # bearing / pi and omega / w_max are signed
        self.single_observation_space = Box(low, np.ones(obs_dim, np.float32), dtype=np.float32)
        self.single_action_space = Box(
            np.array([0.0, -c.w_max], np.float32),
            np.array([c.v_max, c.w_max], np.float32),
            dtype=np.float32,
        )
        self.observation_space = gymnasium.vector.utils.batch_space(
            self.single_observation_space, num_envs
        )
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, num_envs)
        self._reset = jax.jit(lambda key: self.env.batch_reset(key, self.params, num_envs))
        self._step = jax.jit(lambda key, s, a: self.env.batch_step(key, s, a, self.params))
        self._key = jax.random.PRNGKey(seed)
        self._state = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a fresh episode for every robot; `seed` restarts the key stream."""
        super().reset(seed=seed)
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        self._key, k = jax.random.split(self._key)
        obs, self._state = self._reset(k)
        return np.asarray(obs), {}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every robot with physical actions [num_envs, 2]."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions, np.float32)
        if actions.shape != (self.num_envs, 2):
            raise ValueError(
                f"actions must have shape ({self.num_envs}, 2) (v m/s, omega rad/s), "
                f"got {actions.shape}"
            )
        self._key, k = jax.random.split(self._key)
        obs, self._state, reward, terminated, truncated, info = self._step(k, self._state, actions)
        terminated, truncated = np.asarray(terminated), np.asarray(truncated)
        done = terminated | truncated
        infos = {name: np.asarray(info[name]) for name in INFO_KEYS}
        infos["final_obs"] = np.asarray(info["final_obs"])
        infos["_final_obs"] = done
        return np.asarray(obs), np.asarray(reward), terminated, truncated, infos
