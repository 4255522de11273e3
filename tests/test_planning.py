"""The global planner (`jaxnav.planning`) and the evaluation under it (`--guide-lookahead`)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.config import EVAL_ENV
from jaxnav.evaluation import Evaluator
from jaxnav.maps import Map
from jaxnav.planning import (
    SIGHT_MARGIN_M,
    WaypointTable,
    cell_of,
    clearance_m,
    path_distance,
    waypoints_from,
)

RES = 0.1


def walled(width_m: float, height_m: float) -> np.ndarray:
    """[H, W] occupancy of an empty box with a one-cell border wall."""
    occ = np.zeros((round(height_m / RES), round(width_m / RES)), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    return occ


def door_map() -> Map:
    """10 x 6 m, split at x = 5 m by a wall from the floor to y = 4.5 m: the way from the left
    half to the right one goes over the wall's top end."""
    occ = walled(10.0, 6.0)
    occ[: round(4.5 / RES), 49:51] = True
    return Map(occ, RES, (0.0, 0.0), "door")


def test_open_space_distance_is_the_straight_line():
    m = Map(walled(12.0, 12.0), RES, (0.0, 0.0), "open")
    dist = path_distance(m, (6.05, 6.05), 0.175)
    r, c = cell_of(m, np.array([3.05, 6.05]))
    assert dist[r, c] == pytest.approx(3.0, abs=1e-4)  # 30 straight cells, far from walls
    r, c = cell_of(m, np.array([4.05, 4.05]))
    assert dist[r, c] == pytest.approx(2.0 * math.sqrt(2.0), abs=1e-4)  # 20 diagonal steps
    assert np.isinf(dist[0, 0])  # a wall cell: the disc does not fit


def test_clearance_is_to_the_nearest_wall_edge():
    m = Map(walled(4.0, 4.0), RES, (0.0, 0.0), "box")
    clear = clearance_m(m)
    assert clear[0, 5] == 0.0
    assert clear[20, 5] == pytest.approx(0.45, abs=1e-6)  # centre at x = 0.55 m, wall to 0.1


def test_the_path_goes_round_the_wall_and_the_waypoint_leads_there():
    m = door_map()
    start, goal = np.array([3.0, 2.0]), np.array([7.0, 2.0])
    dist = path_distance(m, goal, 0.175)
    r, c = cell_of(m, start)
    assert dist[r, c] > 2 * math.hypot(1.9, 2.5)  # to the wall's end and down again
    table = WaypointTable.build(m, goal, 0.175, lookahead_m=1.0)
    way = table.waypoint(start)
    assert way[1] > start[1] + 0.5  # heads up towards the wall's end, not at the goal
    assert np.linalg.norm(way - start) <= 1.0 + RES
    # Walking from waypoint to waypoint arrives, and never crosses the wall.
    xy = start.copy()
    for _ in range(200):
        step = table.waypoint(xy) - xy
        if np.linalg.norm(step) < 0.05:
            break
        xy = xy + step * min(1.0, 0.2 / np.linalg.norm(step))
        assert not (4.9 <= xy[0] <= 5.1 and xy[1] < 4.5)
    assert np.linalg.norm(xy - goal) < 0.05


