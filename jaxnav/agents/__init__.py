"""Learners: SAC and TD3 behind one interface of pure functions (`make_agent(cfg, env) -> Agent`).

`ALGORITHMS` is the registry: algorithm name -> builder `(AgentConfig, EnvConfig) -> Agent`. The
shared pieces live in `base` (the `Agent` interface), `networks`, `losses` (the twin-critic loss)
and `gradients` (one optimiser step); `Transition`, `Params` and `AgentState` in `jaxnav.types`.
"""

from __future__ import annotations

from collections.abc import Callable

from jaxnav.agents.base import (
    ALGOS,
    Agent,
    AgentConfig,
    AgentState,
    Transition,
    random_actions,
    td_target,
)
from jaxnav.agents.networks import (
    DeterministicActor,
    DoubleCritic,
    GaussianActor,
    denormalise_action,
    normalise_action,
    squash,
    squash_normalised,
    squashed_log_prob,
)
from jaxnav.agents.sac import SACState, make_sac
from jaxnav.agents.td3 import TD3State, make_td3
from jaxnav.config import EnvConfig

ALGORITHMS: dict[str, Callable[[AgentConfig, EnvConfig], Agent]] = {
    "sac": make_sac,
    "td3": make_td3,
}
"""Algorithm name (`AgentConfig.algo`) -> builder of its `Agent`."""


def make_agent(cfg: AgentConfig, env: EnvConfig | None = None) -> Agent:
    """Build the `Agent` for `cfg.algo`; the action bounds are `env`'s v_max, w_max (default
    `EnvConfig()`). ValueError naming the known algorithms if `cfg.algo` is not one."""
    build = ALGORITHMS.get(cfg.algo)
    if build is None:
        raise ValueError(f"unknown algo {cfg.algo!r}; known algorithms: {sorted(ALGORITHMS)}")
    return build(cfg, EnvConfig() if env is None else env)


__all__ = [
    "ALGORITHMS",
    "ALGOS",
    "Agent",
    "AgentConfig",
    "AgentState",
    "DeterministicActor",
    "DoubleCritic",
    "GaussianActor",
    "SACState",
    "TD3State",
    "Transition",
    "denormalise_action",
    "make_agent",
    "make_sac",
    "make_td3",
    "normalise_action",
    "random_actions",
    "squash",
    "squash_normalised",
    "squashed_log_prob",
    "td_target",
]
