"""Evaluation protocol: exact binomial intervals, keyed trials cycling pairs, scripted policies."""

from __future__ import annotations

import itertools
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import binomtest

from jaxnav.config import EnvConfig
from jaxnav.env import make_env
from jaxnav.evaluation import (
    CI_LEVELS,
    Evaluator,
    check_pairs,
    clopper_pearson,
    default_pairs,
    enclosing_radius,
    evaluate_policy,
    pair_interval,
    pairs_for,
    rate_record,
    start_headings,
    trial_chunk_size,
    trial_keys,
    trial_order,
)
from jaxnav.maps import Map, save_map, save_pairs

CFG = EnvConfig(max_steps=250)
TRIALS = 30
# 15 hand-made pairs in the middle of the 8x8 m room: a 1 m turning circle never reaches a wall.
PAIRS = np.array(
    [
        [[3.44, 3.77], [4.98, 3.73]],
        [[4.15, 2.58], [4.76, 4.11]],
        [[4.75, 3.34], [3.96, 5.44]],
        [[5.38, 4.67], [4.12, 3.33]],
        [[2.98, 5.41], [4.05, 2.85]],
        [[2.62, 4.09], [3.88, 2.69]],
        [[4.42, 5.06], [4.28, 3.28]],
        [[2.94, 4.96], [4.55, 4.86]],
        [[3.07, 4.91], [3.07, 2.74]],
        [[3.32, 2.52], [4.44, 4.66]],
        [[5.01, 3.35], [3.15, 4.42]],
        [[4.92, 5.39], [2.95, 3.95]],
        [[5.18, 3.77], [4.27, 2.57]],
        [[5.49, 3.23], [3.27, 2.72]],
        [[3.27, 4.79], [4.59, 2.89]],
    ]
)


def open_room(
    name: str = "open", origin: tuple[float, float] = (0.0, 0.0), cells: int = 160
) -> Map:
    """`cells` x `cells` at 0.05 m (8x8 m by default) with one-cell border walls only."""
    occ = np.zeros((cells, cells), bool)
    occ[0] = occ[-1] = occ[:, 0] = occ[:, -1] = True
    return Map(occ, 0.05, origin, name=name)


def to_goal(obs: jax.Array) -> jax.Array:
    """Drive at full speed, turning towards the goal bearing."""
    bearing = obs[:, 1] * jnp.pi
    return jnp.stack([jnp.full_like(bearing, 0.5), jnp.clip(2.0 * bearing, -1.0, 1.0)], axis=1)


def spin(obs: jax.Array) -> jax.Array:
    """Turn in place."""
    return jnp.tile(jnp.array([0.0, 1.0]), (obs.shape[0], 1))


def circle(obs: jax.Array) -> jax.Array:
    """Drive a 2.5 m radius circle."""
    return jnp.tile(jnp.array([0.5, 0.2]), (obs.shape[0], 1))


def straight(obs: jax.Array) -> jax.Array:
    """Drive straight ahead at full speed."""
    return jnp.tile(jnp.array([0.5, 0.0]), (obs.shape[0], 1))


def check_totals(rec: dict) -> None:
    """Rates, counts and per-pair counts agree; the record is JSON-able."""
    n = rec["trials"]
    assert rec["successes"] + rec["collisions"] + rec["timeouts"] == n
    assert rec["success_rate"] == rec["successes"] / n
    assert rec["collision_rate"] == rec["collisions"] / n
    assert rec["timeout_rate"] == rec["timeouts"] / n
    for key, field in (("trials", "trials"), ("successes", "successes")):
        assert sum(p[key] for p in rec["per_pair"]) == rec[field]
    assert sum(p["collisions"] for p in rec["per_pair"]) == rec["collisions"]
    assert sum(p["timeouts"] for p in rec["per_pair"]) == rec["timeouts"]
    assert rec["ci"] == rate_record(rec["successes"], n)["ci"]
    assert rec["collision_ci"] == rate_record(rec["collisions"], n)["ci"]
    assert rec["timeout_ci"] == rate_record(rec["timeouts"], n)["ci"]
    pairs = sum(1 for p in rec["per_pair"] if p["trials"])
    for level, (lo, hi) in rec["pair_ci"].items():
        assert (lo, hi) == pair_interval(rec["success_rate"], pairs, float(level))
        assert lo <= rec["success_rate"] <= hi
    json.dumps({k: v for k, v in rec.items() if k != "paths"})


