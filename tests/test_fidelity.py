"""The `realistic` simulator fidelity (docs/paper.md §9): actuation, sensor noise, dropout, size."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.config import FIDELITIES, EnvConfig, fidelity_config
from jaxnav.env import make_env
from jaxnav.mapbank import MapBank, collision_window
from jaxnav.maps import Map
from jaxnav.sim.kinematics import actuate, move, move_profile
from jaxnav.sim.lidar import scan_bank
from jaxnav.sim.spawn import sample_start_goal

REALISTIC = fidelity_config("realistic", EnvConfig(max_steps=50))


def open_room(cells: int = 160, res: float = 0.05) -> Map:
    """An empty `cells` x `cells` room (8 x 8 m) with one-cell border walls."""
    occ = np.zeros((cells, cells), bool)
    occ[0] = occ[-1] = occ[:, 0] = occ[:, -1] = True
    return Map(occ, res, (0.0, 0.0), name="room")


@pytest.fixture(scope="module")
def room() -> Map:
    return open_room()


def test_fidelity_config_sets_the_spec_values_and_rejects_unknown_names() -> None:
    base = EnvConfig(max_steps=1500, reward="hu")
    real = fidelity_config("realistic", base)
    assert (real.max_accel_v, real.max_accel_w, real.latency_substeps) == (0.5, 1.5, 1)
    assert (real.range_noise_std, real.beam_dropout, real.radius) == (0.02, 0.01, 0.26)
    assert real.range_noise == 0.0 and real.max_steps == 1500 and real.reward == "hu"
    assert fidelity_config("default", real) == base
    assert fidelity_config("default", base) == base and base.ideal_actuator
    assert not real.ideal_actuator and set(FIDELITIES) >= {"default", "realistic"}
    with pytest.raises(ValueError, match="unknown fidelity 'sim2real'.*'realistic'"):
        fidelity_config("sim2real", base)


@pytest.mark.parametrize(
    "changes, field",
    [
        (dict(max_accel_v=0.0), "max_accel_v"),
        (dict(max_accel_w=-1.0), "max_accel_w"),
        (dict(latency_substeps=6), "latency_substeps"),
        (dict(latency_substeps=-1), "latency_substeps"),
        (dict(range_noise_std=-0.1), "range_noise_std"),
        (dict(beam_dropout=1.0), "beam_dropout"),
    ],
)
def test_invalid_fidelity_fields_are_named(changes, field) -> None:
    with pytest.raises(ValueError, match=field):
        EnvConfig(**changes)


def test_acceleration_limit_holds_in_every_substep() -> None:
    cfg = REALISTIC.replace(latency_substeps=0)
    h = cfg.control_dt / cfg.num_substeps
    vel = jnp.array([0.4, -0.9])
    profile = np.asarray(actuate(vel, None, jnp.array([0.0, 1.0]), cfg))
    assert profile.shape == (cfg.num_substeps, 2)
    steps = np.diff(np.concatenate([np.asarray(vel)[None], profile]), axis=0)
    assert np.all(np.abs(steps[:, 0]) <= 0.5 * h + 1e-6)
    assert np.all(np.abs(steps[:, 1]) <= 1.5 * h + 1e-6)
    np.testing.assert_allclose(profile[:, 0], [0.35, 0.30, 0.25, 0.20, 0.15], atol=1e-6)
    np.testing.assert_allclose(profile[:, 1], [-0.75, -0.60, -0.45, -0.30, -0.15], atol=1e-6)
    # A reachable command is met exactly, not overshot.
    near = np.asarray(actuate(jnp.array([0.48, 0.0]), None, jnp.array([0.5, 0.1]), cfg))
    np.testing.assert_allclose(near[-1], [0.5, 0.1], atol=1e-6)


def test_latency_delays_the_command_by_one_substep() -> None:
    cfg = REALISTIC.replace(max_accel_v=None, max_accel_w=None)
    prev, cmd = jnp.array([0.1, -0.2]), jnp.array([0.5, 0.7])
    profile = np.asarray(actuate(jnp.array([0.1, -0.2]), prev, cmd, cfg))
    np.testing.assert_allclose(profile, [[0.1, -0.2]] + [[0.5, 0.7]] * 4, atol=1e-7)
    both = np.asarray(actuate(jnp.zeros(2), jnp.zeros(2), cmd, REALISTIC))
    np.testing.assert_allclose(both[:, 0], [0.0, 0.05, 0.10, 0.15, 0.20], atol=1e-6)
    np.testing.assert_allclose(both[:, 1], [0.0, 0.15, 0.30, 0.45, 0.60], atol=1e-6)


def test_constant_profile_moves_like_the_ideal_actuator(room) -> None:
    cfg = EnvConfig()
    bank = MapBank.from_maps([room])
    window = collision_window(cfg.radius, room.resolution)
    pose, goal, action = jnp.array([2.0, 3.0, 0.3]), jnp.array([7.0, 7.0]), jnp.array([0.5, 0.8])
    want = move(bank, 0, pose, action, goal, jnp.float32(0.5), cfg, window)
    got = move_profile(bank, 0, pose, jnp.tile(action, (5, 1)), goal, jnp.float32(0.5), cfg, window)
    np.testing.assert_allclose(got[0], want[0], atol=1e-6)
    np.testing.assert_allclose(got[1], action)
    assert bool(got[2]) == bool(want[1]) and bool(got[3]) == bool(want[2])


class Sim:
    """One env with its jitted functions (compiled once per module)."""

    def __init__(self, room: Map, cfg: EnvConfig):
        self.env, self.params = make_env([room], cfg)
        self.reset_to = jax.jit(self.env.reset_to)
        self.step = jax.jit(self.env.step)
        self.vstep = jax.jit(jax.vmap(self.env.step, in_axes=(0, 0, 0, None)))


@pytest.fixture(scope="module")
def real(room) -> Sim:
    return Sim(room, REALISTIC)


@pytest.fixture(scope="module")
def ideal(room) -> Sim:
    return Sim(room, EnvConfig(max_steps=50))


def test_env_observes_measured_velocity_and_carries_the_command(real, ideal) -> None:
    params = real.params
    pose, goal = jnp.array([2.0, 4.0, 0.0]), jnp.array([7.0, 4.0])
    obs, state = real.reset_to(jax.random.PRNGKey(0), params, 0, pose, goal)
    np.testing.assert_array_equal(state.command, [0.0, 0.0])
    obs, s1, *_ = real.step(jax.random.PRNGKey(1), state, jnp.array([0.5, 9.0]), params)
    np.testing.assert_allclose(s1.velocity, [0.2, 0.6], atol=1e-6)  # ramping, one sub-step late
    np.testing.assert_allclose(obs[2:4], [0.4, 0.6], atol=1e-6)  # v / v_max, omega / w_max
    np.testing.assert_allclose(s1.command, [0.5, 1.0])  # clipped
    # Distance: 0.1 s each at 0.05, 0.10, 0.15, 0.20 m/s (nearly straight).
    assert abs(float(jnp.linalg.norm(s1.pose[:2] - pose[:2])) - 0.05) < 2e-3
    # A stop command: one more sub-step of the old command, then braking at 0.5 m/s^2.
    _, s2, *_ = real.step(jax.random.PRNGKey(2), s1, jnp.array([0.0, 0.0]), params)
    np.testing.assert_allclose(s2.velocity, [0.05, 0.15], atol=1e-6)
    # The default fidelity keeps the measured velocity equal to the command and no command leaf.
    _, d0 = ideal.reset_to(jax.random.PRNGKey(0), ideal.params, 0, pose, goal)
    assert d0.command is None
    _, d1, *_ = ideal.step(jax.random.PRNGKey(1), d0, jnp.array([0.5, 0.3]), ideal.params)
    np.testing.assert_allclose(d1.velocity, [0.5, 0.3])
    leaves = len(jax.tree_util.tree_leaves(d1))
    assert len(jax.tree_util.tree_leaves(s1)) == leaves + 1


def four_robots(real: Sim):
    """Keys [4, 2] and a batched state [4, ...] of four robots at rest in the room."""
    keys = jax.random.split(jax.random.PRNGKey(6), 4)
    poses = jnp.array([[2.0, 2.0, 0.0], [4.0, 4.0, 1.0], [6.0, 3.0, -2.0], [3.0, 6.0, 3.0]])
    goals = jnp.array([[6.0, 6.0], [2.0, 2.0], [2.0, 6.0], [6.0, 2.0]])
    triples = zip(keys, poses, goals, strict=True)
    states = [real.reset_to(k, real.params, 0, p, g)[1] for k, p, g in triples]
    return keys, jax.tree_util.tree_map(lambda *x: jnp.stack(x), *states)


def test_reset_clears_velocity_and_command(real) -> None:
    keys, state = four_robots(real)
    # A timeout after one step resets velocity and command; final_obs keeps the measured ones.
    params = real.params.replace(max_steps=jnp.int32(1))
    for i in range(4):
        one = jax.tree_util.tree_map(lambda x, i=i: x[i], state)
        obs, nxt, _, _, _, info = real.step(keys[i], one, jnp.array([0.4, 0.4]), params)
        assert bool(info["timeout"])
        np.testing.assert_array_equal(nxt.velocity, 0.0)
        np.testing.assert_array_equal(nxt.command, 0.0)
        np.testing.assert_array_equal(obs[2:4], 0.0)
        # 0.2 m/s (0.4 of v_max) and 0.4 rad/s after one step from rest.
        np.testing.assert_allclose(info["final_obs"][2:4], [0.4, 0.4], atol=1e-6)


@pytest.mark.slow
def test_vmap_over_robots_matches_one_at_a_time(real) -> None:
    keys, state = four_robots(real)
    action = jnp.array([[0.5, 1.0], [0.2, -1.0], [0.0, 0.5], [0.4, 0.0]])
    batch = real.vstep(keys, state, action, real.params)
    for i in range(4):
        one = jax.tree_util.tree_map(lambda x, i=i: x[i], state)
        single = real.step(keys[i], one, action[i], real.params)
        np.testing.assert_allclose(single[1].pose, batch[1].pose[i], atol=1e-6)
        np.testing.assert_allclose(single[1].velocity, batch[1].velocity[i], atol=1e-6)
        np.testing.assert_allclose(single[0], batch[0][i], atol=1e-6)


def test_gaussian_noise_and_beam_dropout_rates(room) -> None:
    bank = MapBank.from_maps([room])
    pose = jnp.array([3.1, 4.2, 0.7])  # every beam hits a wall within 8 m
    keys = jax.random.split(jax.random.PRNGKey(42), 200)
    k = jax.random.PRNGKey(3)

    @jax.jit
    def scans(keys, k):
        one = lambda cfg, key=None: scan_bank(bank, jnp.int32(0), pose, cfg, key)
        noisy = jax.vmap(lambda key: one(REALISTIC, key))(keys)
        return one(REALISTIC), noisy, one(EnvConfig()), one(EnvConfig(), k)

    exact, noisy, exact_default, default_noisy = (np.asarray(x) for x in scans(keys, k))
    assert exact.max() < 12.0
    dropped = noisy == REALISTIC.max_range
    assert abs(dropped.mean() - 0.01) < 0.0015  # 136 800 beams: sigma of the rate ~ 0.00027
    err = (noisy - exact[None])[~dropped]
    assert abs(err.mean()) < 0.001
    assert abs(err.std() - 0.02) < 0.0008
    # Dropout is independent of the beam: every beam index is dropped sometimes.
    assert dropped.any(axis=0).mean() > 0.8
    # Without a key the scan is exact; the default sensor's noise is the uniform +-0.004 m.
    np.testing.assert_array_equal(exact_default, exact)
    uniform = np.asarray(jax.random.uniform(k, (684,), minval=-0.004, maxval=0.004))
    np.testing.assert_allclose(default_noisy, np.clip(exact + uniform, 0, 20), atol=1e-6)


def test_radius_sets_collision_and_spawn_clearance(real, ideal) -> None:
    assert real.env.window == collision_window(0.26, 0.05)
    wall = 0.05  # inner face of the left border wall
    for sim, gap, hit in ((real, 0.25, True), (real, 0.27, False), (ideal, 0.25, False)):
        pose = jnp.array([wall + gap, 4.0, 0.0])
        _, state = sim.reset_to(jax.random.PRNGKey(0), sim.params, 0, pose, jnp.array([7.0, 4.0]))
        info = sim.step(jax.random.PRNGKey(1), state, jnp.zeros(2), sim.params)[5]
        assert bool(info["collision"]) == hit, (sim.env.cfg.radius, gap)
    # Sampled starts and goals (the env's sampler on its bank) keep radius + margin from walls.
    bank, gap = real.params.bank, real.env.cfg.min_goal_distance
    keys = jax.random.split(jax.random.PRNGKey(7), 512)
    draw = jax.jit(jax.vmap(lambda k: sample_start_goal(k, bank, jnp.int32(0), gap)))
    poses, goals = draw(keys)
    pts = np.concatenate([np.asarray(poses[:, :2]), np.asarray(goals)])
    to_wall = np.minimum(pts - wall, (8.0 - wall) - pts).min()
    assert to_wall >= 0.26 + REALISTIC.spawn_margin - 1e-6
    assert to_wall < 0.26 + REALISTIC.spawn_margin + 0.1  # the clearance is not much larger


def test_dropped_beams_add_no_knowledge() -> None:
    """A dropped beam reads max range but observed nothing: it must not mark the cells behind
    the wall it would have hit (the gain G would be inflated). With dropout only (no range
    noise), every scan's known cells are a subset of the exact scan's."""
    maps = ["maps/train_medium.yaml"]  # rooms and walls: much lies behind a wall
    exact_env, params = make_env(maps, EnvConfig(range_noise=0.0))
    drop_env, _ = make_env(maps, EnvConfig(range_noise=0.0, beam_dropout=0.3))
    keys = jax.random.split(jax.random.PRNGKey(5), 16)
    starts = jax.jit(jax.vmap(lambda k: sample_start_goal(k, params.bank, 0, 1.0)))(keys)

    def known(env, key, pose, goal):
        return env.reset_to(key, params, 0, pose, goal)[1].known

    exact = jax.jit(jax.vmap(lambda k, p, g: known(exact_env, k, p, g)))(keys, *starts)
    dropped = jax.jit(jax.vmap(lambda k, p, g: known(drop_env, k, p, g)))(keys, *starts)
    assert not jnp.any(dropped & ~exact), int(jnp.sum(dropped & ~exact))
    assert jnp.sum(dropped) < jnp.sum(exact)  # some cells went unseen this step
