"""Reward strategies (§6 of docs/paper.md, Table 2 of Miranda et al.), looked up by name.

Every strategy maps one step's `RewardInputs` to a float32 reward with pure `jnp` code (no Python
branching on traced values), so it jits and vmaps; fields may also carry leading batch dimensions.
Notation: d = distance to the goal after the move, l̂ = normalised ranges (684), l̂₅₇ = the 57 group
minima, v and ω = the commanded (clipped) action, l_min = min(l̂₅₇) · max_range in metres.

| name        | success | collision | timeout         | otherwise                                 |
|-------------|---------|-----------|-----------------|-------------------------------------------|
| ours        | +100    | -200      | -200 (terminal) | G/d + min(l̂[336:348]) + v - |ω|           |
| cimurs      | +80     | -100      | truncation      | v - |ω|                                   |
| cimurs_code | +80     | -100      | truncation      | ½v - ½|ω| - ½·max(0, 1 - l_min)           |
| hu          | +40     | -1        | truncation      | c_d(d_prev - d) + r_sc - 1[l_min < 2·rad] |
|             |         |           |                 |   - 1[|ω| > 0.8] - 1[v < 0.2·v_max]       |
| grando      | +100    | -10       | truncation      | 0                                         |

Sources:
- `ours`: Miranda, Neto, Freitas, Mozelli, "Generalization in Deep Reinforcement Learning for
  Robotic Navigation by Reward Shaping", Eqs. for r, r_Gd, r_l, r_v; constants r_a = 100,
  r_c = r_t = -200, l_1 = 336, l_2 = 348 from its experimental section.
- `cimurs`: Cimurs, Suh, Lee, TD3 goal-driven exploration (cited as cimurs2021goal); 80 / -100 from
  Table 2 of Miranda et al.; the paper form v - |ω| (confirmed by the author in his repository's
  issue #2).
- `cimurs_code`: the same author's code of that time, ½v - ½|ω| - ½·max(0, 1 - l_min), l_min in
  metres.
- `hu`: Hu et al., Voronoi-based multi-robot exploration with DDPG (cited as hu2020voronoi);
  r_a = 40 and r_cp = r_cpo = r_av = r_lv = -1 from Table 2 of Miranda et al.; the penalty
  conditions from the authors' code (the weakest-sourced strategy, see §6);
  r_sc = mean(l̂₅₇) - 1 ∈ [-1, 0]; c_d = 40 per metre is our choice (§6).
- `grando`: Grando et al., DDPG mapless navigation of a hybrid aerial-underwater vehicle (cited as
  grando2021deep): sparse, +100 arrival, -10 collision, 0 otherwise.

Precedence when several flags are set: collision, then success, then timeout, then otherwise (the
paper's equation lists success first; the simulator never sets both, so only the order of the
definition differs). Every strategy names its arrival and collision values `r_arrive` and
`r_collision` (the papers' r_a, and r_c or hu's r_cp); `ours` adds `r_timeout` (r_t).
Quantities of the robot and sensor that a strategy uses (`radius`, `v_max`, `max_range`) are not
constants of the reward: they come from the `EnvConfig` passed to `get_reward` (`env_fields`).
"Truncation" means the timeout step is not terminal (the learner bootstraps) and pays the
"otherwise" reward; each strategy carries this as `timeout_is_terminal`. Users add their own with
`register_reward`.
"""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

RewardFn = Callable[["RewardInputs", Mapping[str, Any]], jax.Array]

D_EPS = 1e-6
"""Floor in metres for d in `ours`' G/d: a guard only, as success (d <= 0.5 m) takes precedence."""


@struct.dataclass
class RewardInputs:
    """Everything a reward may depend on, for one robot (leading batch dimensions allowed)."""

    distance: jax.Array  # [] float32, metres: distance to the goal after the move (d)
    prev_distance: jax.Array  # [] float32, metres: distance to the goal before the move (d_prev)
    gain: jax.Array  # [] float32, cells: number of newly known cells this step (G)
    ranges_norm: jax.Array  # [684] float32, unitless in [0, 1]: ranges / max_range (l̂)
    lidar_min: jax.Array  # [57] float32, unitless in [0, 1]: min of each 12 consecutive beams of l̂
    v: jax.Array  # [] float32, m/s: commanded linear velocity (clipped)
    omega: jax.Array  # [] float32, rad/s: commanded angular velocity (clipped)
    collided: jax.Array  # [] bool: the disc hit an obstacle or left the map during the move
    reached: jax.Array  # [] bool: distance <= goal radius
    timed_out: jax.Array  # [] bool: the step limit was reached without collision or success


