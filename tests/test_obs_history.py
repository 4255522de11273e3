"""`EnvConfig.obs_history`: a memory for the actor by stacked past observations, the same in the
simulator, the NumPy `ObservationStack`, the exported actor and the robot `Controller`."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.agents import AgentConfig
from jaxnav.config import ConfigError, EnvConfig
from jaxnav.deploy import Controller, Scan
from jaxnav.env import make_env
from jaxnav.export import export_actor, exported_env_config
from jaxnav.mapgen import room_with_boxes
from jaxnav.policy_numpy import NumpyPolicy, ObservationSpec, ObservationStack, PolicyFileError
from jaxnav.training import TrainConfig, make_train

HISTORY, STRIDE = 3, 2
CFG = EnvConfig(obs_history=HISTORY, history_stride=STRIDE, max_steps=6)
N = 8
"""Robots per batch in the simulator test."""


@pytest.fixture(scope="module")
def room():
    return room_with_boxes(6.0, 6.0, n_boxes=2, seed=3)


def test_the_config_sizes_the_input_and_refuses_an_empty_history() -> None:
    assert CFG.frame_dim == 61 and CFG.obs_dim == 3 * 61 and CFG.history_steps == 4
    assert EnvConfig().obs_dim == 61 and EnvConfig().history_steps == 0
    for bad in ({"obs_history": 0}, {"history_stride": 0}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            EnvConfig(**bad)


def test_without_a_history_states_have_no_history_leaf(room) -> None:
    env, params = make_env([room], EnvConfig(max_steps=6))
    _, state = jax.eval_shape(lambda k: env.batch_reset(k, params, 2), jax.random.PRNGKey(0))
    assert state.history is None


def test_the_simulator_stacks_as_the_numpy_stack_does_across_resets(room) -> None:
    """Every robot's input (and its terminal `final_obs`) equals an `ObservationStack` fed the
    robot's own observations, restarted at each of its episodes."""
    env, params = make_env([room], CFG)
    reset = jax.jit(lambda key: env.batch_reset(key, params, N))
    step = jax.jit(lambda key, state, actions: env.batch_step(key, state, actions, params))
    spec = ObservationSpec.default()
    spec = ObservationSpec(**{**spec.__dict__, "obs_history": HISTORY, "history_stride": STRIDE})
    stacks = [ObservationStack(spec) for _ in range(N)]
    key = jax.random.PRNGKey(4)
    obs, state = reset(key)
    obs = np.asarray(obs)
    assert obs.shape == (N, CFG.obs_dim)
    for i in range(N):
        np.testing.assert_array_equal(stacks[i].push(obs[i, : CFG.frame_dim]), obs[i])
    resets = 0
    for t in range(15):
        key, k_act, k_step = jax.random.split(key, 3)
        actions = jax.random.uniform(k_act, (N, 2), minval=jnp.array([0.0, -1.0]), maxval=0.5)
        obs, state, _, _, _, info = step(k_step, state, actions)
        obs, final = np.asarray(obs), np.asarray(info["final_obs"])
        done = np.asarray(info["success"] | info["collision"] | info["timeout"])
        for i in range(N):
            want_final = stacks[i].stacked(final[i, : CFG.frame_dim])
            np.testing.assert_allclose(final[i], want_final, atol=1e-6, err_msg=f"t={t} i={i}")
            if done[i]:
                stacks[i].reset()
                resets += 1
            np.testing.assert_allclose(
                stacks[i].push(obs[i, : CFG.frame_dim]), obs[i], atol=1e-6, err_msg=f"t={t} i={i}"
            )
    assert resets >= N  # max_steps = 6: every robot restarted at least twice in 15 steps
    assert state.history.shape == (N, CFG.history_steps, CFG.frame_dim)


def test_the_stack_repeats_the_first_observation_then_spaces_by_stride() -> None:
    spec = ObservationSpec(**{**ObservationSpec.default().__dict__, "obs_history": 3})
    spec = ObservationSpec(**{**spec.__dict__, "history_stride": 2})
    stack = ObservationStack(spec)
    frames = [np.full(spec.frame_dim, k, np.float32) for k in range(6)]
    firsts = [stack.push(f)[:: spec.frame_dim] for f in frames]
    assert [list(x) for x in firsts] == [
        [0, 0, 0],
        [1, 0, 0],
        [2, 0, 0],
        [3, 1, 0],
        [4, 2, 0],
        [5, 3, 1],
    ]
    assert list(stack.stacked(frames[0])[:: spec.frame_dim]) == [0, 4, 2]  # nothing stored
    stack.reset()
    assert list(stack.push(frames[5])[:: spec.frame_dim]) == [5, 5, 5]
    with pytest.raises(ValueError, match="shape"):
        stack.push(np.zeros(spec.obs_dim))


