"""Shared agent interface: `AgentConfig`, the `Transition` batch, `Agent` (pure functions).

Actions crossing this interface are PHYSICAL: column 0 is v in m/s within [0, v_max], column 1 is
omega in rad/s within [-w_max, w_max]. Inside the agents actions live in the normalised box
u in [-1, 1]^2 (u0 = 2 v / v_max - 1, u1 = omega / w_max); see `jaxnav.agents.networks`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

ALGOS = ("sac", "td3")

Params = Any
"""A flax variables dict, e.g. `{"params": {...}}`."""

AgentState = Any
"""The algorithm's state: `jaxnav.agents.sac.SACState` or `jaxnav.agents.td3.TD3State`; both have
`actor_params` (the flax variables of the actor) and `step` (gradient updates done)."""


@dataclass(frozen=True)
class AgentConfig:
    """Learner hyper-parameters (SPEC §7, Table 1 of the paper)."""

    algo: str = "sac"
    """Learning algorithm: `sac` (soft actor-critic) or `td3` (twin delayed DDPG)."""
    hidden: tuple[int, ...] = (512, 512, 512)
    """Widths of the dense ReLU layers of the actor and of each critic."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 3e-4
    """Adam learning rate of the twin critics."""
    alpha_lr: float = 3e-4
    """Adam learning rate of SAC's log-temperature (unused by TD3)."""
    batch_size: int = 256
    """Transitions per gradient update (sampled uniformly from the replay buffer)."""
    gamma: float = 0.99
    """Discount factor per control step."""
    tau: float = 0.005
    """Polyak rate of the target networks: target <- tau * online + (1 - tau) * target."""
    init_temperature: float = 1.0
    """SAC: initial entropy temperature alpha (the log-temperature starts at its log)."""
    target_entropy: float = -2.0
    """SAC: target policy entropy in nats, measured in the normalised action box [-1, 1]^2
    (-2 = -dim(A), the usual heuristic for tanh-squashed actions)."""
    log_std_min: float = -5.0
    """SAC: smallest log standard deviation of the Gaussian pre-activation."""
    log_std_max: float = 2.0
    """SAC: largest log standard deviation of the Gaussian pre-activation."""
    exploration_noise: float = 0.1
    """TD3: std of the Gaussian noise `act` adds when not deterministic, in units of the action
    half-range (i.e. in the normalised box [-1, 1]^2; 0.1 is 0.025 m/s and 0.1 rad/s by default)."""
    policy_noise: float = 0.2
    """TD3: std of the target-policy smoothing noise, in units of the action half-range."""
    noise_clip: float = 0.5
    """TD3: the smoothing noise is clipped to [-noise_clip, noise_clip] half-ranges."""
    policy_delay: int = 2
    """TD3: the actor and all targets are updated on every `policy_delay`-th critic update."""
    v_max: float = 0.5
    """Largest linear velocity in m/s (the smallest is 0)."""
    w_max: float = 1.0
    """Largest angular velocity magnitude in rad/s."""

    def __post_init__(self) -> None:
        """Normalise `hidden` to a tuple and validate every field (ValueError names the field)."""
        if not isinstance(self.hidden, tuple):
            object.__setattr__(self, "hidden", tuple(self.hidden))
        errors = []
        if self.algo not in ALGOS:
            errors.append(f"algo must be one of {ALGOS}, got {self.algo!r}")
        if len(self.hidden) == 0 or any(
            not isinstance(h, int) or isinstance(h, bool) or h < 1 for h in self.hidden
        ):
            errors.append(f"hidden must be a non-empty tuple of positive ints, got {self.hidden!r}")
        positive = ("actor_lr critic_lr alpha_lr tau init_temperature v_max w_max").split()
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                errors.append(f"{name} must be a finite number > 0, got {value!r}")
        if not self.tau <= 1:
            errors.append(f"tau must be <= 1, got {self.tau!r}")
        if not 0 <= self.gamma <= 1:
            errors.append(f"gamma must be in [0, 1], got {self.gamma!r}")
        for name in ("exploration_noise", "policy_noise", "noise_clip"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                errors.append(f"{name} must be a finite number >= 0, got {value!r}")
        for name in ("batch_size", "policy_delay"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                errors.append(f"{name} must be an int >= 1, got {value!r}")
        for name in ("target_entropy", "log_std_min", "log_std_max"):
            if not math.isfinite(getattr(self, name)):
                errors.append(f"{name} must be finite, got {getattr(self, name)!r}")
        if not self.log_std_min < self.log_std_max:
            errors.append(
                f"log_std_min ({self.log_std_min!r}) must be < log_std_max ({self.log_std_max!r})"
            )
        if errors:
            raise ValueError("invalid AgentConfig: " + "; ".join(errors))

    def replace(self, **changes: Any) -> AgentConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


class Transition(NamedTuple):
    """A batch of transitions; `terminated` = 1 stops bootstrapping (truncations store 0)."""

    obs: jax.Array  # [B, obs_dim] float32, observation before the action
    action: jax.Array  # [B, 2] float32, physical (v m/s, omega rad/s)
    reward: jax.Array  # [B] float32
    next_obs: jax.Array  # [B, obs_dim] float32, observation after the action (pre-reset)
    terminated: jax.Array  # [B] float32 or bool, 1 = terminal (no bootstrap)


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


def make_agent(cfg: AgentConfig) -> Agent:
    """Build the `Agent` for `cfg.algo`."""
    if cfg.algo == "sac":
        from jaxnav.agents.sac import make_sac

        return make_sac(cfg)
    if cfg.algo == "td3":
        from jaxnav.agents.td3 import make_td3

        return make_td3(cfg)
    raise ValueError(f"algo must be one of {ALGOS}, got {cfg.algo!r}")
