"""Types shared by the learners (`jaxnav.agents`) and the replay buffer (`jaxnav.replay`).

Living here, below both, they let the replay buffer name a `Transition` without importing the
agents. Actions in a `Transition` are physical: column 0 is v in m/s within [0, v_max], column 1
is omega in rad/s within [-w_max, w_max] (the bounds are `jaxnav.config.EnvConfig`'s).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax

Params = Any
"""A flax variables dict, e.g. `{"params": {...}}`."""

AgentState = Any
"""An algorithm's state: `jaxnav.agents.sac.SACState` or `jaxnav.agents.td3.TD3State`; both have
`actor_params` (the flax variables of the actor) and `step` (gradient updates done)."""


class Transition(NamedTuple):
    """A batch of transitions; `terminated` = 1 stops bootstrapping (truncations store 0)."""

    obs: jax.Array  # [B, obs_dim] float32, observation before the action
    action: jax.Array  # [B, 2] float32, physical (v m/s, omega rad/s)
    reward: jax.Array  # [B] float32
    next_obs: jax.Array  # [B, obs_dim] float32, observation after the action (pre-reset)
    terminated: jax.Array  # [B] float32 or bool, 1 = terminal (no bootstrap)
