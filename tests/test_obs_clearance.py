"""`EnvConfig.obs_clearance`: the policy sees each range less the robot's radius, the same in the
simulator, the NumPy observation, the exported actor and the robot `Controller`."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import decimate, lidar_scan
from jaxnav.agents import AgentConfig, make_agent
from jaxnav.config import EnvConfig
from jaxnav.deploy import Controller, Scan
from jaxnav.env import make_env
from jaxnav.export import export_actor, exported_env_config
from jaxnav.mapgen import room_with_boxes
from jaxnav.policy_numpy import NumpyPolicy, ObservationSpec, PolicyFileError, observation_from_scan

CFG = EnvConfig(range_noise=0.0, radius=0.2, obs_clearance=True)
FOV = math.radians(CFG.fov_deg)
EXACT_MIN, EXACT_INC = -FOV / 2, FOV / (CFG.num_beams - 1)


@pytest.fixture(scope="module")
def room():
    return room_with_boxes(6.0, 6.0, n_boxes=2, seed=3)


def lidar_part(cfg: EnvConfig, room, key: int, radius_range=None):
    """(observation's LiDAR part [57], the state's group minima over R [57], episode radius)."""
    cfg = cfg.replace(radius_range=radius_range)
    env, params = make_env([room], cfg)
    _, state = jax.jit(env.reset)(jax.random.PRNGKey(key), params)
    obs = np.asarray(env.observe(state, params))
    radius = cfg.radius if state.radius is None else float(state.radius)
    return obs[4:], np.asarray(state.lidar_min), radius, (env, params, state, obs)


def test_the_lidar_values_are_ranges_less_the_radius_clipped_at_zero(room) -> None:
    seen, minima, radius, (_, _, _, obs) = lidar_part(CFG, room, 1)
    np.testing.assert_allclose(seen, np.maximum(minima - radius / CFG.max_range, 0), atol=1e-7)
    assert np.all(seen < minima)  # every beam of the closed room hits something
    plain, _, _, (_, _, _, plain_obs) = lidar_part(CFG.replace(obs_clearance=False), room, 1)
    np.testing.assert_array_equal(plain, minima)
    np.testing.assert_array_equal(obs[:4], plain_obs[:4])  # the head is the same
    # a robot touching a wall sees 0 there, never a negative clearance
    close = np.full(CFG.num_beams, 0.1)
    spec = ObservationSpec(**{**ObservationSpec.default().__dict__, "clearance_radius": 0.2})
    assert np.all(
        observation_from_scan(close, EXACT_MIN, EXACT_INC, (1, 0), (0, 0), spec=spec)[4:] == 0
    )


def test_with_a_radius_range_each_episode_sees_its_own_radius(room) -> None:
    radii = []
    for key in range(4):
        seen, minima, radius, _ = lidar_part(CFG, room, key, radius_range=(0.15, 0.3))
        np.testing.assert_allclose(seen, np.maximum(minima - radius / CFG.max_range, 0), atol=1e-7)
        radii.append(radius)
    assert len(set(radii)) == 4 and all(0.15 <= r <= 0.3 for r in radii)


def test_the_numpy_observation_of_the_scan_equals_the_simulators(room) -> None:
    _, _, _, (env, params, state, obs) = lidar_part(CFG, room, 3)
    ranges = np.asarray(lidar_scan(params.bank, state.pose, CFG, map_id=state.map_id))
    np.testing.assert_allclose(np.asarray(decimate(ranges, CFG)), state.lidar_min, atol=1e-6)
    x, y, th = np.asarray(state.pose, np.float64)
    dx, dy = np.asarray(state.goal, np.float64) - (x, y)
    goal_robot = (math.cos(th) * dx + math.sin(th) * dy, -math.sin(th) * dx + math.cos(th) * dy)
    spec = ObservationSpec(**{**ObservationSpec.default().__dict__, "clearance_radius": 0.2})
    mine = observation_from_scan(ranges, EXACT_MIN, EXACT_INC, goal_robot, (0.0, 0.0), spec=spec)
    np.testing.assert_allclose(mine, obs, atol=1e-5)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Paths of two exported actors (random weights) of the same shape: clearance and ranges."""
    agent_cfg = AgentConfig(algo="sac", hidden=(16, 16))
    params = make_agent(agent_cfg, CFG).init(jax.random.PRNGKey(0), CFG.obs_dim).actor_params
    folder = tmp_path_factory.mktemp("clearance")
    clear = export_actor(params, agent_cfg, CFG, folder / "clear.npz")
    plain = export_actor(params, agent_cfg, CFG.replace(obs_clearance=False), folder / "plain.npz")
    return clear, plain


def test_an_exported_actor_keeps_the_clearance_and_its_radius(exported, tmp_path) -> None:
    clear, plain = exported
    policy = NumpyPolicy.load(clear)
    assert policy.spec.clearance_radius == pytest.approx(0.2)
    assert "robot_radius" in str(policy.metadata["obs_description"])
    assert exported_env_config(policy, max_steps=100).obs_clearance
    assert NumpyPolicy.load(plain).spec.clearance_radius == 0.0
    assert not exported_env_config(NumpyPolicy.load(plain), max_steps=100).obs_clearance
    with np.load(clear) as data:
        arrays = {k: data[k] for k in data.files}
    old = tmp_path / "old.npz"  # written before the key existed: the ranges themselves
    np.savez(old, **{k: v for k, v in arrays.items() if k != "obs_clearance"})
    assert NumpyPolicy.load(old).spec.clearance_radius == 0.0
    bad = tmp_path / "bad.npz"
    np.savez(bad, **{**arrays, "obs_clearance": np.asarray(2, np.int64)})
    with pytest.raises(PolicyFileError, match="obs_clearance"):
        NumpyPolicy.load(bad)


def test_the_controller_takes_its_robots_radius(exported) -> None:
    clear, plain = exported
    ranges = np.linspace(0.4, 3.0, CFG.num_beams)
    scan = Scan(ranges, EXACT_MIN, EXACT_INC, 0.0, 30.0)
    trained = Controller.load(clear).observation(scan, (0, 0, 0), (0, 0), (2, 0))
    bigger = Controller.load(clear, robot_radius_m=0.3)
    assert bigger.spec.clearance_radius == 0.3
    obs = bigger.observation(scan, (0, 0, 0), (0, 0), (2, 0))
    np.testing.assert_allclose(obs[4:], trained[4:] - 0.1 / CFG.max_range, atol=1e-6)
    np.testing.assert_array_equal(obs[:4], trained[:4])
    # an actor that sees ranges sees the same whatever the robot's radius
    a = Controller.load(plain).observation(scan, (0, 0, 0), (0, 0), (2, 0))
    b = Controller.load(plain, robot_radius_m=0.3).observation(scan, (0, 0, 0), (0, 0), (2, 0))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="robot_radius_m"):
        Controller.load(clear, robot_radius_m=-0.1)
    action = bigger.command(scan, (0, 0, 0), (0, 0), (2, 0))
    assert np.all(np.isfinite(action))
    assert jnp.asarray(obs).shape == (CFG.obs_dim,)
