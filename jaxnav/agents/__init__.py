"""Learners: SAC and TD3 behind one interface of pure functions (`make_agent(cfg) -> Agent`)."""

from jaxnav.agents.base import (
    ALGOS,
    Agent,
    AgentConfig,
    AgentState,
    Transition,
    make_agent,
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

__all__ = [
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