def segment_cells(a: int, b: int, w: int, samples: int = 200) -> np.ndarray:
    """Flat indices of the cells a straight segment between two cells' centres crosses."""
    t = np.linspace(0.0, 1.0, samples)
    rows = np.rint(a // w + (b // w - a // w) * t).astype(int)
    cols = np.rint(a % w + (b % w - a % w) * t).astype(int)
    return rows * w + cols


def test_in_sight_the_straight_run_to_each_waypoint_keeps_the_discs_clearance():
    m = door_map()
    goal, radius = (7.0, 2.0), 0.175
    h, w = m.shape
    clear = clearance_m(m).ravel()
    fits = clear > radius  # the disc touches nothing on these cells
    reachable = np.isfinite(path_distance(m, goal, radius)).ravel()
    blind = WaypointTable.build(m, goal, radius, 2.0, in_sight=False).table.ravel()
    sight = WaypointTable.build(m, goal, radius, 2.0).table.ravel()
    cut = 0
    for cell in np.nonzero(reachable & (clear > radius + SIGHT_MARGIN_M))[0]:
        assert fits[segment_cells(cell, sight[cell], w)].all() or _one_step(cell, sight[cell], w)
        cut += not fits[segment_cells(cell, blind[cell], w)].all()
    assert cut > 20  # without the test some straight runs cut the wall's end
    # Where the whole lookahead is in sight the two agree.
    assert (sight == blind).mean() > 0.8


def _one_step(a: int, b: int, w: int) -> bool:
    return abs(a // w - b // w) <= 1 and abs(a % w - b % w) <= 1


def test_near_the_goal_the_waypoint_is_the_goal_itself():
    m = Map(walled(8.0, 8.0), RES, (0.0, 0.0), "open")
    goal = np.array([4.03, 4.07])
    table = WaypointTable.build(m, goal, 0.175, lookahead_m=2.0)
    np.testing.assert_array_equal(table.waypoint(np.array([3.0, 3.5])), goal)
    far = table.waypoint(np.array([1.0, 4.05]))
    assert 1.8 <= np.linalg.norm(far - np.array([1.0, 4.05])) <= 2.0 + RES


def test_a_sealed_room_takes_the_nearest_reachable_waypoint():
    occ = walled(8.0, 4.0)
    occ[:, 39:41] = True  # a full wall: the right half cannot reach the left one
    m = Map(occ, RES, (0.0, 0.0), "sealed")
    table = WaypointTable.build(m, (2.0, 2.0), 0.175, lookahead_m=1.0)
    assert np.isinf(path_distance(m, (2.0, 2.0), 0.175)[cell_of(m, np.array([6.0, 2.0]))])
    way = table.waypoint(np.array([6.0, 2.0]))  # from beyond the wall: the near side's waypoint
    assert way[0] < 4.0


def test_numpy_and_jitted_lookups_agree():
    m = door_map()
    goals = [(7.0, 2.0), (1.0, 5.0)]
    tables = np.stack([WaypointTable.build(m, g, 0.175, 1.5).table for g in goals])
    rng = np.random.default_rng(0)
    xy = rng.uniform([0.2, 0.2], [9.8, 5.8], size=(64, 2)).astype(np.float32)
    which = rng.integers(0, 2, size=64)
    goal = np.asarray(goals, np.float32)[which]
    want = waypoints_from(tables, m.origin, RES, goal, xy, np, which)
    fn = jax.jit(lambda t, g, p, k: waypoints_from(t, m.origin, RES, g, p, jnp, k))
    got = fn(jnp.asarray(tables), jnp.asarray(goal), jnp.asarray(xy), jnp.asarray(which))
    np.testing.assert_allclose(np.asarray(got), want, atol=1e-5)
    for t in range(2):  # the one-table lookup is the same
        one = WaypointTable.build(m, goals[t], 0.175, 1.5).waypoint(xy[which == t])
        np.testing.assert_allclose(one, want[which == t], atol=1e-5)


def head_for_goal(obs):
    """A policy that turns to the goal it observes now and drives at it (physical actions)."""
    bearing = obs[:, 1] * jnp.pi
    w = jnp.clip(3.0 * bearing, -EVAL_ENV.w_max, EVAL_ENV.w_max)
    v = EVAL_ENV.v_max * jnp.clip(jnp.cos(bearing), 0.0, 1.0) ** 4
    return jnp.stack([v, w], axis=1)


PAIRS = [np.array([[[3.0, 2.0], [7.0, 2.0]]])]


def test_the_guided_rollout_gets_round_the_wall():
    cfg = EVAL_ENV.replace(max_steps=300)
    plain = Evaluator(head_for_goal, [door_map()], cfg, trials=4, pairs=PAIRS)()
    guided = Evaluator(head_for_goal, [door_map()], cfg, trials=4, pairs=PAIRS, guide_lookahead=1)()
    assert plain["door"]["success_rate"] == 0.0  # straight at the goal: into the wall
    assert guided["door"]["success_rate"] == 1.0
    assert guided["door"]["guide_lookahead_m"] == 1.0
    assert "guide_lookahead_m" not in plain["door"]


def test_maps_of_different_sizes_share_one_compiled_guided_rollout():
    small = Map(walled(6.0, 4.0), RES, (0.0, 0.0), "small")
    pairs = [PAIRS[0], np.array([[[1.0, 1.0], [5.0, 3.0]], [[5.0, 1.0], [1.0, 3.0]]])]
    cfg = EVAL_ENV.replace(max_steps=300)
    both = Evaluator(
        head_for_goal, [door_map(), small], cfg, trials=4, pairs=pairs, guide_lookahead=1
    )
    records = both()
    assert both.rollout._cache_size() == 1
    alone = Evaluator(head_for_goal, [small], cfg, trials=4, pairs=pairs[1:], guide_lookahead=1)
    assert records["small"]["per_pair"] == alone()["small"]["per_pair"]  # padding changes nothing
    assert records["door"]["success_rate"] == 1.0


def test_the_stacked_past_frames_hold_the_waypoints_too():
    """With a history, frame k of the observation at step t is frame 0 of step t - k (the
    first one repeated before the start), as on a robot whose stack got the waypoints."""
    cfg = EVAL_ENV.replace(max_steps=8, obs_history=3, history_stride=1)
    seen = []

    def policy(obs):
        jax.debug.callback(lambda o: seen.append(np.asarray(o)), obs[0], ordered=True)
        return head_for_goal(obs)

    Evaluator(policy, [door_map()], cfg, trials=1, pairs=PAIRS, guide_lookahead=1.0)()
    fd = cfg.frame_dim
    frames = np.stack(seen).reshape(len(seen), 3, fd)
    assert len(frames) == 8
    for t in range(len(frames)):
        for k in (1, 2):
            np.testing.assert_array_equal(frames[t, k], frames[max(t - k, 0), 0])
    assert frames[0, 0, 1] > 0.25  # the first waypoint lies up and left of the goal's bearing 0


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_an_impossible_lookahead_is_refused_naming_the_flag(bad):
    from jaxnav.config import ConfigError, EvalConfig

    with pytest.raises(ConfigError, match="--guide-lookahead must be >= 0 metres"):
        EvalConfig(actor="default", map=("maps/test_1.yaml",), guide_lookahead=bad)
    with pytest.raises(ValueError, match="lookahead_m must be > 0"):
        WaypointTable.build(door_map(), (7.0, 2.0), 0.175, lookahead_m=0.0)
