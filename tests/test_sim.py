"""The JAX simulator pieces against the NumPy oracle and hand-computed answers."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import EnvConfig, MapBank, lidar_scan
from jaxnav.maps import Map
from jaxnav.reference import ref_collides, ref_known_cells, ref_lidar, ref_move
from jaxnav.sim.kinematics import collides, move
from jaxnav.sim.knowledge import NEAR, WIDE_EXTENT, make_knowledge_grid, update_knowledge
from jaxnav.sim.lidar import beam_offsets, decimate, scan_bank
from jaxnav.sim.spawn import sample_start_goal

CFG = EnvConfig()


def scattered_map(seed: int, size_m: float = 8.0, res: float = 0.05) -> Map:
    """Boxes, thin diagonal walls and scattered single cells: shapes both aligned and not."""
    rng = np.random.default_rng(seed)
    n = int(round(size_m / res))
    occ = np.zeros((n, n), bool)
    for _ in range(6):
        bw, bh = rng.integers(4, 20, 2)
        i, j = rng.integers(0, n - bh), rng.integers(0, n - bw)
        occ[i : i + bh, j : j + bw] = True
    for _ in range(3):  # one-cell-thick lines at random slopes
        a, b = rng.uniform(0, n, 2), rng.uniform(0, n, 2)
        for s in np.linspace(0, 1, 4 * n):
            p = a + s * (b - a)
            occ[int(p[1]) % n, int(p[0]) % n] = True
    occ[rng.random((n, n)) < 0.002] = True
    return Map(occupied=occ, resolution=res, origin=(-2.0, 1.5), name=f"scatter{seed}")


def free_poses(m: Map, count: int, seed: int, clearance: float = 0.2) -> np.ndarray:
    """Random poses whose centre is at least `clearance` metres from obstacles."""
    rng = np.random.default_rng(seed)
    h, w = m.shape
    out = []
    while len(out) < count:
        x = m.origin[0] + rng.uniform(0, w * m.resolution)
        y = m.origin[1] + rng.uniform(0, h * m.resolution)
        if not ref_collides(m, x, y, clearance):
            out.append((x, y, rng.uniform(-math.pi, math.pi)))
    return np.array(out, np.float32)


def bank_of(m: Map, radius: float = CFG.radius) -> MapBank:
    return MapBank.from_maps([m], radius=radius)


# ----------------------------------------------------------------------------- LiDAR


def test_lidar_within_one_cell_of_exact_traversal_on_random_maps() -> None:
    close, total = 0, 0
    for seed in range(3):
        m = scattered_map(seed)
        bank = bank_of(m)
        poses = free_poses(m, 6, seed)
        got = np.asarray(jax.jit(jax.vmap(lambda p, b=bank: scan_bank(b, 0, p, CFG)))(poses))
        for p, g in zip(poses, got, strict=True):
            want = ref_lidar(m, p.astype(np.float64), CFG)
            close += int(np.sum(np.abs(g - want) <= m.resolution))
            total += len(want)
    assert close / total >= 0.99, close / total


def wall_map(gap_row: int | None = None) -> Map:
    """A 4 x 4 m image at 0.1 m with a full-height wall in column 30 (x in [2.0, 2.1])."""
    occ = np.zeros((40, 40), bool)
    occ[:, 30] = True
    if gap_row is not None:
        occ[gap_row, 30] = False
    return Map(occupied=occ, resolution=0.1, origin=(-1.0, -2.0))


def beam_towards(theta_world: float, heading: float, cfg: EnvConfig = CFG) -> int:
    """Index of the beam whose world angle is closest to `theta_world`."""
    return int(np.argmin(np.abs(beam_offsets(cfg) + heading - theta_world)))


def test_lidar_exact_on_a_wall_at_known_distance() -> None:
    m = wall_map()
    pose = jnp.array([0.35, 0.05, 0.0])
    ranges = np.asarray(lidar_scan(m, pose, CFG))
    k = beam_towards(0.0, 0.0)  # 684 beams: the two central ones are 0.2 degrees either side
    assert ranges[k] == pytest.approx((2.0 - 0.35) / math.cos(beam_offsets(CFG)[k]), abs=1e-4)
    # Every beam within 30 degrees reaches the wall face at x = 2.0.
    offs = beam_offsets(CFG)
    near = np.abs(offs) < math.radians(30)
    np.testing.assert_allclose(ranges[near], (2.0 - 0.35) / np.cos(offs[near]), atol=1e-4)


def test_lidar_beam_passes_a_one_cell_gap() -> None:
    m = wall_map(gap_row=20)  # y in [0.0, 0.1] is open
    pose = jnp.array([0.0, 0.05, 0.0])
    ranges = np.asarray(lidar_scan(m, pose, CFG))
    k = beam_towards(0.0, 0.0)
    expect = 3.0 / math.cos(beam_offsets(CFG)[k])
    assert ranges[k] == pytest.approx(expect, abs=1e-4)  # through the gap to the image's edge
    tilted = beam_towards(math.radians(5), 0.0)  # leaves the gap before the wall
    assert ranges[tilted] == pytest.approx(2.0 / math.cos(beam_offsets(CFG)[tilted]), abs=1e-3)


def test_lidar_max_range_and_image_edge() -> None:
    big = Map(occupied=np.zeros((1200, 1200), bool), resolution=0.05, origin=(0.0, 0.0))
    ranges = np.asarray(lidar_scan(big, jnp.array([30.0, 30.0, 0.3]), CFG))
    np.testing.assert_allclose(ranges, CFG.max_range)
    small = Map(occupied=np.zeros((40, 40), bool), resolution=0.1, origin=(-1.0, -2.0))
    x, y, th = 0.3, -0.4, 0.7
    ranges = np.asarray(lidar_scan(small, jnp.array([x, y, th]), CFG))
    ang = th + beam_offsets(CFG).astype(np.float64)
    # Distance to the image rectangle [-1, 3] x [-2, 2] along each beam.
    with np.errstate(divide="ignore"):
        tx = np.where(np.cos(ang) > 0, (3 - x) / np.cos(ang), (-1 - x) / np.cos(ang))
        ty = np.where(np.sin(ang) > 0, (2 - y) / np.sin(ang), (-2 - y) / np.sin(ang))
    np.testing.assert_allclose(ranges, np.minimum(tx, ty), atol=1e-4)


def test_lidar_noise_only_with_key_and_bounded() -> None:
    m = wall_map()
    pose = jnp.array([0.35, 0.05, 0.0])
    clean = np.asarray(lidar_scan(m, pose, CFG))
    np.testing.assert_array_equal(clean, np.asarray(lidar_scan(m, pose, CFG)))
    noisy = np.asarray(lidar_scan(m, pose, CFG, key=jax.random.PRNGKey(0)))
    diff = noisy - clean
    assert np.all(np.abs(diff) <= CFG.range_noise + 1e-6)
    assert np.std(diff) > CFG.range_noise / 4
    assert np.all((noisy >= 0) & (noisy <= CFG.max_range))


def test_decimate_takes_group_minima() -> None:
    ranges = jnp.arange(684, 0, -1, dtype=jnp.float32) / 10.0
    out = np.asarray(decimate(ranges, CFG))
    assert out.shape == (57,)
    np.testing.assert_allclose(out, (684 - np.arange(57) * 12 - 11) / 10.0 / 20.0, rtol=1e-6)


@pytest.mark.slow  # an eager scan, about a minute; test_env's jit/no-jit test runs it in the step
def test_lidar_jit_and_no_jit_agree() -> None:
    m = scattered_map(5, size_m=4.0)
    bank = bank_of(m)
    pose = jnp.asarray(free_poses(m, 1, 5)[0])
    fast = np.asarray(jax.jit(lambda p: scan_bank(bank, 0, p, CFG))(pose))
    with jax.disable_jit():
        slow = np.asarray(scan_bank(bank, 0, pose, CFG))
    np.testing.assert_allclose(fast, slow, atol=1e-4)


def test_lidar_ranges_do_not_depend_on_the_schedule() -> None:
    """The schedule only orders the march: one long phase, the default phases and a cramped
    schedule whose last phase must repeat many times all give the same ranges, bit for bit."""
    m = scattered_map(7)
    bank = bank_of(m)
    poses = jnp.asarray(free_poses(m, 24, 7))

    def scans(schedule):
        cfg = CFG.replace(lidar_schedule=schedule)
        return np.asarray(jax.jit(jax.vmap(lambda p: scan_bank(bank, 0, p, cfg)))(poses))

    one_phase = scans(((400, 1.0),))
    np.testing.assert_array_equal(scans(CFG.lidar_schedule), one_phase)
    np.testing.assert_array_equal(scans(((3, 1.0), (2, 0.3), (4, 0.15))), one_phase)


def test_lidar_pooled_batch_matches_each_robot_alone() -> None:
    """Under vmap the robots' beams share the phases; each robot still gets its own scan,
    whoever else is in the batch."""
    m = scattered_map(8)
    bank = bank_of(m)
    poses = jnp.asarray(free_poses(m, 16, 8))
    batch = jax.jit(jax.vmap(lambda p: scan_bank(bank, 0, p, CFG)))
    together = np.asarray(batch(poses))
    alone = np.stack([np.asarray(scan_bank(bank, 0, p, CFG)) for p in poses[:3]])
    np.testing.assert_allclose(together[:3], alone, atol=1e-5)
    np.testing.assert_allclose(np.asarray(batch(poses[:5])), together[:5], atol=1e-5)
    # A batch of map banks (here the same map twice) falls back to one robot at a time.
    banks = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), bank)
    per_bank = jax.jit(jax.vmap(lambda b, p: scan_bank(b, 0, p, CFG)))(banks, poses[:2])
    np.testing.assert_allclose(np.asarray(per_bank), together[:2], atol=1e-5)


# ----------------------------------------------------------------------------- collision, motion


@pytest.mark.parametrize("radius", [0.175, 0.26])
def test_collision_at_radius_plus_minus_one_centimetre(radius: float) -> None:
    m = wall_map()  # wall face at x = 2.0; image edges at x = -1, y = +-2
    bank = bank_of(m, radius)
    window = 2 * bank.pad - 1
    hit = jax.jit(lambda xy: collides(bank, 0, xy, radius, window))
    cases = [
        ((2.0 - radius - 0.01, 0.0), False),
        ((2.0 - radius + 0.01, 0.0), True),
        ((2.1 + radius + 0.01, 0.0), False),  # beyond the wall's far face
        ((2.1 + radius - 0.01, 0.0), True),
        ((-1.0 + radius + 0.01, 0.0), False),  # the image's left edge
        ((-1.0 + radius - 0.01, 0.0), True),
        ((0.0, 2.0 - radius + 0.01), True),  # the top edge
        ((0.0, 2.0 - radius - 0.01), False),
    ]
    for xy, want in cases:
        assert bool(hit(jnp.array(xy))) is want, (xy, want)
        assert ref_collides(m, *xy, radius) is want


def test_collision_matches_oracle_near_corners() -> None:
    m = scattered_map(2, size_m=4.0)
    bank = bank_of(m)
    rng = np.random.default_rng(0)
    pts = rng.uniform([-2.0, 1.5], [2.0, 5.5], size=(400, 2)).astype(np.float32)
    got = np.asarray(
        jax.jit(jax.vmap(lambda xy: collides(bank, 0, xy, CFG.radius, 2 * bank.pad - 1)))(pts)
    )
    want = np.array([ref_collides(m, float(x), float(y), CFG.radius) for x, y in pts])
    assert np.mean(got == want) >= 0.995  # float32 vs float64 only differs at exact touches


def open_bank() -> tuple[Map, MapBank]:
    m = Map(occupied=np.zeros((100, 100), bool), resolution=0.05, origin=(0.0, 0.0))
    return m, bank_of(m)


def _move(bank, pose, action, goal, cfg=CFG):
    return jax.jit(
        lambda p, a, g: move(bank, 0, p, a, g, jnp.float32(cfg.goal_radius), cfg, 2 * bank.pad - 1)
    )(jnp.asarray(pose, jnp.float32), jnp.asarray(action, jnp.float32), jnp.asarray(goal))


def test_spinning_in_place_keeps_position() -> None:
    _, bank = open_bank()
    pose, collided, reached = _move(bank, [2.5, 2.5, 3.0], [0.0, 1.0], [4.5, 4.5])
    assert float(pose[0]) == 2.5 and float(pose[1]) == 2.5
    assert float(pose[2]) == pytest.approx(3.0 + 0.5 - 2 * math.pi, abs=1e-5)  # wrapped
    assert not bool(collided) and not bool(reached)


def test_straight_drive_and_substep_euler_match_oracle() -> None:
    m, bank = open_bank()
    for action in ([0.5, 0.0], [0.3, 0.8], [0.5, -1.0]):
        pose, _, _ = _move(bank, [1.0, 2.0, 0.4], action, [4.8, 0.2])
        want, _, _ = ref_move(m, (1.0, 2.0, 0.4), action, (4.8, 0.2), CFG)
        np.testing.assert_allclose(np.asarray(pose), want, atol=1e-5)
    pose, _, _ = _move(bank, [1.0, 2.0, 0.0], [0.5, 0.0], [4.8, 0.2])
    assert float(pose[0]) == pytest.approx(1.25, abs=1e-6)


def test_goal_reached_in_an_earlier_substep_wins_over_a_later_collision() -> None:
    occ = np.zeros((100, 100), bool)
    occ[:, 60:] = True  # wall face at x = 3.0
    m = Map(occupied=occ, resolution=0.05, origin=(0.0, 0.0))
    bank = bank_of(m)
    # Heading at the wall at 0.5 m/s: sub-steps move 0.05 m. Goal 0.5 m beyond reach...
    start = [3.0 - CFG.radius - 0.12, 2.5, 0.0]
    goal_near = [start[0] + 0.06 + CFG.goal_radius, 2.5]  # reached after sub-step 2 (0.10 m)
    pose, collided, reached = _move(bank, start, [0.5, 0.0], goal_near)
    assert bool(reached) and not bool(collided)
    assert float(pose[0]) == pytest.approx(start[0] + 0.10, abs=1e-5)  # stopped there
    # ...while a goal first within reach in the colliding sub-step loses to the collision.
    goal_far = [start[0] + 0.14 + CFG.goal_radius, 2.5]  # would be reached at sub-step 3
    pose, collided, reached = _move(bank, start, [0.5, 0.0], goal_far)
    want = ref_move(m, tuple(start), (0.5, 0.0), tuple(goal_far), CFG)
    assert bool(collided) and not bool(reached)
    assert want[1] and not want[2]
    np.testing.assert_allclose(np.asarray(pose), want[0], atol=1e-5)


# ----------------------------------------------------------------------------- knowledge, G


def room_map() -> Map:
    """A closed 3 x 3 m room (walls one cell thick) inside a 4 x 4 m image at 0.05 m."""
    occ = np.zeros((80, 80), bool)
    occ[10:70, 10] = occ[10:70, 69] = True
    occ[10, 10:70] = occ[69, 10:70] = True
    return Map(occupied=occ, resolution=0.05, origin=(0.0, 0.0))


def _gain_run(m: Map, poses: np.ndarray, cfg: EnvConfig = CFG):
    """Run the JAX knowledge update over a sequence of poses: (grids, gains)."""
    bank = bank_of(m)
    grid = make_knowledge_grid(bank, cfg)

    def one(known, pose):
        ranges = scan_bank(bank, 0, pose, cfg)
        known, gain = update_knowledge(grid, known, bank, 0, pose, ranges, cfg)
        return known, (known, gain, ranges)

    _, (grids, gains, ranges) = jax.jit(lambda ps: jax.lax.scan(one, grid.empty(), ps))(
        jnp.asarray(poses)
    )
    m_ = grid.margin
    grids = np.asarray(grids)[:, m_ : m_ + grid.rows, m_ : m_ + grid.cols]
    return grids, np.asarray(gains), np.asarray(ranges)


def test_gain_equals_reference_in_a_closed_room() -> None:
    m = room_map()
    poses = np.array([[2.1, 1.9, 0.0], [2.1, 1.9, math.pi]], np.float32)
    grids, gains, ranges = _gain_run(m, poses)
    first = ref_known_cells(m, poses[0].astype(np.float64), ranges[0].astype(np.float64), CFG)
    both = first | ref_known_cells(m, poses[1].astype(np.float64), ranges[1], CFG)
    np.testing.assert_array_equal(grids[0], first)
    np.testing.assert_array_equal(grids[1], both)
    assert gains[0] == first.sum() and gains[1] == both.sum() - first.sum()
    assert gains[1] > 0  # turning round reveals the cells behind


def _reference_gains(m: Map, poses: np.ndarray, ranges: np.ndarray, cfg: EnvConfig) -> np.ndarray:
    known = None
    out = []
    for p, r in zip(poses.astype(np.float64), ranges.astype(np.float64), strict=True):
        cells = ref_known_cells(m, p, r, cfg)
        new = cells if known is None else cells & ~known
        known = cells if known is None else known | cells
        out.append(new.sum())
    return np.array(out, float)


@pytest.mark.parametrize("max_range", [20.0, 4.0])  # 4 m forces robot-centred windows
def test_gain_within_ten_percent_of_exact_traversal_on_random_episodes(max_range: float) -> None:
    cfg = CFG.replace(max_range=max_range)
    err, total = 0.0, 0.0
    for seed in range(2):
        m = scattered_map(10 + seed, size_m=12.0)
        start = free_poses(m, 1, seed, clearance=0.3)[0]
        rng = np.random.default_rng(seed)
        poses = [start]
        for _ in range(25):  # a random walk; collisions do not matter for G
            x, y, th = poses[-1]
            th = th + rng.uniform(-0.5, 0.5)
            poses.append((x + 0.25 * math.cos(th), y + 0.25 * math.sin(th), th))
        poses = np.array(poses, np.float32)
        poses[:, :2] = np.clip(poses[:, :2], [-1.8, 1.7], [9.8, 13.3])
        bank = bank_of(m)
        assert bool(make_knowledge_grid(bank, cfg).window) == (max_range < 10)
        _, gains, ranges = _gain_run(m, poses, cfg)
        want = _reference_gains(m, poses, ranges, cfg)
        err += np.abs(gains[1:] - want[1:]).sum()
        total += want[1:].sum()
    assert total > 0
    assert err / total <= 0.10, err / total


def test_cells_beside_the_sensor_lie_within_near_of_its_cell() -> None:
    """Only a (2 NEAR + 1)^2 block around the sensor's cell gets the beside-the-sensor tests:
    every box wider than WIDE_EXTENT, or within a quarter cell, must lie inside it."""
    rng = np.random.default_rng(0)
    k = np.arange(-6, 7)  # cell offsets from the sensor's cell
    for fx, fy in rng.uniform(0.0, 1.0, (200, 2)):  # the sensor's place inside its cell
        x0, y0 = np.meshgrid(k - fx, k - fy)  # box lower-left corners in cells, sensor at 0
        corners = [(x0 + i, y0 + j) for i in (0, 1) for j in (0, 1)]
        angles = np.stack([np.arctan2(cy, cx) for cx, cy in corners])
        turns = np.angle(np.exp(1j * (angles - angles[0])))
        extent = turns.max(0) - turns.min(0)
        dx = np.maximum(np.maximum(x0, -(x0 + 1)), 0.0)
        dy = np.maximum(np.maximum(y0, -(y0 + 1)), 0.0)
        beside = (extent > WIDE_EXTENT) | (dx**2 + dy**2 < 0.25**2)
        ky, kx = np.meshgrid(k, k, indexing="ij")
        assert beside.any()
        assert (np.maximum(np.abs(kx), np.abs(ky))[beside] <= NEAR).all()


# ----------------------------------------------------------------------------- spawning


def test_spawns_are_free_separated_and_connected() -> None:
    from jaxnav.maps import free_regions

    m = scattered_map(3)
    bank = bank_of(m)
    keys = jax.random.split(jax.random.PRNGKey(0), 300)
    poses, goals = jax.jit(jax.vmap(lambda k: sample_start_goal(k, bank, 0, 1.0)))(keys)
    poses, goals = np.asarray(poses), np.asarray(goals)
    labels = free_regions(m, CFG.radius)

    def label(xy):
        j = int((xy[0] - m.origin[0]) / m.resolution)
        i = int((xy[1] - m.origin[1]) / m.resolution)
        return labels[i, j]

    for p, g in zip(poses, goals, strict=True):
        assert not ref_collides(m, p[0], p[1], CFG.radius + CFG.spawn_margin - 1e-4)
        assert not ref_collides(m, g[0], g[1], CFG.radius + CFG.spawn_margin - 1e-4)
        assert np.hypot(*(g - p[:2])) >= 1.0
        assert label(p) == label(g) != 0
        assert -math.pi <= p[2] <= math.pi


def test_map_without_room_for_the_robot_is_refused_by_name() -> None:
    from jaxnav.maps import MapError

    occ = np.ones((40, 40), bool)
    occ[18:22, 5:35] = False  # a 0.2 m corridor: too narrow for a 0.175 m radius disc
    narrow = Map(occupied=occ, resolution=0.05, origin=(0.0, 0.0), name="narrow")
    with pytest.raises(MapError, match="narrow.*free region"):
        bank_of(narrow)