# --------------------------------------------------------------------------- statistics


def test_clopper_pearson_known_value() -> None:
    rec = rate_record(182, 200)
    assert rec["rate"] == pytest.approx(0.91)
    # The exact 90% interval is [0.86946, 0.94102]; the 95% one is wider.
    np.testing.assert_allclose(rec["ci"]["0.90"], [0.86946, 0.94102], atol=1e-5)
    np.testing.assert_allclose(rec["ci"]["0.95"], [0.86149, 0.94579], atol=1e-5)
    assert set(rec["ci"]) == {"0.90", "0.95", "0.99"}


@pytest.mark.parametrize("k, n", [(0, 10), (10, 10), (3, 17), (182, 200), (0, 1), (1, 1)])
def test_clopper_pearson_matches_scipy_binomtest(k: int, n: int) -> None:
    for level in CI_LEVELS:
        ref = binomtest(k, n).proportion_ci(confidence_level=level, method="exact")
        lo, hi = clopper_pearson(k, n, level)
        assert lo == pytest.approx(ref.low, abs=1e-6) and hi == pytest.approx(ref.high, abs=1e-6)
    assert clopper_pearson(0, n)[0] == 0.0 and clopper_pearson(n, n)[1] == 1.0


def test_pair_interval_takes_the_pairs_as_the_samples() -> None:
    """All-or-nothing pairs (11 of 15 solved, 33 trials each): the pair interval is the exact
    interval of 11 in 15, far wider than the one over the 495 trials; a fractional count sits
    between its whole neighbours; 15 of 15 keeps a lower bound below 1."""
    for level in CI_LEVELS:
        assert pair_interval(11 / 15, 15, level) == pytest.approx(clopper_pearson(11, 15, level))
    lo, hi = pair_interval(11 / 15, 15)
    t_lo, t_hi = clopper_pearson(11 * 33, 15 * 33)
    assert hi - lo > 3 * (t_hi - t_lo)
    mid = pair_interval(11.5 / 15, 15)
    assert pair_interval(11 / 15, 15)[0] < mid[0] < pair_interval(12 / 15, 15)[0]
    assert pair_interval(1.0, 15) == pytest.approx((clopper_pearson(15, 15)[0], 1.0))
    assert pair_interval(0.0, 15) == pytest.approx((0.0, clopper_pearson(0, 15)[1]))
    with pytest.raises(ValueError):
        pair_interval(0.5, 0)


def test_clopper_pearson_rejects_bad_input() -> None:
    for args in ((3, 2, 0.95), (-1, 5, 0.95), (0, 0, 0.95), (1, 5, 1.0)):
        with pytest.raises(ValueError):
            clopper_pearson(*args)


def test_enclosing_radius_against_brute_force() -> None:
    assert enclosing_radius([[1.0, 2.0]] * 5) == 0.0
    assert enclosing_radius([[0, 0], [3, 4]]) == pytest.approx(2.5)
    s = 2.0  # equilateral triangle: circumradius s / sqrt(3)
    tri = [[0, 0], [s, 0], [s / 2, s * math.sqrt(3) / 2]]
    assert enclosing_radius(tri) == pytest.approx(s / math.sqrt(3))
    assert enclosing_radius([[0, 0], [1, 0], [2, 0], [4, 0]]) == pytest.approx(2.0)  # collinear
    rng = np.random.default_rng(0)
    for _ in range(5):
        pts = rng.normal(size=(9, 2))
        best = np.inf
        for i, j in itertools.combinations(range(9), 2):  # circles on two or three points
            c = (pts[i] + pts[j]) / 2
            r = np.linalg.norm(pts - c, axis=1).max()
            best = min(best, r)
        for i, j, k in itertools.combinations(range(9), 3):
            a, b, c = pts[i], pts[j], pts[k]
            d = 2 * ((b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0])
            if abs(d) < 1e-12:
                continue
            b2, c2 = np.sum((b - a) ** 2), np.sum((c - a) ** 2)
            u = np.array([(c - a)[1] * b2 - (b - a)[1] * c2, (b - a)[0] * c2 - (c - a)[0] * b2])
            centre = a + u / d
            best = min(best, np.linalg.norm(pts - centre, axis=1).max())
        assert enclosing_radius(pts) == pytest.approx(best, rel=1e-9)


