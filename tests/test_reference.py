"""The NumPy references: the oracle on hand-drawn maps; the vectorised env against the oracle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jaxnav.config import EnvConfig
from jaxnav.maps import Map
from jaxnav.reference import (
    MapTables,
    RefRobot,
    RefVecEnv,
    beam_offsets,
    knowledge_shape,
    ref_collides,
    ref_known_cells,
    ref_lidar,
    ref_move,
    ref_observation,
    sample_start_goal,
    vec_collides,
    vec_known_cells,
    vec_lidar,
    wrap_angle,
)

CFG = EnvConfig()
RES = 0.1
ORIGIN = (-1.0, -2.0)  # a 40 x 40 cell image covers x in [-1, 3], y in [-2, 2]


def grid(h: int = 40, w: int = 40) -> np.ndarray:
    """An all-free occupancy array (row 0 = bottom)."""
    return np.zeros((h, w), bool)


def wall_map(gap_row: int | None = None) -> Map:
    """Column 30 (x in [2.0, 2.1]) occupied over the full height, optionally with a one-cell gap."""
    occ = grid()
    occ[:, 30] = True
    if gap_row is not None:
        occ[gap_row, 30] = False
    return Map(occupied=occ, resolution=RES, origin=ORIGIN)


def box_map(seed: int = 0, size_m: float = 6.0, res: float = 0.05, n_boxes: int = 8) -> Map:
    """A random box map: free room of size_m, some axis-aligned boxes."""
    rng = np.random.default_rng(seed)
    n = int(round(size_m / res))
    occ = np.zeros((n, n), bool)
    for _ in range(n_boxes):
        bw, bh = rng.integers(int(0.2 / res), int(1.0 / res), 2)
        i, j = rng.integers(0, n - bh), rng.integers(0, n - bw)
        occ[i : i + bh, j : j + bw] = True
    return Map(occupied=occ, resolution=res, origin=(-1.3, 0.7), name="boxes")


def angles(theta: float, cfg: EnvConfig = CFG) -> np.ndarray:
    """World angles of all beams."""
    return theta + beam_offsets(cfg)


# ---------------------------------------------------------------------------------------- LiDAR


def test_beam_layout() -> None:
    """684 beams from -135 to +135 degrees, beam 0 rightmost."""
    off = np.degrees(beam_offsets(CFG))
    assert off.shape == (684,)
    assert off[0] == pytest.approx(-135.0) and off[-1] == pytest.approx(135.0)
    assert np.all(np.diff(off) > 0)


def test_wall_at_known_distance() -> None:
    """A wall face at x = 2.0 gives (2.0 - x) / cos(a) for every beam that meets it."""
    m = wall_map()
    k0 = 100
    x, y = 0.37, -0.13
    th = -beam_offsets(CFG)[k0]  # beam k0 points exactly along +x
    r = ref_lidar(m, (x, y, th), CFG)
    assert r[k0] == pytest.approx(2.0 - x, abs=1e-12)
    a = angles(th)
    sel = np.abs(a) < math.radians(30)
    assert sel.sum() > 100
    np.testing.assert_allclose(r[sel], (2.0 - x) / np.cos(a[sel]), atol=1e-9)


def test_beam_through_one_cell_gap() -> None:
    """Through a one-cell gap (row 20, y in [0, 0.1]) the beam reaches the image edge; a tilted one
    hits the wall."""
    m = wall_map(gap_row=20)
    x, y = 0.37, 0.05
    k0 = 200
    th = -beam_offsets(CFG)[k0]
    r = ref_lidar(m, (x, y, th), CFG)
    assert r[k0] == pytest.approx(3.0 - x, abs=1e-12)  # image edge at x = 3
    k1 = k0 + 13  # about 5.1 degrees up: at x = 2 the ray is at y ~ 0.2, above the gap
    a1 = angles(th)[k1]
    assert y + (2.0 - x) * math.tan(a1) > 0.1
    assert r[k1] == pytest.approx((2.0 - x) / math.cos(a1), abs=1e-9)
    # without the gap the straight beam stops at the wall
    assert ref_lidar(wall_map(), (x, y, th), CFG)[k0] == pytest.approx(2.0 - x, abs=1e-12)


def rect_distance(x: float, y: float, a: np.ndarray, lo: tuple, hi: tuple) -> np.ndarray:
    """Distance along each direction a from (x, y) to the boundary of the rectangle [lo, hi]."""
    ux, uy = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore"):
        tx = np.where(ux > 0, (hi[0] - x) / ux, np.where(ux < 0, (lo[0] - x) / ux, np.inf))
        ty = np.where(uy > 0, (hi[1] - y) / uy, np.where(uy < 0, (lo[1] - y) / uy, np.inf))
    return np.minimum(tx, ty)


def test_empty_map_reaches_image_edge() -> None:
    """In an empty image every beam stops at the image edge at the geometric distance."""
    m = Map(occupied=grid(), resolution=RES, origin=ORIGIN)
    for pose in [(0.37, -0.13, 0.4), (2.71, 1.62, -2.9), (-0.5, -1.7, math.pi)]:
        r = ref_lidar(m, pose, CFG)
        expect = rect_distance(pose[0], pose[1], angles(pose[2]), (-1.0, -2.0), (3.0, 2.0))
        np.testing.assert_allclose(r, expect, atol=1e-9)


def test_empty_map_max_range() -> None:
    """With every edge farther than 20 m all beams read max range."""
    m = Map(occupied=np.zeros((120, 120), bool), resolution=0.5, origin=(0.0, 0.0))
    r = ref_lidar(m, (30.1, 29.8, 0.7), CFG)
    assert np.all(r == CFG.max_range)


def test_start_cell_occupied_and_noise() -> None:
    """Range 0 from an occupied start cell; noise is added and clipped to [0, max_range]."""
    m = wall_map()
    assert np.all(ref_lidar(m, (2.05, 0.0, 0.0), CFG) == 0.0)
    noise = np.full(CFG.num_beams, -0.004)
    assert np.all(ref_lidar(m, (2.05, 0.0, 0.0), CFG, noise) == 0.0)
    big = Map(occupied=np.zeros((120, 120), bool), resolution=0.5, origin=(0.0, 0.0))
    assert np.all(ref_lidar(big, (30.0, 30.0, 0.0), CFG, np.full(684, 0.004)) == CFG.max_range)
    r0 = ref_lidar(m, (0.37, -0.13, 0.0), CFG)
    r1 = ref_lidar(m, (0.37, -0.13, 0.0), CFG, np.full(684, 0.003))
    np.testing.assert_allclose(r1, r0 + 0.003)


# ------------------------------------------------------------------------------------ collision


@pytest.mark.parametrize("radius", [0.175, 0.26])
def test_collision_at_radius_from_wall_and_edge(radius: float) -> None:
    """Free at radius + 0.01 m from a wall face, an image edge or a corner; colliding at - 0.01."""
    m = wall_map()
    tab = MapTables(m, CFG.replace(radius=radius))
    cases = []
    for s, hit in ((0.01, False), (-0.01, True)):
        cases.append(((2.0 - radius - s, 0.03), hit))  # left face of the wall
        cases.append(((2.1 + radius + s, 0.03), hit))  # right face of the wall
        cases.append(((-1.0 + radius + s, 0.03), hit))  # left image edge
        cases.append(((0.5, 2.0 - radius - s), hit))  # top image edge
        cases.append(((0.5, -2.0 + radius + s), hit))  # bottom image edge
    for (x, y), hit in cases:
        assert ref_collides(m, x, y, radius) is hit, (x, y)
        assert bool(vec_collides(tab, np.array([x]), np.array([y]), radius)[0]) is hit
    occ = grid()
    occ[20, 20] = True  # x in [1.0, 1.1], y in [0.0, 0.1]
    corner = Map(occupied=occ, resolution=RES, origin=ORIGIN)
    for s, hit in ((0.01, False), (-0.01, True)):
        d = (radius + s) / math.sqrt(2)
        assert ref_collides(corner, 1.1 + d, 0.1 + d, radius) is hit
        assert ref_collides(corner, 1.0 - d, 0.0 - d, radius) is hit
    assert ref_collides(corner, 5.0, 0.0, radius)  # outside the image


# ----------------------------------------------------------------------------------- kinematics


def open_map() -> Map:
    """A free 10 x 10 m image at 0.1 m with a wall at x in [6.0, 6.1]."""
    occ = np.zeros((100, 100), bool)
    occ[:, 60] = True
    return Map(occupied=occ, resolution=RES, origin=(0.0, 0.0))


def test_spin_in_place_keeps_position() -> None:
    """v = 0 keeps x, y exactly; theta advances by omega * dt, wrapped."""
    m = open_map()
    (x, y, th), col, rch = ref_move(m, (3.0, 5.0, 0.0), (0.0, 1.0), (1.0, 1.0), CFG)
    assert (x, y) == (3.0, 5.0) and not col and not rch
    assert th == pytest.approx(0.5)
    (_, _, th), _, _ = ref_move(m, (3.0, 5.0, 3.1), (0.0, 5.0), (1.0, 1.0), CFG)
    assert th == pytest.approx(3.6 - 2 * math.pi)  # clipped to 1 rad/s, wrapped


def test_straight_drive_moves_v_dt() -> None:
    """A straight drive moves v * control_dt along the heading; actions are clipped."""
    m = open_map()
    (x, y, th), _, _ = ref_move(m, (3.0, 5.0, 0.0), (0.5, 0.0), (1.0, 1.0), CFG)
    assert (x, y, th) == pytest.approx((3.25, 5.0, 0.0))
    (x, y, _), _, _ = ref_move(m, (3.0, 5.0, math.pi / 3), (9.0, 0.0), (1.0, 1.0), CFG)
    assert (x, y) == pytest.approx((3.0 + 0.125, 5.0 + 0.25 * math.sin(math.pi / 3)))
    (x, y, _), _, _ = ref_move(m, (3.0, 5.0, 0.0), (-1.0, 0.0), (1.0, 1.0), CFG)
    assert (x, y) == (3.0, 5.0)


def test_goal_checked_after_each_substep() -> None:
    """The robot stops at the first sub-step within goal_radius (the 2nd of 5 here)."""
    m = open_map()
    (x, y, _), col, rch = ref_move(m, (3.0, 5.0, 0.0), (0.5, 0.0), (3.58, 5.0), CFG)
    assert rch and not col
    assert (x, y) == pytest.approx((3.1, 5.0))


def test_collision_before_goal_in_same_substep() -> None:
    """When one sub-step both collides and reaches the goal, it is a collision (pose kept)."""
    m = open_map()
    r = CFG.radius
    x0 = 6.0 - 0.1 - r + 0.005  # sub-step 1: clearance r + 0.045; sub-step 2: r - 0.005
    goal = (x0 + 0.58, 5.0)  # within goal_radius after sub-step 2
    (x, _, _), col, rch = ref_move(m, (x0, 5.0, 0.0), (0.5, 0.0), goal, CFG)
    assert col and not rch
    assert x == pytest.approx(x0 + 0.1)
    (x, _, _), col, rch = ref_move(m, (5.6, 5.0, 0.0), (0.5, 0.0), (9.0, 5.0), CFG)
    assert col and not rch and x == pytest.approx(5.85)  # the first colliding pose (5th)


# -------------------------------------------------------------------------- knowledge and obs


def room_map() -> Map:
    """A 3 x 3 m image at 0.1 m whose outer 0.5 m ring is wall: a 2 x 2 m room inside."""
    occ = np.ones((30, 30), bool)
    occ[5:25, 5:25] = False
    return Map(occupied=occ, resolution=RES, origin=(0.0, 0.0))


def test_known_cells_closed_room() -> None:
    """From inside a closed room a 360-degree scan knows every room cell and the side wall cells
    it hits, but not the wall's corner cells."""
    m = room_map()
    cfg = CFG.replace(fov_deg=360.0)
    pose = (1.52, 1.47, 0.3)
    ranges = ref_lidar(m, pose, cfg)
    known = ref_known_cells(m, pose, ranges, cfg)
    assert knowledge_shape(m, cfg) == (6, 6)
    expect = np.zeros((6, 6), bool)
    expect[1:5, :] = True
    expect[:, 1:5] = True
    np.testing.assert_array_equal(known, expect)
    robot = RefRobot(m, cfg)
    robot.reset(pose, (1.0, 1.0))
    np.testing.assert_array_equal(robot.known, expect)
    *_, gain = robot.step((0.0, 1.0))
    assert gain == 0  # nothing new to know


