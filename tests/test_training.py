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


@pytest.mark.parametrize("schedule", ["global", "cycle"])
def test_batch_schedules_redraw_every_block_of_the_batchs_episodes(schedule: str) -> None:
    """Under the `global` and `cycle` schedules every robot starts its next episode on the map
    chosen when the batch's episode count last crossed a multiple of `map_switch_episodes`
    (under `cycle`, the next map of the bank each time), and the per-map episode counts add up
    to the episodes."""
    from jaxnav.config import PRESETS
    from jaxnav.run.logs import map_columns, summarise_chunk

    maps = [room_with_boxes(6.0, 6.0, n_boxes=2, seed=s) for s in (3, 4, 5)]
    cfg = smoke_cfg("sac").replace(
        env=EnvConfig(max_steps=20, map_schedule=schedule, map_switch_episodes=6)
    )
    trainer = make_train(cfg, maps=maps)
    runner = trainer.init(jax.random.PRNGKey(0))
    runner, metrics = trainer.run(runner, 120)
    m = jax.device_get(metrics)
    per_map = m["map_episodes"]  # [iterations, maps]
    assert per_map.shape == (120, 3)
    np.testing.assert_array_equal(per_map.sum(axis=1), m["episodes"])
    assert int(runner.episodes) >= 5 * 6  # several blocks, so several draws
    assert (per_map.sum(axis=0) > 0).sum() >= 2  # more than one map was drawn
    # Between block boundaries the map for new episodes does not change.
    total = np.cumsum(m["episodes"])
    block = total // 6
    same_block = block[1:] == block[:-1]
    assert (m["next_map"][1:][same_block] == m["next_map"][:-1][same_block]).all()
    if schedule == "cycle":  # each crossing moves to the next map; every map gets its turn
        moved = m["next_map"][1:][~same_block]
        np.testing.assert_array_equal(moved, (m["next_map"][:-1][~same_block] + 1) % 3)
        assert (per_map.sum(axis=0) > 0).all()
    names = tuple(x.name for x in maps)  # all "room": the columns get the map's index
    assert map_columns(names) == ["episodes_room_0", "episodes_room_1", "episodes_room_2"]
    row = summarise_chunk(m, trainer.loss_names, runner, names)
    assert sum(row[c] for c in map_columns(names)) == int(runner.episodes)
    assert row["next_map"] in names
    for name in ("default", "gpu", "paper"):
        assert PRESETS[name].train.env.map_schedule == "global", name


def test_the_summary_counts_redraws_in_the_schedules_unit() -> None:
    from jaxnav.run.loop import map_schedule_summary

    def summary(**env):
        return map_schedule_summary(smoke_cfg("sac").replace(env=EnvConfig(**env)), 1234, 90_000)

    assert summary(map_schedule="global", map_switch_episodes=500) == {
        "schedule": "global",
        "switch_episodes": 500,
        "redraws": 2,
    }
    assert summary(map_schedule="cycle", map_switch_steps=20_000) == {
        "schedule": "cycle",
        "switch_steps": 20_000,
        "redraws": 4,
    }
    assert "redraws" not in summary(map_schedule="per-robot")


def test_seed_batch_matches_each_seed_trained_alone(room) -> None:
    """`make_train(num_seeds=K)`: seed k of the batch is the run `init(PRNGKey(k))` alone makes,
    bit for bit until the first gradient update (env, replay, exploration), then within float32
    rounding (XLA's batched matmuls sum in another order; the drift grows slowly with training:
    after 20 updates up to 2e-4 under the tests' fast-compile flags, on weights of 0.09 and 2.9
    in two runs; another seed's weights differ by the init scale, about 0.1)."""
    cfg = smoke_cfg("sac").replace(warmup_steps=160)  # 20 iterations of 8 robots
    alone = make_train(cfg, maps=[room])
    batch = make_train(cfg, maps=[room], num_seeds=2)
    keys = jax.numpy.stack([jax.random.PRNGKey(s) for s in (4, 5)])
    runners, metrics = batch.run(batch.init(keys), 20)
    assert batch.run._cache_size() == 1 and metrics["episodes"].shape == (2, 20)
    runners, later = batch.run(runners, 20)
    for k, seed in enumerate((4, 5)):
        runner, m = alone.run(alone.init(jax.random.PRNGKey(seed)), 20)
        for name in ("episodes", "successes", "collisions", "return_sum"):
            np.testing.assert_array_equal(m[name], metrics[name][k], err_msg=name)
        mine = jax.tree_util.tree_map(lambda x, k=k: x[k], runners.agent)
        runner, m = alone.run(runner, 20)
        assert int(m["updated"].sum()) == 20
        np.testing.assert_array_equal(m["episodes"], later["episodes"][k])
        for a, b in zip(
            jax.tree_util.tree_leaves(mine), jax.tree_util.tree_leaves(runner.agent), strict=True
        ):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-3)
    with pytest.raises(ValueError, match="num_seeds"):
        make_train(cfg, maps=[room], num_seeds=0)
