"""Hand-computed checks of every reward strategy and branch (docs/paper.md §6), and the registry."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import EnvConfig, make_env, rewards
from jaxnav.rewards import (
    RewardInputs,
    RewardStrategy,
    available_rewards,
    get_reward,
    outcome_reward,
    register_reward,
)

BUILTINS = ("ours", "cimurs", "cimurs_code", "hu", "grando")


def make_inputs(
    *,
    distance: float = 5.0,
    prev_distance: float = 5.0,
    gain: float = 0.0,
    ranges_norm: np.ndarray | None = None,
    lidar_min: np.ndarray | None = None,
    v: float = 0.0,
    omega: float = 0.0,
    collided: bool = False,
    reached: bool = False,
    timed_out: bool = False,
) -> RewardInputs:
    """One robot's inputs; ranges default to all free (1.0)."""
    if ranges_norm is None:
        ranges_norm = np.ones(684, np.float32)
    if lidar_min is None:
        lidar_min = np.ones(57, np.float32)
    return RewardInputs(
        distance=jnp.float32(distance),
        prev_distance=jnp.float32(prev_distance),
        gain=jnp.float32(gain),
        ranges_norm=jnp.asarray(ranges_norm, jnp.float32),
        lidar_min=jnp.asarray(lidar_min, jnp.float32),
        v=jnp.float32(v),
        omega=jnp.float32(omega),
        collided=jnp.bool_(collided),
        reached=jnp.bool_(reached),
        timed_out=jnp.bool_(timed_out),
    )


def value(strategy: RewardStrategy, inputs: RewardInputs) -> float:
    """Reward as a Python float, checking it is a float32 scalar."""
    r = strategy(inputs)
    assert r.dtype == jnp.float32
    assert r.shape == ()
    return float(r)


def random_batch(n: int, seed: int = 0) -> RewardInputs:
    """A batch of n varied inputs, every outcome flag represented."""
    rng = np.random.default_rng(seed)
    ranges = rng.uniform(0.0, 1.0, (n, 684)).astype(np.float32)
    lmin = ranges.reshape(n, 57, 12).min(-1)
    flags = rng.integers(0, 4, n)  # 0 none, 1 collided, 2 reached, 3 timed out
    return RewardInputs(
        distance=jnp.asarray(rng.uniform(0.6, 10.0, n), jnp.float32),
        prev_distance=jnp.asarray(rng.uniform(0.6, 10.0, n), jnp.float32),
        gain=jnp.asarray(rng.integers(0, 30, n), jnp.float32),
        ranges_norm=jnp.asarray(ranges),
        lidar_min=jnp.asarray(lmin),
        v=jnp.asarray(rng.uniform(0.0, 0.5, n), jnp.float32),
        omega=jnp.asarray(rng.uniform(-1.0, 1.0, n), jnp.float32),
        collided=jnp.asarray(flags == 1),
        reached=jnp.asarray(flags == 2),
        timed_out=jnp.asarray(flags == 3),
    )


def take(batch: RewardInputs, i: int) -> RewardInputs:
    """Element i of a batch."""
    return jax.tree_util.tree_map(lambda x: x[i], batch)


@pytest.fixture
def cleanup_registry() -> Iterator[list[str]]:
    """Names appended to the yielded list are removed from the registry afterwards."""
    names: list[str] = []
    yield names
    for name in names:
        rewards._REGISTRY.pop(name, None)


# --------------------------------------------------------------------------------------- ours


def front_ranges(front_min: float) -> np.ndarray:
    """Ranges with `front_min` inside beams 336..347 and smaller values just outside."""
    r = np.ones(684, np.float32)
    r[340] = front_min
    r[335] = 0.05  # just before the window: must be ignored
    r[348] = 0.01  # just after the window: must be ignored
    return r


def test_ours_otherwise_hand_computed() -> None:
    inputs = make_inputs(gain=6.0, distance=2.0, ranges_norm=front_ranges(0.3), v=0.4, omega=-0.5)
    # G/d + front min + v - |omega| = 6/2 + 0.3 + 0.4 - 0.5 = 3.2
    assert value(get_reward("ours"), inputs) == pytest.approx(3.2, abs=1e-6)


def test_ours_otherwise_no_gain() -> None:
    inputs = make_inputs(gain=0.0, distance=7.0, ranges_norm=front_ranges(0.75), v=0.5, omega=0.25)
    # 0/7 + 0.75 + 0.5 - 0.25 = 1.0
    assert value(get_reward("ours"), inputs) == pytest.approx(1.0, abs=1e-6)