@pytest.fixture(scope="module")
def trained(room, tmp_path_factory):
    """A few SAC iterations with a 2-observation input, exported: (trainer, runner, path)."""
    cfg = TrainConfig(
        env=EnvConfig(obs_history=2, history_stride=3, max_steps=50),
        agent=AgentConfig(algo="sac", hidden=(32, 32), batch_size=32),
        num_envs=8,
        buffer_size=2048,
        warmup_steps=64,
    )
    trainer = make_train(cfg, maps=[room])
    runner, metrics = trainer.run(trainer.init(jax.random.PRNGKey(0)), 12)
    assert np.asarray(metrics["updated"]).any()
    for leaf in jax.tree_util.tree_leaves(runner.agent):
        assert np.isfinite(np.asarray(leaf)).all()
    path = tmp_path_factory.mktemp("history") / "actor.npz"
    export_actor(runner.agent.actor_params, cfg.agent, cfg.env, path)
    return trainer, runner, path


def test_an_exported_actor_keeps_its_history_and_acts_like_jax(trained) -> None:
    trainer, runner, path = trained
    policy = NumpyPolicy.load(path)
    assert (policy.spec.obs_history, policy.spec.history_stride) == (2, 3)
    assert policy.obs_dim == policy.spec.obs_dim == 2 * 61
    cfg = exported_env_config(policy, max_steps=100)
    assert (cfg.obs_history, cfg.history_stride) == (2, 3)
    obs = np.asarray(runner.obs[0])
    assert obs.shape == (2 * 61,) and not np.array_equal(obs[:61], obs[61:])
    jax_action = trainer.agent.policy(runner.agent.actor_params, jnp.asarray(obs)[None])[0]
    np.testing.assert_allclose(policy(obs), np.asarray(jax_action), rtol=1e-4, atol=1e-5)


def test_a_file_without_history_keys_reads_as_one_and_a_bad_one_is_named(trained, tmp_path) -> None:
    _, _, path = trained
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    bad = tmp_path / "bad.npz"
    np.savez(bad, **{**arrays, "obs_history": np.asarray(0, np.int64)})
    with pytest.raises(PolicyFileError, match="obs_history"):
        NumpyPolicy.load(bad)
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, **{k: v for k, v in arrays.items() if k != "obs_history"})
    with pytest.raises(PolicyFileError, match=r"obs_history \(1\)"):
        NumpyPolicy.load(wrong)  # 122 inputs cannot be one 61-value observation


def test_the_controller_records_its_commands_and_forgets_at_a_new_goal(trained) -> None:
    _, _, path = trained
    controller = Controller.load(path)
    spec = controller.policy.spec
    fov = math.radians(270.0)
    ranges = np.linspace(1.0, 6.0, 684).astype(np.float32)
    scan = lambda k: Scan(np.roll(ranges, 40 * k), -fov / 2, fov / 683, 0.05, 30.0)
    pose, goal = (0.0, 0.0, 0.0), (3.0, 1.0)
    reference = ObservationStack(spec)
    peek = controller.observation(scan(0), pose, (0.1, 0.0), goal)
    again = controller.observation(scan(0), pose, (0.1, 0.0), goal)
    np.testing.assert_array_equal(peek, again)  # observation() records nothing
    for k in range(5):
        want = reference.push(controller.observation(scan(k), pose, (0.1, 0.0), goal)[:61])
        np.testing.assert_array_equal(controller.observation(scan(k), pose, (0.1, 0.0), goal), want)
        controller.command(scan(k), pose, (0.1, 0.0), goal)
    assert not np.array_equal(want[:61], want[61:])  # the past differs from the present
    fresh = controller.observation(scan(9), pose, (0.1, 0.0), (5.0, 5.0))
    np.testing.assert_array_equal(fresh[:61], fresh[61:])  # a new goal: no past yet
    controller.reset()
    np.testing.assert_array_equal(*np.split(controller.observation(scan(2), pose, None, goal), 2))


def test_a_waypoint_steers_without_starting_a_new_episode(trained) -> None:
    """A planner's waypoint changes every call; the memory follows the goal, and the policy
    sees the waypoint (as `eval.py --guide-lookahead` evaluates)."""
    _, _, path = trained
    controller = Controller.load(path)
    fov = math.radians(270.0)
    scan = Scan(np.linspace(1.0, 6.0, 684).astype(np.float32), -fov / 2, fov / 683, 0.05, 30.0)
    pose, goal = (0.0, 0.0, 0.0), (8.0, 1.0)
    reference = ObservationStack(controller.policy.spec)
    for k in range(5):
        waypoint = (1.0, 0.5 * k - 1.0)
        frame = controller.observation(scan, pose, (0.1, 0.0), waypoint)[:61]
        want = reference.push(frame)
        got = controller.observation(scan, pose, (0.1, 0.0), goal, waypoint=waypoint)
        np.testing.assert_array_equal(got, want)
        controller.command(scan, pose, (0.1, 0.0), goal, waypoint=waypoint)
    assert not np.array_equal(want[:61], want[61:122])  # the past kept its own waypoints
    # Arrival is judged at the goal, not at the waypoint: on the waypoint the policy drives.
    here, at = (1.0, 0.5, 0.0), (1.0, 0.5)
    obs = controller.observation(scan, here, (0.1, 0.0), goal, waypoint=at)
    v, w = controller.policy(obs)
    assert controller.command(scan, here, (0.1, 0.0), goal, waypoint=at) == (float(v), float(w))
    assert controller.command(scan, here, (0.1, 0.0), at[:2], waypoint=goal) == (0.0, 0.0)