def test_known_cells_max_range_beam() -> None:
    """A single max-range beam knows the cells along its 20 m segment, including its end cell."""
    m = Map(occupied=np.zeros((120, 120), bool), resolution=0.5, origin=(0.0, 0.0))
    cfg = CFG.replace(num_beams=1, beam_group=1)
    pose = (30.25, 30.25, 0.0)
    r = ref_lidar(m, pose, cfg)
    assert r[0] == 20.0
    known = ref_known_cells(m, pose, r, cfg)
    expect = np.zeros((120, 120), bool)
    expect[60, 60:101] = True  # x from 30.25 to 50.25 (+1e-6)
    np.testing.assert_array_equal(known, expect)


def test_known_grid_partial_cells_and_gain() -> None:
    """A coarse grid covers a partial last cell; the gain counts only newly known cells."""
    occ = np.zeros((25, 25), bool)  # 2.5 m at 0.1 -> 5 x 5 coarse cells
    m = Map(occupied=occ, resolution=RES, origin=(0.0, 0.0))
    assert knowledge_shape(m, CFG) == (5, 5)
    m2 = Map(occupied=np.zeros((26, 26), bool), resolution=RES, origin=(0.0, 0.0))
    assert knowledge_shape(m2, CFG) == (6, 6)
    robot = RefRobot(m, CFG)
    robot.reset((0.3, 0.3, 0.0), (2.2, 2.2))  # looking along +x from a corner
    before = robot.known.sum()
    *_, gain = robot.step((0.0, 1.0))
    assert gain == robot.known.sum() - before >= 0


