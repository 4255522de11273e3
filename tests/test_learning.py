"""End-to-end learning check: a short SAC run clearly beats a random policy on the same pairs.

It runs in a subprocess with XLA's default optimisation: it executes 3 000 training iterations
and 120 evaluation trials, which the tests' quick-compile flags (conftest) make about 3x
slower to run (158 s against 56 s on the Intel host, 2026-12-22).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

MAP = "maps/train_small.yaml"
ROOT = Path(__file__).resolve().parent.parent


def success_rates() -> dict[str, float]:
    """Train SAC briefly and evaluate it and a random policy on the same 60 trials."""
    import jax
    import jax.numpy as jnp

    from jaxnav.agents import AgentConfig
    from jaxnav.agents.base import random_actions
    from jaxnav.config import EnvConfig
    from jaxnav.evaluation import Evaluator
    from jaxnav.training import TrainConfig, make_train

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
    return {"trained": trained, "random": baseline["train_small"]["success_rate"]}


def test_short_sac_run_beats_random_by_thirty_points() -> None:
    from jaxnav.experiments.runner import FAST_COMPILE_FLAGS

    env = dict(os.environ)  # the tests' compilation cache, without the quick-compile flags
    flags = [f for f in env.get("XLA_FLAGS", "").split() if f not in FAST_COMPILE_FLAGS]
    env["XLA_FLAGS"] = " ".join(flags)
    proc = subprocess.run(
        [sys.executable, __file__],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    rates = json.loads(proc.stdout.strip().splitlines()[-1])
    print(f"trained {rates['trained']:.2f} vs random {rates['random']:.2f}")
    assert rates["trained"] >= rates["random"] + 0.30, rates


if __name__ == "__main__":
    print(json.dumps(success_rates()))
