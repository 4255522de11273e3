"""actor.npz export and the NumPy-only policy: JAX agreement, checksums, hostile files, scans."""

from __future__ import annotations

import hashlib
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav.policy_numpy as policy_numpy
from jaxnav import EnvConfig, decimate, lidar_scan, make_env
from jaxnav.agents import AgentConfig, make_agent
from jaxnav.export import export_actor, param_checksum
from jaxnav.mapgen import room_with_boxes
from jaxnav.policy_numpy import (
    NumpyPolicy,
    ObservationSpec,
    PolicyFileError,
    observation_from_scan,
    resample_scan,
)
from jaxnav.sim.lidar import beam_offsets

HIDDEN = (32, 32)
ENV_CFG = EnvConfig()
FOV = math.radians(ENV_CFG.fov_deg)
EXACT_MIN, EXACT_INC = -FOV / 2, FOV / (ENV_CFG.num_beams - 1)


@pytest.fixture(scope="module", params=["sac", "td3"])
def exported(request, tmp_path_factory):
    """(agent, actor params with non-trivial outputs, path of the exported actor.npz)."""
    cfg = AgentConfig(algo=request.param, hidden=HIDDEN)
    agent = make_agent(cfg, ENV_CFG)
    params = agent.init(jax.random.PRNGKey(3), ENV_CFG.obs_dim).actor_params
    leaves, treedef = jax.tree_util.tree_flatten(params)
    keys = jax.random.split(jax.random.PRNGKey(4), len(leaves))
    leaves = [x + 0.1 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys, strict=True)]
    params = jax.tree_util.tree_unflatten(treedef, leaves)
    path = export_actor(params, cfg, ENV_CFG, tmp_path_factory.mktemp(request.param))
    return agent, params, path


def rewrite(src: Path, dst: Path, drop: tuple[str, ...] = (), **changes) -> Path:
    """A copy of an npz with keys dropped or replaced (pickling allowed, to build hostile files)."""
    with np.load(src, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files if k not in drop}
    arrays.update(changes)
    np.savez(dst, **arrays)
    return dst


# ---------------------------------------------------------------------------- export + policy


def test_numpy_policy_matches_jax_policy(exported) -> None:
    agent, params, path = exported
    policy = NumpyPolicy.load(path)
    assert policy.algo == agent.config.algo and policy.obs_dim == 61
    obs = np.random.default_rng(0).uniform(-1.5, 1.5, (64, 61)).astype(np.float32)
    ref = np.asarray(agent.policy(params, jnp.asarray(obs)))
    assert np.ptp(ref[:, 0]) > 0.05 and np.ptp(ref[:, 1]) > 0.1  # outputs are not trivial
    out = policy(obs)
    assert out.shape == (64, 2)
    np.testing.assert_allclose(out, ref, atol=1e-5)
    single = policy(obs[5])
    assert single.shape == (2,)
    np.testing.assert_allclose(single, ref[5], atol=1e-5)
    assert np.all(out[:, 0] >= 0) and np.all(out[:, 0] <= 0.5) and np.all(np.abs(out[:, 1]) <= 1)


def test_file_contents_and_plain_arrays(exported) -> None:
    agent, params, path = exported
    assert path.name == "actor.npz" and sorted(p.name for p in path.parent.iterdir()) == [
        "actor.npz"
    ]  # atomic write leaves no temporary file
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    assert all(not a.dtype.hasobject for a in arrays.values())
    assert str(arrays["algo"]) == agent.config.algo and int(arrays["format_version"]) == 1
    assert arrays["hidden"].tolist() == list(HIDDEN) and int(arrays["obs_dim"]) == 61
    np.testing.assert_allclose(arrays["action_low"], [0.0, -1.0])
    np.testing.assert_allclose(arrays["action_high"], [0.5, 1.0])
    np.testing.assert_allclose(arrays["obs_head_divisors"], [20.0, math.pi, 0.5, 1.0])
    assert float(arrays["obs_max_range"]) == 20.0 and float(arrays["fov_deg"]) == 270.0
    assert int(arrays["num_beams"]) == 684 and int(arrays["beam_group"]) == 12
    np.testing.assert_allclose(arrays["beam_angles_rad"], beam_offsets(ENV_CFG), atol=1e-6)
    assert arrays["beam_angles_rad"][0] < 0  # rightmost first
    head = "mean" if agent.config.algo == "sac" else "out"
    np.testing.assert_array_equal(arrays["layer2_kernel"], params["params"][head]["kernel"])
    np.testing.assert_array_equal(
        arrays["layer0_bias"], params["params"]["torso"]["hidden_0"]["bias"]
    )
    assert "layer3_kernel" not in arrays  # SAC's log_std head is not exported


