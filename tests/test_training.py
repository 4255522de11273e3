"""The fused training loop: runs under jit for both algorithms, compiles once, seeds matter."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from jaxnav.agents import AgentConfig
from jaxnav.config import EnvConfig
from jaxnav.export import param_checksum
from jaxnav.mapgen import room_with_boxes
from jaxnav.training import TrainConfig, make_train


@pytest.fixture(scope="module")
def room():
    return room_with_boxes(6.0, 6.0, n_boxes=2, seed=3)


def smoke_cfg(algo: str, seed: int = 0) -> TrainConfig:
    return TrainConfig(
        env=EnvConfig(max_steps=50),
        agent=AgentConfig(algo=algo, hidden=(32, 32), batch_size=32),
        num_envs=8,
        buffer_size=2048,
        warmup_steps=64,
        seed=seed,
    )


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_run_learns_finite_and_compiles_once(room, algo: str) -> None:
    trainer = make_train(smoke_cfg(algo), maps=[room])
    runner = trainer.init(jax.random.PRNGKey(0))
    before = param_checksum(runner.agent.actor_params)
    traces, episodes = [], 0
    run = trainer.run

    for _ in range(3):  # three chunks of the same length: one compile
        runner, metrics = run(runner, 20)
        traces.append(run._cache_size())
        episodes += int(metrics["episodes"].sum())
    assert traces == [1, 1, 1]
    assert int(runner.iteration) == 60 and int(runner.env_steps) == 480
    m = jax.device_get(metrics)
    assert m["updated"].all()  # past the 64-transition warm-up
    for name in trainer.loss_names:
        assert np.isfinite(m[name]).all(), name
    for leaf in jax.tree_util.tree_leaves(runner.agent):
        assert np.isfinite(np.asarray(leaf)).all()
    assert param_checksum(runner.agent.actor_params) != before
    assert int(runner.episodes) == episodes > 0
    outcomes = m["successes"].sum() + m["collisions"].sum() + m["timeouts"].sum()
    assert outcomes == m["episodes"].sum()


def test_two_seeds_give_different_parameters_and_one_seed_repeats(room) -> None:
    def train(seed: int) -> str:
        trainer = make_train(smoke_cfg("sac", seed), maps=[room])
        runner = trainer.init(jax.random.PRNGKey(seed))
        runner, _ = trainer.run(runner, 15)
        return param_checksum(runner.agent.actor_params)

    a, b, c = train(1), train(1), train(2)
    assert a == b
    assert a != c


def test_bad_train_config_is_refused_before_compiling() -> None:
    with pytest.raises(ValueError, match="batch_size"):
        TrainConfig(agent=AgentConfig(batch_size=512), buffer_size=256, num_envs=8)
    with pytest.raises(ValueError, match="num_envs"):
        TrainConfig(num_envs=0)