def test_observation_layout() -> None:
    """Distance and bearing to the goal, normalised action and the 57 group minima."""
    ranges = np.linspace(0.5, 20.0, 684)
    ranges[13] = 0.1
    obs = ref_observation((1.0, 2.0, math.pi / 2), (4.0, 6.0), (0.25, -2.0), ranges, CFG)
    assert obs.shape == (61,)
    assert obs[0] == pytest.approx(5.0 / 20.0)
    assert obs[1] == pytest.approx(wrap_angle(math.atan2(4.0, 3.0) - math.pi / 2) / math.pi)
    assert obs[2:4] == pytest.approx([0.5, -1.0])
    assert obs[5] == pytest.approx(0.1 / 20.0)  # group 1 holds beam 13
    assert obs[4] == pytest.approx(0.5 / 20.0)
    far = ref_observation((0.0, 0.0, 0.0), (30.0, 40.0), (0.0, 0.0), ranges, CFG)
    assert far[0] == 1.0
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)


def test_ref_robot_rewards() -> None:
    """`ours`: shaped reward while driving, +100 on success, -200 on collision and timeout."""
    m = open_map()
    robot = RefRobot(m, CFG.replace(max_steps=2))
    robot.reset((3.0, 5.0, 0.0), (3.0, 8.0))
    obs, rew, col, rch, to, gain = robot.step((0.5, 0.2))
    d = math.hypot(3.0 - robot.pose[0], 8.0 - robot.pose[1])
    front = robot.ranges[336:348].min() / 20.0
    assert not (col or rch or to)
    assert rew == pytest.approx(gain / d + front + 0.5 - 0.2)
    assert obs[2:4] == pytest.approx([1.0, 0.2])
    _, rew, col, rch, to, _ = robot.step((0.0, 0.0))
    assert to and rew == -200.0
    robot.reset((3.0, 5.0, 0.0), (3.58, 5.0))
    _, rew, col, rch, to, _ = robot.step((0.5, 0.0))
    assert rch and not col and rew == 100.0
    robot.reset((5.6, 5.0, 0.0), (9.0, 5.0))
    _, rew, col, rch, to, _ = robot.step((0.5, 0.0))
    assert col and rew == -200.0


