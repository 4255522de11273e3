"""Losses shared by the algorithms: the twin-critic TD loss of SAC and TD3 (§7).

Each algorithm builds its own regression target (SAC: soft clipped double-Q; TD3: clipped
double-Q with target policy smoothing) and hands it here, so both fit their critics with one
function. Algorithm-specific losses (actors, temperature) stay in `jaxnav.agents.sac` and
`jaxnav.agents.td3`.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from jaxnav.types import Params

CriticApply = Callable[[Params, jax.Array, jax.Array], jax.Array]
"""`apply(critic_params, obs [B, obs_dim], u [B, 2]) -> q [2, B]` (`DoubleCritic.apply`)."""


def critic_loss(
    critic_params: Params,
    critic_apply: CriticApply,
    obs: jax.Array,
    u: jax.Array,
    target_q: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Twin-critic TD loss 0.5 * sum_i mean_b (Q_i(s_b, u_b) - y_b)^2 and the Q values.

    `obs` [B, obs_dim] float32; `u` [B, 2] float32, the batch's actions in the normalised box
    [-1, 1]^2; `target_q` [B] float32, the regression target y (treated as a constant: pass it
    through `jax.lax.stop_gradient`). Returns (loss [] float32, q [2, B] float32).
    """
    q = critic_apply(critic_params, obs, u)  # [2, B]
    return 0.5 * jnp.sum(jnp.mean(jnp.square(q - target_q[None]), axis=1)), q