# --------------------------------------------------------------------------- protocol pieces


def test_trial_keys_fold_the_trial_index_and_differ() -> None:
    keys = np.asarray(trial_keys(7, 20))
    for t in (0, 5, 19):
        np.testing.assert_array_equal(keys[t], jax.random.fold_in(jax.random.PRNGKey(7), t))
    assert len({tuple(k) for k in keys}) == 20
    heads = np.asarray(start_headings(jnp.asarray(keys)))
    assert len(np.unique(heads)) == 20 and np.all((heads >= -np.pi) & (heads < np.pi))
    np.testing.assert_array_equal(np.asarray(trial_keys(7, 5)), keys[:5])  # prefix-stable


def test_pairs_file_beside_the_map_else_default_pairs(tmp_path) -> None:
    room = open_room()
    yaml_path = save_map(room, tmp_path / "room.yaml")
    other = open_room("other")
    env, params = make_env([other, room], CFG)
    drawn = pairs_for(yaml_path, env, params, map_id=1)
    assert drawn.shape == (15, 2, 2)
    np.testing.assert_array_equal(drawn, default_pairs(env, params, 1))
    assert np.all(np.linalg.norm(drawn[:, 0] - drawn[:, 1], axis=1) >= CFG.min_goal_distance)
    check_pairs(env, params, 1, drawn, "room")  # starts are collision-free
    env1, params1 = make_env([room], CFG)  # same map alone in a bank: same pairs
    np.testing.assert_allclose(default_pairs(env1, params1, 0), drawn, atol=1e-6)
    save_pairs(tmp_path / "room.pairs.yaml", PAIRS[:4])
    np.testing.assert_allclose(pairs_for(yaml_path, env, params, map_id=1), PAIRS[:4])
    with pytest.raises(ValueError, match="overlaps"):
        check_pairs(env, params, 1, [[[0.1, 4.0], [4.0, 4.0]]], "room")


# --------------------------------------------------------------------------- scripted policies


def test_driving_at_the_goal_always_succeeds_and_trials_cycle_pairs(tmp_path) -> None:
    yaml_path = save_map(open_room(), tmp_path / "open.yaml")
    pairs_file = save_pairs(tmp_path / "open.pairs.yaml", PAIRS)  # found beside the map
    rec = evaluate_policy(to_goal, [yaml_path], CFG, trials=TRIALS, record_paths=TRIALS)["open"]
    check_totals(rec)
    assert rec["pairs_file"] == str(pairs_file) and rec["seed"] == 0
    assert (rec["trials"], rec["successes"], rec["stuck"]) == (TRIALS, TRIALS, 0)
    assert rec["ci"]["0.95"] == list(clopper_pearson(TRIALS, TRIALS, 0.95))
    assert [p["trials"] for p in rec["per_pair"]] == [2] * 15
    assert [p["successes"] for p in rec["per_pair"]] == [2] * 15
    np.testing.assert_allclose([p["start"] for p in rec["per_pair"]], PAIRS[:, 0])
    # Trial t starts at pair t mod 15 with the heading drawn from its own key.
    paths = rec["paths"]
    t = np.arange(TRIALS)
    np.testing.assert_allclose(paths["start"][:, :2], PAIRS[t % 15, 0], atol=1e-5)
    np.testing.assert_allclose(paths["goal"], PAIRS[t % 15, 1], atol=1e-5)
    heads = np.asarray(start_headings(trial_keys(0, TRIALS)))
    np.testing.assert_allclose(paths["start"][:, 2], heads, atol=1e-6)
    # Recorded paths end within the goal radius at the pre-reset pose; lengths agree.
    steps = paths["valid"].sum(axis=1) - 1
    lengths = []
    for k in range(TRIALS):
        xy = paths["xy"][k, : steps[k] + 1].astype(np.float64)
        np.testing.assert_allclose(xy[0], PAIRS[k % 15, 0], atol=1e-5)
        assert np.linalg.norm(xy[-1] - PAIRS[k % 15, 1]) <= CFG.goal_radius + 1e-5
        seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        assert np.all(seg <= 0.25 + 1e-5) and seg[-1] > 0  # the final (partial) move counts
        lengths.append(seg.sum())
    assert rec["mean_path_length_success"] == pytest.approx(np.mean(lengths), rel=1e-5)
    assert rec["mean_steps_success"] == pytest.approx(steps.mean())
    assert paths["outcome"] == ["success"] * TRIALS