def test_param_checksum_stable_and_stored(exported) -> None:
    _, params, path = exported
    digest = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(params):
        digest.update(np.asarray(leaf, dtype="<f4").tobytes())
    expected = digest.hexdigest()
    assert param_checksum(params) == param_checksum(params) == expected
    assert param_checksum(jax.device_get(params)) == expected
    with np.load(path, allow_pickle=False) as data:
        assert data["param_checksum"].item().decode() == expected
    assert NumpyPolicy.load(path).param_checksum == expected
    changed = jax.tree_util.tree_map(lambda x: x.at[(0,) * x.ndim].add(1e-3), params)
    assert param_checksum(changed) != expected


def test_export_rejects_bad_inputs(exported, tmp_path) -> None:
    agent, params, _ = exported
    with pytest.raises(ValueError, match="hidden"):
        export_actor(params, agent.config.replace(hidden=(32, 16)), ENV_CFG, tmp_path / "a.npz")
    with pytest.raises(ValueError, match="reserved"):
        export_actor(params, agent.config, ENV_CFG, tmp_path / "a.npz", {"v_max": 1.0})
    with pytest.raises(ValueError, match="numeric or text"):
        export_actor(params, agent.config, ENV_CFG, tmp_path / "a.npz", {"bad": {"a": 1}})
    other = "td3" if agent.config.algo == "sac" else "sac"
    with pytest.raises(ValueError):
        export_actor(params, agent.config.replace(algo=other), ENV_CFG, tmp_path / "a.npz")
    assert list(tmp_path.iterdir()) == []
    out = export_actor(params, agent.config, ENV_CFG, tmp_path / "b.npz", {"seed": 7, "git": "x"})
    policy = NumpyPolicy.load(out)
    assert int(policy.metadata["seed"]) == 7 and str(policy.metadata["git"]) == "x"


def test_policy_rejects_bad_observations(exported) -> None:
    policy = NumpyPolicy.load(exported[2])
    obs = np.zeros(61)
    obs[7] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        policy(obs)
    with pytest.raises(ValueError, match="non-finite"):
        policy(np.full((2, 61), np.inf))
    with pytest.raises(ValueError, match="shape"):
        policy(np.zeros(60))
    with pytest.raises(ValueError, match="shape"):
        policy(np.zeros((1, 1, 61)))


# ---------------------------------------------------------------------------- hostile files


@pytest.mark.parametrize(
    ("case", "key"),
    [
        ("missing", "w_max"),
        ("wrong_shape", "layer1_kernel"),
        ("object", "algo"),
        ("nan_weights", "layer0_bias"),
        ("tampered", "weights_checksum"),
        ("extra_layer", "layer3_kernel"),
        ("wrong_dtype", "format_version"),
        ("bad_algo", "algo"),
        ("bad_bounds", "action_high"),
    ],
)
def test_corrupt_files_name_the_key(exported, tmp_path, case: str, key: str) -> None:
    src = exported[2]
    with np.load(src, allow_pickle=False) as data:
        k1, b0 = data["layer1_kernel"], data["layer0_bias"].copy()
    dst = tmp_path / "bad.npz"
    if case == "missing":
        rewrite(src, dst, drop=("w_max",))
    elif case == "wrong_shape":
        rewrite(src, dst, layer1_kernel=k1[:, :-1])
    elif case == "object":
        rewrite(src, dst, algo=np.array(["sac"], dtype=object))
    elif case == "nan_weights":
        b0[3] = np.nan
        rewrite(src, dst, layer0_bias=b0)
    elif case == "tampered":
        b0[3] += 0.5
        rewrite(src, dst, layer0_bias=b0)
    elif case == "extra_layer":
        rewrite(src, dst, layer3_kernel=np.zeros((2, 2), np.float32))
    elif case == "wrong_dtype":
        rewrite(src, dst, format_version=np.float64(1.0))
    elif case == "bad_algo":
        rewrite(src, dst, algo=np.array("ppo"))
    elif case == "bad_bounds":
        rewrite(src, dst, action_high=np.array([0.7, 1.0]))
    with pytest.raises(PolicyFileError) as err:
        NumpyPolicy.load(dst)
    assert err.value.key == key and repr(key) in str(err.value) and str(dst) in str(err.value)
    assert isinstance(err.value, ValueError)