def test_ours_terminal_branches() -> None:
    s = get_reward("ours")
    base = dict(gain=6.0, distance=2.0, ranges_norm=front_ranges(0.3), v=0.4, omega=-0.5)
    assert value(s, make_inputs(**base, reached=True)) == 100.0
    assert value(s, make_inputs(**base, collided=True)) == -200.0
    assert value(s, make_inputs(**base, timed_out=True)) == -200.0
    assert s.timeout_is_terminal is True


def test_ours_precedence() -> None:
    # distinct values so every branch is identifiable
    s = get_reward("ours", r_arrive=1.0, r_collision=-2.0, r_timeout=-3.0)
    assert value(s, make_inputs(collided=True, reached=True, timed_out=True)) == -2.0
    assert value(s, make_inputs(collided=True, timed_out=True)) == -2.0
    assert value(s, make_inputs(reached=True, timed_out=True)) == 1.0
    assert value(s, make_inputs(timed_out=True)) == -3.0


def test_ours_distance_guard() -> None:
    inputs = make_inputs(gain=1.0, distance=0.0, v=0.0, omega=0.0)
    r = value(get_reward("ours"), inputs)
    assert np.isfinite(r)
    assert r == pytest.approx(1.0 / rewards.D_EPS + 1.0, rel=1e-6)


def test_ours_overrides() -> None:
    ranges = front_ranges(0.3)
    ranges[5] = 0.2
    inputs = make_inputs(gain=6.0, distance=2.0, ranges_norm=ranges, v=0.4, omega=-0.5)
    s = get_reward(
        "ours", r_arrive=50.0, r_collision=-7.0, r_timeout=-9.0, front_start=0, front_end=12
    )
    # front window now beams 0..11 whose min is 0.2: 3 + 0.2 + 0.4 - 0.5 = 3.1
    assert value(s, inputs) == pytest.approx(3.1, abs=1e-6)
    assert value(s, make_inputs(reached=True)) == 50.0
    assert value(s, make_inputs(collided=True)) == -7.0
    assert value(s, make_inputs(timed_out=True)) == -9.0


def test_ours_integer_constants_from_floats() -> None:
    s = get_reward("ours", front_start=336.0, front_end=348.0)
    assert s.constants["front_start"] == 336 and isinstance(s.constants["front_start"], int)
    inputs = make_inputs(gain=6.0, distance=2.0, ranges_norm=front_ranges(0.3), v=0.4, omega=-0.5)
    assert value(s, inputs) == pytest.approx(3.2, abs=1e-6)
    with pytest.raises(ValueError, match="front_start"):
        get_reward("ours", front_start=336.5)


# ------------------------------------------------------------------------------------- cimurs


def test_cimurs_branches() -> None:
    s = get_reward("cimurs")
    base = dict(v=0.4, omega=-0.5, gain=6.0, distance=2.0)
    # otherwise: v - |omega| = 0.4 - 0.5 = -0.1
    assert value(s, make_inputs(**base)) == pytest.approx(-0.1, abs=1e-6)
    assert value(s, make_inputs(**base, timed_out=True)) == pytest.approx(-0.1, abs=1e-6)
    assert value(s, make_inputs(**base, reached=True)) == 80.0
    assert value(s, make_inputs(**base, collided=True)) == -100.0
    assert value(s, make_inputs(**base, collided=True, reached=True)) == -100.0
    assert s.timeout_is_terminal is False


def test_cimurs_overrides() -> None:
    s = get_reward("cimurs", r_arrive=10.0, r_collision=-20.0)
    assert value(s, make_inputs(reached=True)) == 10.0
    assert value(s, make_inputs(collided=True)) == -20.0
    assert value(s, make_inputs(v=0.5, omega=0.25)) == pytest.approx(0.25, abs=1e-6)


def test_cimurs_code_branches() -> None:
    s = get_reward("cimurs_code")
    lmin = np.full(57, 0.5, np.float32)
    lmin[10] = 0.02  # 0.4 m
    base = dict(v=0.4, omega=-0.5, lidar_min=lmin)
    # 0.5*0.4 - 0.5*0.5 - 0.5*max(0, 1 - 0.4) = 0.2 - 0.25 - 0.3 = -0.35
    assert value(s, make_inputs(**base)) == pytest.approx(-0.35, abs=1e-6)
    assert value(s, make_inputs(**base, timed_out=True)) == pytest.approx(-0.35, abs=1e-6)
    assert value(s, make_inputs(**base, reached=True)) == 80.0
    assert value(s, make_inputs(**base, collided=True)) == -100.0
    assert s.timeout_is_terminal is False