def outcome_reward(
    inputs: RewardInputs,
    otherwise: jax.Array,
    *,
    r_arrive: Any,
    r_collision: Any,
    r_timeout: Any = None,
) -> jax.Array:
    """Select collision, success, terminal-timeout (if `r_timeout` is given) or `otherwise`."""
    reward = jnp.asarray(otherwise, jnp.float32)
    if r_timeout is not None:
        reward = jnp.where(jnp.asarray(inputs.timed_out, bool), r_timeout, reward)
    reward = jnp.where(jnp.asarray(inputs.reached, bool), r_arrive, reward)
    reward = jnp.where(jnp.asarray(inputs.collided, bool), r_collision, reward)
    return reward.astype(jnp.float32)


def _freeze(constants: Mapping[str, Any] | None) -> Mapping[str, Any]:
    """Read-only copy of a constants mapping."""
    return MappingProxyType(dict(constants or {}))


@dataclasses.dataclass(frozen=True, eq=False)
class RewardStrategy:
    """A named reward: `strategy(inputs) -> float32 reward`, plus its timeout semantics."""

    name: str
    """Registered name."""
    fn: RewardFn = dataclasses.field(repr=False)
    """`fn(inputs, constants) -> reward`, pure jnp."""
    constants: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Read-only constants passed to `fn` (Python numbers, baked in at trace time)."""
    timeout_is_terminal: bool = False
    """True: a timeout ends the episode (no bootstrap); False: it is a truncation."""

    def __post_init__(self) -> None:
        """Freeze the constants."""
        object.__setattr__(self, "constants", _freeze(self.constants))

    def __call__(self, inputs: RewardInputs) -> jax.Array:
        """Reward for one step (or a batch of steps), float32."""
        return jnp.asarray(self.fn(inputs, self.constants), jnp.float32)

    def with_constants(self, **overrides: Any) -> RewardStrategy:
        """A copy with some constants replaced (names must already exist)."""
        merged = _merge_constants(self.name, self.constants, overrides)
        return dataclasses.replace(self, constants=merged)

    def _key(self) -> tuple:
        """Identity used for equality and hashing."""
        return (self.name, self.fn, self.timeout_is_terminal, tuple(sorted(self.constants.items())))

    def __eq__(self, other: object) -> bool:
        """Equal when name, fn, timeout semantics and constants agree."""
        if not isinstance(other, RewardStrategy):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        """Hashable (usable as a static jit argument) when the constants are."""
        return hash(self._key())


@dataclasses.dataclass(frozen=True)
class _Entry:
    """A registry entry."""

    fn: RewardFn
    timeout_is_terminal: bool
    constants: Mapping[str, Any]
    env_fields: tuple[str, ...] = ()


_REGISTRY: dict[str, _Entry] = {}


def _coerce(name: str, key: str, default: Any, value: Any) -> Any:
    """Cast an override to its default's kind (int stays int: used as a static index)."""
    if isinstance(default, bool) or isinstance(value, bool):
        return value
    if isinstance(default, numbers.Integral) and isinstance(value, numbers.Real):
        if value != int(value):
            raise ValueError(f"reward {name!r}: constant {key!r} must be an integer, got {value!r}")
        return int(value)
    if isinstance(default, numbers.Real) and isinstance(value, numbers.Real):
        return float(value)
    return value


def _merge_constants(
    name: str, defaults: Mapping[str, Any], overrides: Mapping[str, Any]
) -> dict[str, Any]:
    """Defaults updated by overrides; unknown names raise ValueError."""
    merged = dict(defaults)
    for key, value in overrides.items():
        if key not in defaults:
            valid = ", ".join(sorted(defaults)) or "(none)"
            raise ValueError(f"reward {name!r} has no constant {key!r}; valid constants: {valid}")
        merged[key] = _coerce(name, key, defaults[key], value)
    return merged