def test_unreadable_files_are_refused(exported, tmp_path) -> None:
    data = exported[2].read_bytes()
    cases = {
        "truncated.npz": data[: len(data) // 2],
        "garbage.npz": b"not a numpy file at all",
        "empty.npz": b"",
    }
    for name, blob in cases.items():
        (tmp_path / name).write_bytes(blob)
    np.save(tmp_path / "single.npy", np.zeros(3))
    for name in [*cases, "single.npy", "missing.npz"]:
        with pytest.raises(PolicyFileError, match=name) as err:
            NumpyPolicy.load(tmp_path / name)
        assert err.value.key is None
    with pytest.raises(PolicyFileError):
        NumpyPolicy.load(tmp_path)  # a directory


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_export_takes_action_bounds_from_env_config(algo, tmp_path) -> None:
    """Bounds other than the defaults: the file and the NumPy policy follow `env_cfg`."""
    env_cfg = EnvConfig(v_max=0.8, w_max=1.5)
    cfg = AgentConfig(algo=algo, hidden=HIDDEN)
    agent = make_agent(cfg, env_cfg)
    params = agent.init(jax.random.PRNGKey(7), env_cfg.obs_dim).actor_params
    policy = NumpyPolicy.load(export_actor(params, cfg, env_cfg, tmp_path / "a.npz"))
    assert (policy.v_max, policy.w_max) == (0.8, 1.5)
    obs = np.random.default_rng(2).uniform(-1, 1, (8, env_cfg.obs_dim)).astype(np.float32)
    np.testing.assert_allclose(policy(obs), agent.policy(params, jnp.asarray(obs)), atol=1e-5)


def test_policy_numpy_runs_without_jax(exported, tmp_path) -> None:
    agent, params, path = exported
    obs = np.random.default_rng(1).uniform(-1, 1, (4, 61)).astype(np.float32)
    np.save(tmp_path / "obs.npy", obs)
    script = textwrap.dedent(
        f"""
        import importlib.abc, importlib.util, sys
        BLOCKED = ("jax", "jaxlib", "flax", "optax")
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in BLOCKED:
                    raise ImportError("blocked " + name)
        sys.meta_path.insert(0, Block())
        import numpy as np
        spec = importlib.util.spec_from_file_location("policy_numpy", {policy_numpy.__file__!r})
        mod = importlib.util.module_from_spec(spec)
        sys.modules["policy_numpy"] = mod
        spec.loader.exec_module(mod)
        policy = mod.NumpyPolicy.load({str(path)!r})
        np.save({str(tmp_path / "act.npy")!r}, policy(np.load({str(tmp_path / "obs.npy")!r})))
        shipped = mod.NumpyPolicy.load("default")  # the actor shipped with the package
        assert shipped(np.zeros(shipped.obs_dim)).shape == (2,)
        assert not [m for m in sys.modules if m.split(".")[0] in BLOCKED], "jax was imported"
        ours = sorted(m for m in sys.modules if m.split(".")[0] == "jaxnav")
        assert ours == ["jaxnav", "jaxnav.config", "jaxnav.policies"], ours  # no simulator
        """
    )
    subprocess.run([sys.executable, "-c", script], check=True, timeout=120)
    ref = np.asarray(agent.policy(params, jnp.asarray(obs)))
    np.testing.assert_allclose(np.load(tmp_path / "act.npy"), ref, atol=1e-5)


# ---------------------------------------------------------------------------- scans


def test_default_spec_mirrors_env_config() -> None:
    spec = ObservationSpec.default()
    assert spec.num_beams == ENV_CFG.num_beams and spec.beam_group == ENV_CFG.beam_group
    assert spec.max_range == ENV_CFG.max_range and spec.obs_dim == ENV_CFG.obs_dim
    assert (spec.v_max, spec.w_max) == (ENV_CFG.v_max, ENV_CFG.w_max)
    np.testing.assert_allclose(spec.beam_angles, beam_offsets(ENV_CFG), atol=1e-6)


def test_scan_with_policy_beams_reproduces_env_observation() -> None:
    cfg = EnvConfig(range_noise=0.0)
    env, params = make_env([room_with_boxes(6.0, 6.0, n_boxes=3, seed=1)], cfg)
    _, state = jax.jit(env.reset)(jax.random.PRNGKey(5), params)
    state = state.replace(velocity=jnp.array([0.3, -0.6], jnp.float32))
    obs = np.asarray(env.observe(state, params))
    ranges = np.asarray(lidar_scan(params.bank, state.pose, cfg, map_id=state.map_id))
    np.testing.assert_allclose(np.asarray(decimate(ranges, cfg)), state.lidar_min, atol=1e-6)
    x, y, th = np.asarray(state.pose, np.float64)
    dx, dy = np.asarray(state.goal, np.float64) - (x, y)
    goal_robot = (math.cos(th) * dx + math.sin(th) * dy, -math.sin(th) * dx + math.cos(th) * dy)
    mine = observation_from_scan(ranges, EXACT_MIN, EXACT_INC, goal_robot, (0.3, -0.6))
    assert mine.shape == (61,) and mine.dtype == np.float32
    np.testing.assert_allclose(mine, obs, atol=1e-5)


def test_hand_computed_head_values() -> None:
    flat = np.full(684, 5.0)
    obs = observation_from_scan(flat, EXACT_MIN, EXACT_INC, (3.0, 4.0), (0.25, -0.5))
    np.testing.assert_allclose(obs[:4], [0.25, math.atan2(4, 3) / math.pi, 0.5, -0.5], atol=1e-7)
    np.testing.assert_allclose(obs[4:], 0.25)
    far = observation_from_scan(flat, EXACT_MIN, EXACT_INC, (30.0, 0.0), (0.9, -3.0))
    np.testing.assert_allclose(far[:4], [1.0, 0.0, 1.0, -1.0])  # clipped distance and velocity
    for goal in [(-2.0, 0.0), (-2.0, -0.0)]:
        behind = observation_from_scan(flat, EXACT_MIN, EXACT_INC, goal, (0.0, 0.0))
        assert behind[1] == 1.0  # bearing wrapped to (-pi, pi]
    with pytest.raises(ValueError, match="goal"):
        observation_from_scan(flat, EXACT_MIN, EXACT_INC, (np.nan, 0.0), (0.0, 0.0))
    with pytest.raises(ValueError, match="angle_increment"):
        observation_from_scan(flat, EXACT_MIN, 0.0, (1.0, 0.0), (0.0, 0.0))


def _nearest_scan_index(policy_beam: int, angle_min: float, inc: float, n: int) -> int:
    """Index of the 360-degree scan beam nearest to a policy beam (test's own arithmetic)."""
    theta = EXACT_MIN + policy_beam * EXACT_INC
    return int(round((theta - angle_min) / inc)) % n


def test_360_scan_with_inf_nan_and_out_of_range_values() -> None:
    n, angle_min = 1081, -math.pi
    inc = 2 * math.pi / n
    ranges = np.full(n, 5.0)
    group_beams = lambda g: range(12 * g, 12 * g + 12)
    for i in group_beams(10):
        ranges[_nearest_scan_index(i, angle_min, inc, n)] = np.inf  # no return
    for i in group_beams(45):
        ranges[_nearest_scan_index(i, angle_min, inc, n)] = 50.0  # beyond range: clipped
    ranges[_nearest_scan_index(12 * 20 + 5, angle_min, inc, n)] = np.nan  # invalid reading
    ranges[_nearest_scan_index(12 * 30 + 2, angle_min, inc, n)] = -1.0  # negative -> 0
    ranges[_nearest_scan_index(12 * 40 + 7, angle_min, inc, n)] = -np.inf  # too close -> 0
    obs = observation_from_scan(ranges, angle_min, inc, (1.0, 1.0), (0.1, 0.2))
    assert obs.shape == (61,) and np.all(np.isfinite(obs))
    lidar = obs[4:]
    expected = np.full(57, 0.25)
    expected[[10, 45]] = 1.0
    expected[[20, 30, 40]] = 0.0
    np.testing.assert_allclose(lidar, expected)
    as_max = observation_from_scan(ranges, angle_min, inc, (1.0, 1.0), (0.1, 0.2), nan_range=20.0)
    assert as_max[4 + 20] == pytest.approx(0.25)  # NaN as no return: the group's other beams
    short = observation_from_scan(ranges, angle_min, inc, (1.0, 1.0), (0.1, 0.2), range_max=10.0)
    assert short[4 + 10] == pytest.approx(0.5) and short[4 + 45] == pytest.approx(0.5)


def test_partial_coverage_and_angle_conventions() -> None:
    spec = ObservationSpec.default()
    half = resample_scan(np.full(181, 5.0), -math.pi / 2, math.pi / 180, spec)
    outside = np.abs(spec.beam_angles) > math.pi / 2 + math.pi / 360
    np.testing.assert_array_equal(half, np.where(outside, 20.0, 5.0))
    n = 720
    inc = 2 * math.pi / n
    angles = np.arange(n) * inc
    ranges = 3.0 + 2.0 * np.sin(3 * angles) + 0.5 * np.cos(7 * angles)
    ccw_from_zero = resample_scan(ranges, 0.0, inc, spec)
    ccw_from_minus_pi = resample_scan(np.roll(ranges, -n // 2), -math.pi, inc, spec)
    clockwise = resample_scan(ranges[::-1], angles[-1], -inc, spec)
    np.testing.assert_array_equal(ccw_from_zero, ccw_from_minus_pi)
    np.testing.assert_array_equal(ccw_from_zero, clockwise)
    nearest = np.rint(np.mod(spec.beam_angles, 2 * math.pi) / inc).astype(int) % n
    np.testing.assert_array_equal(ccw_from_zero, ranges[nearest])