def test_cimurs_code_far_obstacle_no_penalty() -> None:
    lmin = np.full(57, 0.5, np.float32)
    lmin[3] = 0.1  # 2 m: max(0, 1 - 2) = 0
    # 0.2 - 0.25 - 0 = -0.05
    inputs = make_inputs(v=0.4, omega=-0.5, lidar_min=lmin)
    assert value(get_reward("cimurs_code"), inputs) == pytest.approx(-0.05, abs=1e-6)


def test_cimurs_code_max_range_comes_from_the_env() -> None:
    lmin = np.full(57, 0.5, np.float32)
    lmin[3] = 0.1  # with max_range 5: 0.5 m -> 0.5*(1 - 0.5) = 0.25
    inputs = make_inputs(v=0.4, omega=-0.5, lidar_min=lmin)
    s = get_reward("cimurs_code", env=EnvConfig(max_range=5.0))
    assert value(s, inputs) == pytest.approx(0.2 - 0.25 - 0.25, abs=1e-6)
    with pytest.raises(ValueError, match="max_range come from the env config"):
        get_reward("cimurs_code", max_range=5.0)


# ----------------------------------------------------------------------------------------- hu


def hu_inputs(*, lmin0: float = 0.5, v: float = 0.3, omega: float = 0.5, **kw: Any) -> RewardInputs:
    """hu inputs: progress 3.0 -> 2.75 m, lidar_min 0.5 everywhere except entry 0."""
    lmin = np.full(57, 0.5, np.float32)
    lmin[0] = lmin0
    return make_inputs(prev_distance=3.0, distance=2.75, lidar_min=lmin, v=v, omega=omega, **kw)


def r_sc(lmin0: float) -> float:
    """mean(lidar_min) - 1 for hu_inputs."""
    return (56 * 0.5 + lmin0) / 57 - 1.0


def test_hu_all_indicators_off() -> None:
    # 40 * (3 - 2.75) + (0.5 - 1) = 10 - 0.5 = 9.5; l_min 10 m, |omega| 0.5, v 0.3: no penalty
    assert value(get_reward("hu"), hu_inputs()) == pytest.approx(9.5, abs=1e-5)


def test_hu_near_obstacle_indicator() -> None:
    s = get_reward("hu")
    # 0.02 * 20 = 0.4 m >= 0.35 m: off
    assert value(s, hu_inputs(lmin0=0.02)) == pytest.approx(10.0 + r_sc(0.02), abs=1e-5)
    # 0.01 * 20 = 0.2 m < 0.35 m: on
    assert value(s, hu_inputs(lmin0=0.01)) == pytest.approx(10.0 + r_sc(0.01) - 1.0, abs=1e-5)


def test_hu_turn_indicator() -> None:
    s = get_reward("hu")
    assert value(s, hu_inputs(omega=0.8)) == pytest.approx(9.5, abs=1e-5)  # not strictly above
    assert value(s, hu_inputs(omega=-0.9)) == pytest.approx(8.5, abs=1e-5)
    assert value(s, hu_inputs(omega=0.9)) == pytest.approx(8.5, abs=1e-5)


def test_hu_low_speed_indicator() -> None:
    s = get_reward("hu")
    assert value(s, hu_inputs(v=0.15)) == pytest.approx(9.5, abs=1e-5)  # 0.15 >= 0.1
    assert value(s, hu_inputs(v=0.05)) == pytest.approx(8.5, abs=1e-5)  # 0.05 < 0.2 * 0.5


def test_hu_all_indicators_on() -> None:
    got = value(get_reward("hu"), hu_inputs(lmin0=0.01, v=0.0, omega=1.0))
    assert got == pytest.approx(10.0 + r_sc(0.01) - 3.0, abs=1e-5)


def test_hu_negative_progress() -> None:
    lmin = np.full(57, 0.5, np.float32)
    inputs = make_inputs(prev_distance=2.0, distance=2.5, lidar_min=lmin, v=0.3, omega=0.0)
    # 40 * (2 - 2.5) - 0.5 = -20.5
    assert value(get_reward("hu"), inputs) == pytest.approx(-20.5, abs=1e-5)


def test_hu_terminal_branches() -> None:
    s = get_reward("hu")
    assert value(s, hu_inputs(reached=True)) == 40.0
    assert value(s, hu_inputs(collided=True)) == -1.0
    assert value(s, hu_inputs(timed_out=True)) == pytest.approx(9.5, abs=1e-5)
    assert value(s, hu_inputs(collided=True, reached=True)) == -1.0
    assert s.timeout_is_terminal is False