# ------------------------------------------------------------------- vectorised vs the oracle


@pytest.fixture(scope="module")
def boxes() -> Map:
    """A random 6 x 6 m box map at 0.05 m."""
    return box_map(seed=3)


@pytest.mark.parametrize("skip", [True, False])
def test_vec_lidar_and_knowledge_match_oracle(boxes: Map, skip: bool) -> None:
    """Same poses: the same ranges (<= 1e-4 m for >= 99.9% of beams) and the same known cells."""
    tab = MapTables(boxes, CFG)
    rng = np.random.default_rng(1)
    poses, _ = sample_start_goal(tab, CFG, rng, 10)
    poses = np.concatenate([poses, [[-1.3 + 0.4, 0.7 + 0.4, 0.0], [0.0, 2.0, 1.0]]])
    vr = vec_lidar(tab, poses, CFG, skip=skip)
    rr = np.stack([ref_lidar(boxes, p, CFG) for p in poses])
    assert np.mean(np.abs(vr - rr) <= 1e-4) >= 0.999
    vk = vec_known_cells(tab, poses, rr, CFG)
    for p, r, k in zip(poses, rr, vk, strict=True):
        np.testing.assert_array_equal(ref_known_cells(boxes, p, r, CFG).ravel(), k)


def test_vec_collides_matches_oracle(boxes: Map) -> None:
    """Random points: the vectorised collision check equals the oracle's."""
    tab = MapTables(boxes, CFG)
    rng = np.random.default_rng(2)
    x = rng.uniform(-1.5, 5.0, 3000)
    y = rng.uniform(0.5, 7.0, 3000)
    vc = vec_collides(tab, x, y, CFG.radius)
    rc = np.array([ref_collides(boxes, a, b, CFG.radius) for a, b in zip(x, y, strict=True)])
    np.testing.assert_array_equal(vc, rc)
    assert 0.1 < rc.mean() < 0.9


