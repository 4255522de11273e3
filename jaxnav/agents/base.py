"""Shared agent interface: `Agent` (an algorithm as pure functions) and the helpers every
algorithm uses (`td_target`, `random_actions`, `select`).

The settings are `jaxnav.config.AgentConfig`; the action bounds v_max, w_max are the env's
(`jaxnav.config.EnvConfig`). `Transition`, `Params` and `AgentState` live in `jaxnav.types` and
are re-exported here. The registry (`make_agent`) is `jaxnav.agents`.

Actions crossing this interface are PHYSICAL: column 0 is v in m/s within [0, v_max], column 1 is
omega in rad/s within [-w_max, w_max]. Inside the agents actions live in the normalised box
u in [-1, 1]^2 (u0 = 2 v / v_max - 1, u1 = omega / w_max); see `jaxnav.agents.networks`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxnav.config import ALGOS, AgentConfig
from jaxnav.types import AgentState, Params, Transition

__all__ = [
    "ALGOS",
    "Agent",
    "AgentConfig",
    "AgentState",
    "Params",
    "Transition",
    "random_actions",
    "select",
    "td_target",
]


class Agent(NamedTuple):
    """An algorithm as pure, jittable functions (no Python side effects)."""

    init: Callable[[jax.Array, int], AgentState]
    """`init(key, obs_dim) -> state`."""
    act: Callable[[AgentState, jax.Array, jax.Array, bool], jax.Array]
    """`act(state, obs [B, obs_dim], key, deterministic) -> actions [B, 2]` physical."""
    update: Callable[[AgentState, Transition, jax.Array], tuple[AgentState, dict[str, jax.Array]]]
    """`update(state, batch, key) -> (state, metrics)`; metrics are float32 scalars."""
    policy: Callable[[Params, jax.Array], jax.Array]
    """`policy(actor_params, obs [B, obs_dim]) -> actions [B, 2]` physical, deterministic."""
    config: AgentConfig
    """The configuration the functions were built from."""


def td_target(
    reward: jax.Array, terminated: jax.Array, next_value: jax.Array, gamma: float
) -> jax.Array:
    """One-step target r + gamma * (1 - terminated) * next_value, shapes [B]."""
    not_done = 1.0 - terminated.astype(jnp.float32)
    return reward + gamma * not_done * next_value


def random_actions(key: jax.Array, num: int, v_max: float, w_max: float) -> jax.Array:
    """Uniform physical actions [num, 2] in [0, v_max] x [-w_max, w_max] (warm-up exploration)."""
    u = jax.random.uniform(key, (num, 2), minval=-1.0, maxval=1.0)
    return jnp.stack([0.5 * v_max * (u[:, 0] + 1.0), w_max * u[:, 1]], axis=-1)


def select(pred: jax.Array | bool, on_true: Any, on_false: Any) -> Any:
    """Leaf-wise `where(pred, on_true, on_false)`; a Python bool picks a branch without tracing."""
    if isinstance(pred, bool):
        return on_true if pred else on_false
    return jax.tree_util.tree_map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)