def test_hu_overrides() -> None:
    s = get_reward(
        "hu",
        c_d=2.0,
        r_cpo=-5.0,
        r_av=-3.0,
        r_lv=-7.0,
        w_turn=0.4,
        v_low_frac=0.5,
        r_arrive=11.0,
        r_collision=-13.0,
        env=EnvConfig(radius=0.25, v_max=1.0, max_range=10.0),
    )
    # lmin0 0.04 -> 0.4 m < 2*0.25 (default radius would be off); |0.5| > 0.4; 0.3 < 0.5*1.0
    got = value(s, hu_inputs(lmin0=0.04))
    assert got == pytest.approx(2.0 * 0.25 + r_sc(0.04) - 5.0 - 3.0 - 7.0, abs=1e-5)
    assert value(s, hu_inputs(reached=True)) == 11.0
    assert value(s, hu_inputs(collided=True)) == -13.0
    # defaults are untouched by the overrides
    assert get_reward("hu").constants["c_d"] == 40.0


def test_hu_reads_the_robot_of_the_env_config() -> None:
    """The near-obstacle penalty uses the env's radius: 0.26 m under the realistic fidelity."""
    from jaxnav.config import fidelity_config

    realistic = fidelity_config("realistic")
    assert get_reward("hu", env=realistic).constants["radius"] == realistic.radius == 0.26
    env, _ = make_env(["maps/train_small.yaml"], realistic.replace(reward="hu"))
    assert env.reward_fn.constants["radius"] == 0.26
    # 0.4 m to the nearest obstacle: inside 2 radii of 0.26 m, outside 2 radii of 0.175 m
    near = hu_inputs(lmin0=0.02)
    assert value(get_reward("hu", env=realistic), near) == pytest.approx(
        value(get_reward("hu"), near) - 1.0, abs=1e-5
    )


# ------------------------------------------------------------------------------------- grando


def test_grando_branches() -> None:
    s = get_reward("grando")
    base = dict(gain=6.0, distance=2.0, v=0.4, omega=-0.5, prev_distance=3.0)
    assert value(s, make_inputs(**base)) == 0.0
    assert value(s, make_inputs(**base, timed_out=True)) == 0.0
    assert value(s, make_inputs(**base, reached=True)) == 100.0
    assert value(s, make_inputs(**base, collided=True)) == -10.0
    assert value(s, make_inputs(**base, collided=True, reached=True)) == -10.0
    assert s.timeout_is_terminal is False
    s2 = get_reward("grando", r_arrive=1.0, r_collision=-1.0)
    assert value(s2, make_inputs(reached=True)) == 1.0
    assert value(s2, make_inputs(collided=True)) == -1.0


# ------------------------------------------------------------------------------------ registry


def test_available_and_timeout_semantics() -> None:
    assert set(BUILTINS) <= set(available_rewards())
    assert isinstance(available_rewards(), tuple)
    terminal = {name: get_reward(name).timeout_is_terminal for name in BUILTINS}
    assert terminal == {
        "ours": True,
        "cimurs": False,
        "cimurs_code": False,
        "hu": False,
        "grando": False,
    }


def test_builtin_constant_names() -> None:
    assert set(get_reward("ours").constants) == {
        "r_arrive",
        "r_collision",
        "r_timeout",
        "front_start",
        "front_end",
    }
    assert {
        "c_d",
        "r_cpo",
        "r_av",
        "r_lv",
        "radius",
        "v_max",
        "w_turn",
        "v_low_frac",
        "max_range",
        "r_arrive",
        "r_collision",
    } == set(get_reward("hu").constants)
    assert get_reward("cimurs_code").constants["max_range"] == 20.0


def test_get_reward_unknown_name() -> None:
    with pytest.raises(ValueError) as err:
        get_reward("nope")
    msg = str(err.value)
    assert "nope" in msg
    for name in BUILTINS:
        assert name in msg


def test_get_reward_unknown_constant() -> None:
    with pytest.raises(ValueError) as err:
        get_reward("ours", r_bogus=1.0)
    msg = str(err.value)
    assert "r_bogus" in msg
    for key in ("r_arrive", "r_collision", "r_timeout", "front_start", "front_end"):
        assert key in msg


def test_constants_read_only() -> None:
    s = get_reward("ours")
    with pytest.raises(TypeError):
        s.constants["r_arrive"] = 1.0  # type: ignore[index]
    with pytest.raises(AttributeError):
        s.timeout_is_terminal = False  # type: ignore[misc]


