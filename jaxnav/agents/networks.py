"""Actor and twin critic (flax.linen), the action squashing and its exact log-density.

Action spaces:
- pre-activation z in R^2 (what the actor's heads produce);
- normalised u in [-1, 1]^2: u0 = 2 sigmoid(z0) - 1 = tanh(z0 / 2), u1 = tanh(z1); the critics
  read u, TD3's noise is added in u (so noise is in units of the action half-range);
- physical a = (v, omega): v = v_max sigmoid(z0) = v_max (u0 + 1) / 2, omega = w_max tanh(z1).

SAC log-probabilities are densities of u (the normalised box, the same box a standard tanh-squashed
SAC acts in), so the target entropy -2 = -dim(A) keeps its usual meaning. The density of the
physical action differs by a constant:
log p(a) = log p(u) + `physical_log_prob_offset(v_max, w_max)`.

Parameter names (relied on by the NumPy export): the actor's dense ReLU layers are
`params/torso/hidden_0`, `hidden_1`, ... (each with `kernel` [in, out] and `bias`), then the heads
`params/mean` and `params/log_std` (SAC) or `params/out` (TD3). The twin critic keeps both critics
stacked on a leading axis of size 2 under `params/critics`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

LOG2 = math.log(2.0)


def squash_normalised(z: jax.Array) -> jax.Array:
    """Pre-activation z [..., 2] -> normalised action u [..., 2] in [-1, 1]^2."""
    return jnp.stack([jnp.tanh(0.5 * z[..., 0]), jnp.tanh(z[..., 1])], axis=-1)


def denormalise_action(u: jax.Array, v_max: float, w_max: float) -> jax.Array:
    """Normalised u [..., 2] -> physical (v m/s, omega rad/s), clipped to the bounds."""
    u = jnp.clip(u, -1.0, 1.0)
    return jnp.stack([0.5 * v_max * (u[..., 0] + 1.0), w_max * u[..., 1]], axis=-1)


def normalise_action(action: jax.Array, v_max: float, w_max: float) -> jax.Array:
    """Physical (v m/s, omega rad/s) [..., 2] -> normalised u [..., 2] in [-1, 1]^2 (clipped)."""
    u = jnp.stack([2.0 * action[..., 0] / v_max - 1.0, action[..., 1] / w_max], axis=-1)
    return jnp.clip(u, -1.0, 1.0)


def squash(z: jax.Array, v_max: float, w_max: float) -> jax.Array:
    """Pre-activation z [..., 2] -> physical action (v_max sigmoid(z0), w_max tanh(z1))."""
    v = v_max * jax.nn.sigmoid(z[..., 0])
    w = w_max * jnp.tanh(z[..., 1])
    return jnp.stack([v, w], axis=-1)


def log_det_jacobian(z: jax.Array) -> jax.Array:
    """log |det du/dz| [...] of `squash_normalised`, exact and stable for large |z|."""
    z0, z1 = z[..., 0], z[..., 1]
    # du0/dz0 = 2 sigmoid(z0) (1 - sigmoid(z0)); log sigmoid(z) = -softplus(-z).
    ld0 = LOG2 - jax.nn.softplus(-z0) - jax.nn.softplus(z0)
    # du1/dz1 = 1 - tanh(z1)^2 = 4 / (e^{z} + e^{-z})^2.
    ld1 = 2.0 * (LOG2 - z1 - jax.nn.softplus(-2.0 * z1))
    return ld0 + ld1


def physical_log_prob_offset(v_max: float, w_max: float) -> float:
    """Constant to add to a normalised log-density to get the density of the physical action."""
    return -math.log(0.5 * v_max) - math.log(w_max)


def gaussian_log_prob(z: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Log-density [...] of the diagonal Gaussian N(mean, exp(log_std)^2) at z (summed dims)."""
    x = (z - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * jnp.square(x) - log_std - 0.5 * math.log(2.0 * math.pi), axis=-1)


def squashed_log_prob(z: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Log-density [...] of the normalised action u = squash_normalised(z), z ~ N(mean, std^2)."""
    return gaussian_log_prob(z, mean, log_std) - log_det_jacobian(z)


def sample_squashed(
    key: jax.Array, mean: jax.Array, log_std: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Reparameterised sample: (z [..., 2], u [..., 2] normalised, log p(u) [...])."""
    z = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
    return z, squash_normalised(z), squashed_log_prob(z, mean, log_std)


class MLP(nn.Module):
    """Dense ReLU layers named `hidden_i`."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """x [B, D] -> features [B, hidden[-1]]."""
        for i, width in enumerate(self.hidden):
            x = nn.relu(nn.Dense(width, name=f"hidden_{i}")(x))
        return x


class GaussianActor(nn.Module):
    """SAC actor: obs -> (mean [B, 2], log_std [B, 2]) of the pre-activation z."""

    hidden: Sequence[int]
    log_std_min: float = -5.0
    log_std_max: float = 2.0

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        """obs [B, obs_dim] -> mean, log_std; log_std squashed smoothly into [min, max]."""
        x = MLP(self.hidden, name="torso")(obs)
        mean = nn.Dense(2, name="mean")(x)
        raw = nn.Dense(2, name="log_std")(x)
        span = self.log_std_max - self.log_std_min
        log_std = self.log_std_min + 0.5 * span * (jnp.tanh(raw) + 1.0)
        return mean, log_std


class DeterministicActor(nn.Module):
    """TD3 actor: obs -> pre-activation z [B, 2] (squash it for the action)."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        """obs [B, obs_dim] -> z [B, 2]."""
        return nn.Dense(2, name="out")(MLP(self.hidden, name="torso")(obs))


class Critic(nn.Module):
    """Q(s, u): concat[obs, u] (obs_dim + 2) -> dense ReLU layers -> 1."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs: jax.Array, u: jax.Array) -> jax.Array:
        """obs [B, obs_dim], u [B, 2] normalised -> Q [B]."""
        x = MLP(self.hidden, name="torso")(jnp.concatenate([obs, u], axis=-1))
        return nn.Dense(1, name="out")(x)[..., 0]


class DoubleCritic(nn.Module):
    """`num_critics` independent critics evaluated together (params stacked on axis 0)."""

    hidden: Sequence[int]
    num_critics: int = 2

    @nn.compact
    def __call__(self, obs: jax.Array, u: jax.Array) -> jax.Array:
        """obs [B, obs_dim], u [B, 2] normalised -> Q [num_critics, B].

        The inputs are broadcast to [num_critics, B, ...] before the vmap, so every layer is
        one batched product with the critic axis first. Mapping over unbatched inputs instead
        lets XLA merge the critics' first layers into one [B, 2 * width] product whose output
        it must then transpose to [2, B, width] (forward and backward). Without those
        transposes the whole SAC update ran 1-8 % faster at batch 256 and 0-2.5 % at 1024 in
        five same-process comparisons on a 2-core CPU (BENCHMARKS.md, `learner`, 2026-12-18).
        """
        n = self.num_critics
        stacked = nn.vmap(
            Critic,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=0,
            out_axes=0,
            axis_size=n,
        )
        return stacked(self.hidden, name="critics")(
            jnp.broadcast_to(obs, (n, *obs.shape)), jnp.broadcast_to(u, (n, *u.shape))
        )