def test_spawns_are_valid(boxes: Map) -> None:
    """Sampled starts and goals are clear of obstacles by radius + margin and far enough apart."""
    tab = MapTables(boxes, CFG)
    poses, goals = sample_start_goal(tab, CFG, np.random.default_rng(4), 200)
    need = CFG.radius + CFG.spawn_margin - 1e-9
    for p, g in zip(poses, goals, strict=True):
        assert not ref_collides(boxes, p[0], p[1], need)
        assert not ref_collides(boxes, g[0], g[1], need)
        assert math.hypot(g[0] - p[0], g[1] - p[1]) >= CFG.min_goal_distance
        assert -math.pi < p[2] <= math.pi


def test_vec_env_step_matches_ref_robot(boxes: Map) -> None:
    """Noise-free, the vectorised env's step equals the oracle robot's (obs, reward, outcome, G)."""
    n = 12
    env = RefVecEnv(boxes, CFG, n, seed=5, noise=False)
    env.reset()
    poses, goals = env.poses.copy(), env.goals.copy()
    poses[0, :2] = goals[0] + [0.52, 0.0]  # about to reach its goal
    poses[0, 2] = math.pi
    obs0 = env.set_state(poses, goals)
    robots = [RefRobot(boxes, CFG) for _ in range(n)]
    for k, rb in enumerate(robots):
        np.testing.assert_allclose(rb.reset(poses[k], goals[k]), obs0[k], atol=1e-9)
    rng = np.random.default_rng(6)
    alive = np.ones(n, bool)
    for _ in range(3):
        act = rng.uniform([-0.1, -1.2], [0.6, 1.2], (n, 2))
        _, rew, done, info = env.step(act)
        for k in np.flatnonzero(alive):
            obs, r, col, rch, to, gain = robots[k].step(act[k])
            np.testing.assert_allclose(info["final_obs"][k], obs, atol=1e-6)
            np.testing.assert_allclose(info["final_pose"][k], robots[k].pose, atol=1e-9)
            assert (col, rch, to, gain) == (
                info["collision"][k],
                info["success"][k],
                info["timeout"][k],
                info["gain"][k],
            )
            assert rew[k] == pytest.approx(r, abs=1e-6)
        alive &= ~done
    assert not alive[0]


def test_vec_env_rollout_is_sane(boxes: Map) -> None:
    """A short random rollout: finite values, robots inside the image, episodes end and reset."""
    n = 32
    env = RefVecEnv(boxes, CFG.replace(max_steps=15), n, seed=7)
    obs = env.reset()
    assert obs.shape == (n, 61)
    rng = np.random.default_rng(8)
    x_lo, y_lo = boxes.origin
    x_hi, y_hi = x_lo + 6.0, y_lo + 6.0
    ends = 0
    for _ in range(30):
        obs, rew, done, info = env.step(rng.uniform([0.0, -1.0], [0.5, 1.0], (n, 2)))
        assert obs.shape == (n, 61) and rew.shape == done.shape == (n,)
        assert np.isfinite(obs).all() and np.isfinite(rew).all()
        assert np.all((obs[:, 4:] >= 0) & (obs[:, 4:] <= 1))
        for p in (env.poses, info["final_pose"]):
            assert np.all((p[:, 0] > x_lo) & (p[:, 0] < x_hi) & (p[:, 1] > y_lo) & (p[:, 1] < y_hi))
        assert np.all(info["gain"] >= 0)
        outcome = info["success"].astype(int) + info["collision"] + info["timeout"]
        np.testing.assert_array_equal(outcome, done.astype(int))
        ends += done.sum()
        assert np.all(env.steps[done] == 0)
    assert ends > 0