def test_strategy_equality_and_hash() -> None:
    assert get_reward("ours") == get_reward("ours")
    assert hash(get_reward("ours")) == hash(get_reward("ours"))
    assert get_reward("ours") != get_reward("ours", r_arrive=1.0)
    assert get_reward("ours").with_constants(r_arrive=1.0) == get_reward("ours", r_arrive=1.0)


def test_strategy_as_static_jit_argument() -> None:
    f = jax.jit(lambda strategy, x: strategy(x), static_argnums=0)
    inputs = make_inputs(gain=6.0, distance=2.0, ranges_norm=front_ranges(0.3), v=0.4, omega=-0.5)
    assert float(f(get_reward("ours"), inputs)) == pytest.approx(3.2, abs=1e-6)


def _user_fn(inputs: RewardInputs, c: Any) -> jax.Array:
    """A user reward: k * v - distance, with its own arrival and collision values."""
    otherwise = c["k"] * inputs.v - inputs.distance
    return outcome_reward(inputs, otherwise, r_arrive=c["bonus"], r_collision=c["crash"])


def test_register_round_trip(cleanup_registry: list[str]) -> None:
    cleanup_registry.append("user_test")
    returned = register_reward(
        "user_test",
        _user_fn,
        timeout_is_terminal=True,
        constants={"k": 2.0, "bonus": 5.0, "crash": -4.0},
    )
    assert "user_test" in available_rewards()
    s = get_reward("user_test")
    assert s == returned
    assert s.name == "user_test" and s.timeout_is_terminal is True
    assert value(s, make_inputs(v=0.5, distance=0.25)) == pytest.approx(0.75, abs=1e-6)
    assert value(s, make_inputs(reached=True)) == 5.0
    assert value(s, make_inputs(collided=True)) == -4.0
    s3 = get_reward("user_test", k=3.0)
    assert value(s3, make_inputs(v=0.5, distance=0.25)) == pytest.approx(1.25, abs=1e-6)
    with pytest.raises(ValueError, match="zzz"):
        get_reward("user_test", zzz=1.0)

    batch = random_batch(8, seed=3)
    got = np.asarray(jax.jit(jax.vmap(s))(batch))
    assert got.shape == (8,) and got.dtype == np.float32
    v, d = np.asarray(batch.v), np.asarray(batch.distance)
    expected = np.where(
        np.asarray(batch.collided), -4.0, np.where(np.asarray(batch.reached), 5.0, 2.0 * v - d)
    )
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-6)


def test_register_duplicate_and_overwrite(cleanup_registry: list[str]) -> None:
    cleanup_registry.append("user_dup")
    register_reward(
        "user_dup",
        _user_fn,
        timeout_is_terminal=False,
        constants={"k": 1.0, "bonus": 1.0, "crash": -1.0},
    )
    with pytest.raises(ValueError, match="user_dup"):
        register_reward("user_dup", _user_fn, timeout_is_terminal=False)
    with pytest.raises(ValueError, match="ours"):
        register_reward("ours", _user_fn, timeout_is_terminal=True)
    register_reward(
        "user_dup",
        lambda inputs, c: jnp.float32(7.0) + 0 * inputs.v,
        timeout_is_terminal=True,
        overwrite=True,
    )
    s = get_reward("user_dup")
    assert s.timeout_is_terminal is True and dict(s.constants) == {}
    assert value(s, make_inputs()) == 7.0
    with pytest.raises(ValueError, match="none"):
        get_reward("user_dup", k=1.0)


def test_register_bad_arguments() -> None:
    with pytest.raises(ValueError):
        register_reward("", _user_fn, timeout_is_terminal=False)
    with pytest.raises(TypeError):
        register_reward("user_bad", 3, timeout_is_terminal=False)  # type: ignore[arg-type]
    assert "user_bad" not in available_rewards()


# ----------------------------------------------------------------------------- jit and batching


@pytest.mark.parametrize("name", BUILTINS)
def test_jit_matches_eager_and_vmap_matches_loop(name: str) -> None:
    s = get_reward(name)
    batch = random_batch(8, seed=1)
    eager = np.array([float(s(take(batch, i))) for i in range(8)], np.float32)
    jitted_one = np.array([float(jax.jit(s)(take(batch, i))) for i in range(2)], np.float32)
    np.testing.assert_allclose(jitted_one, eager[:2], rtol=1e-6, atol=1e-6)
    vmapped = np.asarray(jax.jit(jax.vmap(s))(batch))
    np.testing.assert_allclose(vmapped, eager, rtol=1e-6, atol=1e-5)
    direct = np.asarray(s(batch))  # leading batch dimensions without vmap
    assert direct.dtype == np.float32
    np.testing.assert_allclose(direct, eager, rtol=1e-6, atol=1e-5)