def register_reward(
    name: str,
    fn: RewardFn,
    *,
    timeout_is_terminal: bool,
    constants: Mapping[str, Any] | None = None,
    env_fields: tuple[str, ...] = (),
    overwrite: bool = False,
) -> RewardStrategy:
    """Register `fn(inputs, constants) -> reward` as `name`; returns it with default constants.

    `env_fields`: names of `EnvConfig` fields (e.g. `radius`, `v_max`, `max_range`) that `fn`
    reads from its constants mapping; `get_reward` fills them from the env config.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"reward name must be a non-empty string, got {name!r}")
    if not callable(fn):
        raise TypeError(f"reward {name!r}: fn must be callable, got {type(fn).__name__}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(
            f"reward {name!r} is already registered; pass overwrite=True to replace it"
        )
    for key in constants or {}:
        if not isinstance(key, str):
            raise ValueError(f"reward {name!r}: constant names must be strings, got {key!r}")
    from jaxnav.config import EnvConfig

    env_names = {f.name for f in dataclasses.fields(EnvConfig)}
    for key in env_fields:
        if key not in env_names or key in (constants or {}):
            raise ValueError(
                f"reward {name!r}: env field {key!r} must be an EnvConfig field and not also a "
                "constant"
            )
    _REGISTRY[name] = _Entry(fn, bool(timeout_is_terminal), _freeze(constants), tuple(env_fields))
    return get_reward(name)


def available_rewards() -> tuple[str, ...]:
    """Registered reward names, in registration order."""
    return tuple(_REGISTRY)


def get_reward(name: str, env: Any = None, **constants: Any) -> RewardStrategy:
    """The strategy registered as `name`, with some of its constants overridden.

    `env`: the `EnvConfig` whose robot and sensor quantities (the strategy's `env_fields`, such
    as the radius) the reward uses; default `EnvConfig()`.
    """
    if name not in _REGISTRY:
        raise ValueError(
            f"unknown reward {name!r}; registered rewards: {', '.join(available_rewards())}"
        )
    entry = _REGISTRY[name]
    from_env = sorted(set(constants) & set(entry.env_fields))
    if from_env:
        raise ValueError(
            f"reward {name!r}: {', '.join(from_env)} come from the env config, not the reward's "
            f"constants; set them there (e.g. --env.{from_env[0].replace('_', '-')})"
        )
    merged = _merge_constants(name, entry.constants, constants)
    if entry.env_fields:
        from jaxnav.config import EnvConfig

        env = env if env is not None else EnvConfig()
        merged.update((k, float(getattr(env, k))) for k in entry.env_fields)
    return RewardStrategy(name, entry.fn, merged, entry.timeout_is_terminal)


# ---------------------------------------------------------------------------------------------
# Built-in strategies (§6).


def _speed_term(inputs: RewardInputs) -> jax.Array:
    """v - |ω|."""
    return inputs.v - jnp.abs(inputs.omega)


def _lidar_min_m(inputs: RewardInputs, max_range: Any) -> jax.Array:
    """Smallest range in metres, from the 57 normalised group minima."""
    return jnp.min(jnp.asarray(inputs.lidar_min), axis=-1) * max_range


def _ours(inputs: RewardInputs, c: Mapping[str, Any]) -> jax.Array:
    """Miranda et al.: G/d + min(front l̂) + v - |ω|; terminal timeout."""
    d = jnp.maximum(inputs.distance, D_EPS)
    ranges = jnp.asarray(inputs.ranges_norm)
    front = jnp.min(ranges[..., c["front_start"] : c["front_end"]], axis=-1)
    otherwise = inputs.gain / d + front + _speed_term(inputs)
    return outcome_reward(
        inputs,
        otherwise,
        r_arrive=c["r_arrive"],
        r_collision=c["r_collision"],
        r_timeout=c["r_timeout"],
    )


def _cimurs(inputs: RewardInputs, c: Mapping[str, Any]) -> jax.Array:
    """Cimurs et al. (paper form): v - |ω|; timeout is a truncation."""
    return outcome_reward(
        inputs, _speed_term(inputs), r_arrive=c["r_arrive"], r_collision=c["r_collision"]
    )


def _cimurs_code(inputs: RewardInputs, c: Mapping[str, Any]) -> jax.Array:
    """Cimurs et al. (code form): ½v - ½|ω| - ½·max(0, 1 - l_min[m]); truncation."""
    l_min = _lidar_min_m(inputs, c["max_range"])
    otherwise = (
        c["c_v"] * inputs.v
        - c["c_omega"] * jnp.abs(inputs.omega)
        - c["c_obstacle"] * jnp.maximum(0.0, c["obstacle_margin"] - l_min)
    )
    return outcome_reward(inputs, otherwise, r_arrive=c["r_arrive"], r_collision=c["r_collision"])


def _hu(inputs: RewardInputs, c: Mapping[str, Any]) -> jax.Array:
    """Hu et al.: progress + clearance + near-obstacle, turn and low-speed penalties; truncation."""
    l_min = _lidar_min_m(inputs, c["max_range"])
    r_sc = jnp.mean(jnp.asarray(inputs.lidar_min), axis=-1) - 1.0
    near = (l_min < 2.0 * c["radius"]).astype(jnp.float32)
    turning = (jnp.abs(inputs.omega) > c["w_turn"]).astype(jnp.float32)
    slow = (inputs.v < c["v_low_frac"] * c["v_max"]).astype(jnp.float32)
    otherwise = (
        c["c_d"] * (inputs.prev_distance - inputs.distance)
        + r_sc
        + c["r_cpo"] * near
        + c["r_av"] * turning
        + c["r_lv"] * slow
    )
    return outcome_reward(inputs, otherwise, r_arrive=c["r_arrive"], r_collision=c["r_collision"])


def _grando(inputs: RewardInputs, c: Mapping[str, Any]) -> jax.Array:
    """Grando et al.: sparse, 0 otherwise; truncation."""
    otherwise = jnp.zeros_like(jnp.asarray(inputs.distance, jnp.float32))
    return outcome_reward(inputs, otherwise, r_arrive=c["r_arrive"], r_collision=c["r_collision"])


register_reward(
    "ours",
    _ours,
    timeout_is_terminal=True,
    constants={
        "r_arrive": 100.0,  # r_a
        "r_collision": -200.0,  # r_c
        "r_timeout": -200.0,  # r_t
        "front_start": 336,  # l_1, first front beam index (inclusive)
        "front_end": 348,  # l_2, end front beam index (exclusive): beams 336..347
    },
)
register_reward(
    "cimurs",
    _cimurs,
    timeout_is_terminal=False,
    constants={"r_arrive": 80.0, "r_collision": -100.0},
)
register_reward(
    "cimurs_code",
    _cimurs_code,
    timeout_is_terminal=False,
    constants={
        "r_arrive": 80.0,
        "r_collision": -100.0,
        "c_v": 0.5,  # weight of v
        "c_omega": 0.5,  # weight of |ω|
        "c_obstacle": 0.5,  # weight of the obstacle term
        "obstacle_margin": 1.0,  # metres: obstacle term is max(0, margin - l_min)
    },
    env_fields=("max_range",),  # metres, converts lidar_min to metres
)
register_reward(
    "hu",
    _hu,
    timeout_is_terminal=False,
    constants={
        "r_arrive": 40.0,  # r_a
        "r_collision": -1.0,  # r_cp
        "c_d": 40.0,  # per metre of progress
        "r_cpo": -1.0,  # near-obstacle penalty: l_min < 2·radius
        "r_av": -1.0,  # turn-rate penalty: |ω| > w_turn
        "r_lv": -1.0,  # low-speed penalty: v < v_low_frac·v_max
        "w_turn": 0.8,  # rad/s
        "v_low_frac": 0.2,
    },
    env_fields=("radius", "v_max", "max_range"),  # metres, m/s, metres
)
register_reward(
    "grando",
    _grando,
    timeout_is_terminal=False,
    constants={"r_arrive": 100.0, "r_collision": -10.0},
)