def test_spinning_in_place_times_out_stuck_on_every_map() -> None:
    maps = [open_room(), open_room("shifted", origin=(10.0, -3.0))]
    out = evaluate_policy(spin, maps, CFG, trials=TRIALS, seed=1, pairs=[PAIRS, None])
    assert list(out) == ["open", "shifted"]
    for rec in out.values():
        check_totals(rec)
        assert (rec["timeouts"], rec["stuck"], rec["successes"]) == (TRIALS, TRIALS, 0)
        assert rec["mean_steps_success"] is None and rec["mean_path_length_success"] is None
        assert rec["timeout_ci"]["0.99"][1] == 1.0 and rec["ci"]["0.99"][0] == 0.0
    starts = np.array([p["start"] for p in out["shifted"]["per_pair"]])  # default pairs
    assert starts.shape == (15, 2) and out["shifted"]["pairs_file"] is None
    assert np.all((starts > [10.0, -3.0]) & (starts < [18.0, 5.0]))


def test_driving_straight_ahead_hits_the_walls() -> None:
    rec = evaluate_policy(
        straight, [open_room()], CFG, trials=TRIALS, seed=0, pairs=[PAIRS], record_paths=TRIALS
    )["open"]
    check_totals(rec)
    # Reference: 0.05 m sub-steps along the start heading; a wall is hit when the 0.175 m disc
    # touches the one-cell border (centre x or y <= 0.225 or >= 7.775), checked before the goal.
    heads = np.asarray(start_headings(trial_keys(0, TRIALS)), np.float64)
    expected, expected_steps = [], []
    for t in range(TRIALS):
        start, goal = PAIRS[t % 15]
        p = start + 0.05 * np.arange(1, 400)[:, None] * [np.cos(heads[t]), np.sin(heads[t])]
        hit = np.argmax(np.any((p <= 0.225) | (p >= 7.775), axis=1))
        near = np.linalg.norm(p - goal, axis=1) <= CFG.goal_radius
        first = np.argmax(near) if near.any() else len(p)
        expected.append("success" if first < hit else "collision")
        expected_steps.append(math.ceil((min(first, hit) + 1) / 5))
    assert rec["paths"]["outcome"] == expected
    np.testing.assert_array_equal(rec["paths"]["valid"].sum(axis=1) - 1, expected_steps)
    assert (rec["successes"], rec["collisions"], rec["timeouts"]) == (2, 28, 0)
    assert [t for t in range(TRIALS) if expected[t] == "success"] == [12, 21]
    assert rec["stuck"] == 0


def test_circling_far_from_one_point_is_a_timeout_but_not_stuck() -> None:
    # 12x12 m room; from its centre a 2.5 m circle stays inside and never comes near the goals.
    pairs = [[[6.0, 6.0], g] for g in ([10.5, 10.5], [1.5, 1.5], [1.5, 10.5], [10.5, 1.5])]
    rec = evaluate_policy(circle, [open_room("big", cells=240)], CFG, trials=8, pairs=[pairs])
    check_totals(rec["big"])
    assert (rec["big"]["timeouts"], rec["big"]["stuck"]) == (8, 0)


