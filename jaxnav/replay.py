"""Device replay buffer: one ring per robot, all rings written in lockstep (§7).

Layout: every array is [num_envs, capacity_per_env, ...]; `replay_add` writes one transition per
robot at the shared write pointer, so total capacity is num_envs * capacity_per_env. All functions
are pure and jittable; donate the state (or carry it through `lax.scan`) and XLA updates it in
place.

Storage: observations (obs and next_obs) are int16 fixed point, q = round(clip(x, -1, 1) * 32767),
read back as q / 32767, so the round-trip error is at most 0.5 / 32767 ~= 1.53e-5 for any value in
[-1, 1] (every observation value is; values outside are clipped to it). Actions and rewards are
float32, `terminated` and `done` are bool. At obs_dim = 61 that is 2 * 61 * 2 + 2 * 4 + 4 + 1 + 1 =
258 bytes per transition (`bytes_per_transition`): 1 000 000 transitions take 258 MB.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from jaxnav.types import Transition

OBS_SCALE = 32767.0
"""int16 fixed-point scale: stored q = round(x * OBS_SCALE) for x in [-1, 1]."""
OBS_MAX_ERROR = 0.5 / OBS_SCALE
"""Largest absolute round-trip error of a stored observation value in [-1, 1]."""


@flax.struct.dataclass
class ReplayState:
    """Per-robot ring buffers sharing one write pointer."""

    obs: jax.Array  # [E, C, D] int16, fixed point (value * 32767)
    action: jax.Array  # [E, C, 2] float32, physical (v m/s, omega rad/s)
    reward: jax.Array  # [E, C] float32 (delayed bonuses added in place)
    next_obs: jax.Array  # [E, C, D] int16, fixed point, pre-reset observation after the action
    terminated: jax.Array  # [E, C] bool, no bootstrap from next_obs
    done: jax.Array  # [E, C] bool, the episode ended here (terminated or truncated)
    ptr: jax.Array  # [] int32, slot the next `replay_add` writes, in [0, C)
    size: jax.Array  # [] int32, filled slots per robot, in [0, C]

    @property
    def num_envs(self) -> int:
        """Number of robots E (static)."""
        return self.reward.shape[0]

    @property
    def capacity_per_env(self) -> int:
        """Slots per robot C (static)."""
        return self.reward.shape[1]

    @property
    def capacity(self) -> int:
        """Total transitions the buffer holds when full, E * C (static)."""
        return self.reward.shape[0] * self.reward.shape[1]


def bytes_per_transition(obs_dim: int) -> int:
    """Bytes the buffer stores per transition for observations of length `obs_dim`."""
    return 2 * obs_dim * 2 + 2 * 4 + 4 + 1 + 1


def quantise_obs(x: jax.Array) -> jax.Array:
    """Float observations in [-1, 1] -> int16 fixed point (out-of-range values are clipped)."""
    return jnp.round(jnp.clip(x, -1.0, 1.0) * OBS_SCALE).astype(jnp.int16)


def dequantise_obs(q: jax.Array) -> jax.Array:
    """int16 fixed point -> float32 observations in [-1, 1]."""
    return q.astype(jnp.float32) / OBS_SCALE


def replay_init(num_envs: int, capacity_per_env: int, obs_dim: int) -> ReplayState:
    """An empty buffer for `num_envs` robots with `capacity_per_env` slots each."""
    if num_envs < 1 or capacity_per_env < 1 or obs_dim < 1:
        raise ValueError(
            "num_envs, capacity_per_env and obs_dim must be >= 1, got "
            f"{num_envs}, {capacity_per_env}, {obs_dim}"
        )
    e, c = num_envs, capacity_per_env
    return ReplayState(
        obs=jnp.zeros((e, c, obs_dim), jnp.int16),
        action=jnp.zeros((e, c, 2), jnp.float32),
        reward=jnp.zeros((e, c), jnp.float32),
        next_obs=jnp.zeros((e, c, obs_dim), jnp.int16),
        terminated=jnp.zeros((e, c), jnp.bool_),
        done=jnp.zeros((e, c), jnp.bool_),
        ptr=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
    )


def replay_add(
    state: ReplayState,
    obs: jax.Array,
    action: jax.Array,
    reward: jax.Array,
    next_obs: jax.Array,
    terminated: jax.Array,
    done: jax.Array,
) -> ReplayState:
    """Write one transition per robot (inputs [E, ...]) at the shared write pointer."""
    p = state.ptr

    def put(buf: jax.Array, x: jax.Array) -> jax.Array:
        """Write x [E, ...] into column p of buf [E, C, ...]."""
        return jax.lax.dynamic_update_index_in_dim(buf, x.astype(buf.dtype), p, axis=1)

    return state.replace(
        obs=put(state.obs, quantise_obs(obs)),
        action=put(state.action, action),
        reward=put(state.reward, reward),
        next_obs=put(state.next_obs, quantise_obs(next_obs)),
        terminated=put(state.terminated, terminated.astype(jnp.bool_)),
        done=put(state.done, done.astype(jnp.bool_)),
        ptr=(p + 1) % state.capacity_per_env,
        size=jnp.minimum(state.size + 1, state.capacity_per_env),
    )


def replay_sample(state: ReplayState, key: jax.Array, batch_size: int) -> Transition:
    """`batch_size` transitions drawn uniformly (with replacement) from the filled slots.

    Needs at least one `replay_add` first (an empty buffer returns zeros).
    """
    k_env, k_slot = jax.random.split(key)
    env = jax.random.randint(k_env, (batch_size,), 0, state.num_envs)
    # Every robot has the same filled slots [0, size) (the ring fills in order before wrapping).
    slot = jax.random.randint(k_slot, (batch_size,), 0, jnp.maximum(state.size, 1))
    return Transition(
        obs=dequantise_obs(state.obs[env, slot]),
        action=state.action[env, slot],
        reward=state.reward[env, slot],
        next_obs=dequantise_obs(state.next_obs[env, slot]),
        terminated=state.terminated[env, slot].astype(jnp.float32),
    )


def replay_add_delayed_reward(
    state: ReplayState, bonus: jax.Array, horizon: int = 10
) -> ReplayState:
    """Spread each robot's terminal reward back over the episode's last `horizon` transitions.

    For robot e with bonus R_e != 0 (the terminal reward of the episode that ended at its newest
    transition), adds R_e / (i + 1) to the stored reward of its i-th previous transition, i = 1..
    horizon, stopping at the episode start (a stored `done` belongs to the previous episode) and at
    the oldest filled slot. Robots with zero bonus are untouched. Call it right after `replay_add`.
    """
    c = state.capacity_per_env
    i = jnp.arange(1, horizon + 1, dtype=jnp.int32)  # [H]
    slots = (state.ptr - 1 - i) % c  # [H], i-th previous slot (shared by all robots)
    filled = i < state.size  # [H], the newest transition is at offset 0
    same_episode = jnp.cumprod(~state.done[:, slots], axis=1).astype(jnp.bool_)  # [E, H]
    mask = same_episode & filled[None] & (bonus != 0)[:, None]
    delta = jnp.where(mask, bonus[:, None] / (i + 1.0)[None], 0.0)  # [E, H]
    # Scatter-add: duplicate slots (horizon >= C) carry zero deltas, so the sum is still exact.
    return state.replace(reward=state.reward.at[:, slots].add(delta.astype(state.reward.dtype)))
