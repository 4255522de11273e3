"""End-to-end learning check: a short SAC run clearly beats a random policy on the same pairs."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxnav.agents import AgentConfig
from jaxnav.agents.base import random_actions
from jaxnav.config import EnvConfig
from jaxnav.evaluation import Evaluator
from jaxnav.training import TrainConfig, make_train

MAP = "maps/train_small.yaml"


def test_short_sac_run_beats_random_by_thirty_points() -> None:
    # The progress-based `hu` reward learns fastest on this CPU (README: 100 % in 3.4 min).
    cfg = TrainConfig(
        env=EnvConfig(reward="hu"),
        agent=AgentConfig(hidden=(128, 128), batch_size=128),
        maps=(MAP,),
        num_envs=32,
        buffer_size=200_000,
        warmup_steps=2_000,
        seed=0,
    )
    trainer = make_train(cfg)
    runner = trainer.init(jax.random.PRNGKey(0))
    for _ in range(6):
        runner, _ = trainer.run(runner, 500)

    eval_cfg = dataclasses.replace(cfg.env, max_steps=500)
    learned = Evaluator(trainer.agent.policy, [MAP], eval_cfg, trials=60, seed=1)
    trained = learned(runner.agent.actor_params)["train_small"]["success_rate"]

    def random_policy(obs):
        key = jax.random.PRNGKey(jnp.sum(jnp.abs(obs) * 1e4).astype(jnp.uint32))
        return random_actions(key, obs.shape[0], cfg.env.v_max, cfg.env.w_max)

    baseline = Evaluator(random_policy, [MAP], eval_cfg, trials=60, seed=1)(None)
    random_rate = baseline["train_small"]["success_rate"]
    print(f"trained {trained:.2f} vs random {random_rate:.2f}")
    assert trained >= random_rate + 0.30, (trained, random_rate)