@pytest.mark.parametrize("fidelity", ["default", "realistic"])
def test_final_pose_is_the_pre_reset_pose_the_rollout_measures_to(fidelity: str) -> None:
    """`info["final_pose"]`, which the rollout measures path lengths and terminal positions to,
    is the pose `NavEnv.integrate` moves to, before the auto-reset: equal to the next state's
    pose where the episode goes on, and replaced by the reset where it ended."""
    from jaxnav.config import fidelity_config

    cfg = fidelity_config(fidelity, CFG.replace(max_steps=3))
    env, params = make_env([open_room()], cfg)
    # A wall behind (collision), the goal ahead (success), open space (timeout at step 3).
    poses = jnp.array([[0.45, 4.0, np.pi], [4.0, 4.0, 0.0], [4.0, 2.0, np.pi / 2]], jnp.float32)
    goals = jnp.array([[4.0, 6.0], [4.3, 4.0], [6.0, 6.0]], jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    reset_to = jax.jit(jax.vmap(env.reset_to, in_axes=(0, None, None, 0, 0)), static_argnums=2)
    _, state = reset_to(keys, params, 0, poses, goals)
    action = jnp.tile(jnp.array([0.5, 0.0], jnp.float32), (3, 1))
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    integrate = jax.jit(jax.vmap(env.integrate, in_axes=(0, 0, None)))
    first = np.full(3, "", object)  # how each robot's first episode ended
    for i in range(3):
        moved = integrate(state, action, params)[0]
        _, nxt, _, _, _, info = step(jax.random.split(keys[i], 3), state, action, params)
        done = np.asarray(info["success"] | info["collision"] | info["timeout"])
        final = np.asarray(info["final_pose"])
        assert final.shape == (3, 3) and final.dtype == np.float32
        np.testing.assert_allclose(final, np.asarray(moved), atol=1e-6)
        np.testing.assert_array_equal(final[~done], np.asarray(nxt.pose)[~done])
        if done.any():  # those robots restarted elsewhere
            assert not np.allclose(final[done, :2], np.asarray(nxt.pose)[done, :2])
        for name in ("collision", "success", "timeout"):
            hit = np.asarray(info[name]) & (first == "")
            first[hit] = name
        state = nxt
    assert first.tolist() == ["collision", "success", "timeout"]


def test_trial_chunks_are_balanced_and_group_pairs() -> None:
    assert trial_chunk_size(0, 200) == 200 and trial_chunk_size(500, 200) == 200
    assert trial_chunk_size(32, 200) == 29  # 7 chunks of 29 (3 padded), not 32 + 32 + ... + 8
    assert trial_chunk_size(8, 30) == 8
    pair = np.arange(30) % 15
    order = trial_order(pair, 4)
    assert sorted(order) == list(range(30))
    assert list(order[:4]) == [0, 1, 2, 3]  # the recorded trials lead, in order
    assert list(pair[order[4:]]) == sorted(pair[4:])  # the rest grouped by pair


@pytest.mark.parametrize("record", [0, 10])
def test_chunked_trials_match_one_call(record: int) -> None:
    # Mixed outcomes (straight ahead: 2 successes, 28 collisions at various steps); 4 chunks of 8
    # (2 padded slots), the recorded paths spanning two chunks.
    def run(chunk: int) -> dict:
        ev = Evaluator(straight, [open_room()], CFG, TRIALS, 0, [PAIRS], record, trial_chunk=chunk)
        return ev(None)["open"]

    whole, parts = run(0), run(8)
    whole_paths, parts_paths = whole.pop("paths", None), parts.pop("paths", None)
    assert parts == whole
    if record:
        assert parts_paths["outcome"] == whole_paths["outcome"]
        for key in ("xy", "valid", "start", "goal"):
            np.testing.assert_array_equal(parts_paths[key], whole_paths[key])
        assert len(parts_paths["outcome"]) == record
