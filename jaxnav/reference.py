"""Independent NumPy references of the simulator (docs/paper.md §2-§6): a plain-loop oracle for the
tests and
a vectorised `RefVecEnv` that serves as the benchmark baseline.

Both follow the same exact semantics (closed cell squares, everything outside the image occupied,
exact Amanatides-Woo traversal, Euler sub-steps with collision checked before the goal) but share
no code beyond a few tiny helpers (`wrap_angle`, `beam_offsets`, `knowledge_shape`, `front_slice`),
so agreement between them is evidence, not tautology. Neither uses JAX or the JAX simulator.

Floating conventions used by both (so they agree bit for bit except at rare ties):
grid coordinates g = (p - origin) / cell; the time to the boundary with index b along axis c is
(b - g_c) * (cell / u_c); when both axes reach a boundary at the same t the y step is taken first.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from jaxnav.config import EnvConfig
from jaxnav.maps import Map

OURS_SUCCESS = 100.0
"""`ours` reward on success (docs/paper.md §6)."""
OURS_COLLISION = -200.0
"""`ours` reward on collision."""
OURS_TIMEOUT = -200.0
"""`ours` reward on timeout (terminal)."""
HIT_EPS = 1e-6
"""Metres past a beam's end at which its hit cell of the knowledge grid is looked up."""

Pose = tuple[float, float, float]


# --------------------------------------------------------------------------------------------------
# shared helpers
# --------------------------------------------------------------------------------------------------


def wrap_angle(a):
    """Wrap angles (scalar or array) to (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def beam_offsets(cfg: EnvConfig) -> np.ndarray:
    """Beam angles relative to the heading in radians, beam 0 rightmost, both ends included."""
    fov = math.radians(cfg.fov_deg)
    nb = cfg.num_beams
    if nb == 1:
        return np.zeros(1)
    return -fov / 2 + np.arange(nb) * fov / (nb - 1)


def knowledge_shape(m: Map, cfg: EnvConfig) -> tuple[int, int]:
    """(Ka, Kb): rows and columns of the coarse knowledge grid."""
    h, w = m.occupied.shape
    kc = cfg.knowledge_cell
    return (
        int(math.ceil(h * m.resolution / kc - 1e-9)),
        int(math.ceil(w * m.resolution / kc - 1e-9)),
    )


def front_slice(cfg: EnvConfig) -> slice:
    """The `beam_group` beams straight ahead (336:348 for the default 684 beams)."""
    lo = cfg.num_beams // 2 - cfg.beam_group // 2
    return slice(lo, lo + cfg.beam_group)


# --------------------------------------------------------------------------------------------------
# ORACLE: plain Python loops, clarity over speed
# --------------------------------------------------------------------------------------------------


def ref_collides(m: Map, x: float, y: float, radius: float) -> bool:
    """True iff the disc touches an occupied closed cell square or reaches the image boundary."""
    occ = m.occupied
    h, w = occ.shape
    res = m.resolution
    ox, oy = m.origin
    x, y, radius = float(x), float(y), float(radius)
    # Outside of the image counts as occupied: centre outside, or boundary within the radius.
    x_hi, y_hi = ox + w * res, oy + h * res
    if not (ox <= x <= x_hi and oy <= y <= y_hi):
        return True
    if min(x - ox, x_hi - x, y - oy, y_hi - y) <= radius:
        return True
    j_lo = math.floor((x - radius - ox) / res) - 1
    j_hi = math.floor((x + radius - ox) / res) + 1
    i_lo = math.floor((y - radius - oy) / res) - 1
    i_hi = math.floor((y + radius - oy) / res) + 1
    for i in range(max(i_lo, 0), min(i_hi, h - 1) + 1):
        for j in range(max(j_lo, 0), min(j_hi, w - 1) + 1):
            if not occ[i, j]:
                continue
            x0, x1 = ox + j * res, ox + (j + 1) * res
            y0, y1 = oy + i * res, oy + (i + 1) * res
            dx = max(x0 - x, 0.0, x - x1)
            dy = max(y0 - y, 0.0, y - y1)
            if dx * dx + dy * dy <= radius * radius:
                return True
    return False


def _next_t(b: float, g: float, s: float) -> float:
    """Ray time to the grid line with index b (s = cell / direction component)."""
    return (b - g) * s if s != math.inf else math.inf


def _ref_cast(
    occ: np.ndarray, gx: float, gy: float, ux: float, uy: float, res: float, max_range: float
) -> float:
    """Exact Amanatides-Woo: t where the ray first enters an occupied cell or leaves the image."""
    h, w = occ.shape
    i, j = math.floor(gy), math.floor(gx)
    if not (0 <= i < h and 0 <= j < w) or occ[i, j]:
        return 0.0
    sj = 1 if ux > 0 else (-1 if ux < 0 else 0)
    si = 1 if uy > 0 else (-1 if uy < 0 else 0)
    sx = res / ux if sj else math.inf
    sy = res / uy if si else math.inf
    tx = _next_t(j + (sj > 0), gx, sx)
    ty = _next_t(i + (si > 0), gy, sy)
    while True:
        if tx < ty:
            t = tx
            j += sj
            tx = _next_t(j + (sj > 0), gx, sx)
        else:
            t = ty
            i += si
            ty = _next_t(i + (si > 0), gy, sy)
        if t >= max_range:
            return max_range
        if not (0 <= i < h and 0 <= j < w) or occ[i, j]:
            return t


def ref_lidar(m: Map, pose, cfg: EnvConfig, noise: np.ndarray | None = None) -> np.ndarray:
    """Ranges in metres of all beams from `pose` (x, y, theta); `noise` = per-beam offsets drawn."""
    x, y, th = (float(v) for v in pose)
    res = m.resolution
    ox, oy = m.origin
    gx, gy = (x - ox) / res, (y - oy) / res
    fov = math.radians(cfg.fov_deg)
    nb = cfg.num_beams
    out = np.zeros(nb)
    for k in range(nb):
        off = -fov / 2 + k * fov / (nb - 1) if nb > 1 else 0.0
        a = th + off
        out[k] = _ref_cast(m.occupied, gx, gy, math.cos(a), math.sin(a), res, cfg.max_range)
    if noise is not None:
        out = np.clip(out + np.asarray(noise, float), 0.0, cfg.max_range)
    return out


def ref_known_cells(m: Map, pose, ranges: np.ndarray, cfg: EnvConfig) -> np.ndarray:
    """[Ka, Kb] bool: the coarse cells one scan (ranges taken at pose) makes known."""
    ka, kb = knowledge_shape(m, cfg)
    known = np.zeros((ka, kb), bool)
    kc = cfg.knowledge_cell
    ox, oy = m.origin
    x, y, th = (float(v) for v in pose)
    cx, cy = (x - ox) / kc, (y - oy) / kc

    def mark(a: int, b: int) -> None:
        if 0 <= a < ka and 0 <= b < kb:
            known[a, b] = True

    fov = math.radians(cfg.fov_deg)
    nb = cfg.num_beams
    for k in range(nb):
        off = -fov / 2 + k * fov / (nb - 1) if nb > 1 else 0.0
        ux, uy = math.cos(th + off), math.sin(th + off)
        r = float(ranges[k])
        # the segment [p, p + r u]: exact traversal, start cell included
        a, b = math.floor(cy), math.floor(cx)
        mark(a, b)
        sb = 1 if ux > 0 else (-1 if ux < 0 else 0)
        sa = 1 if uy > 0 else (-1 if uy < 0 else 0)
        sx = kc / ux if sb else math.inf
        sy = kc / uy if sa else math.inf
        tx = _next_t(b + (sb > 0), cx, sx)
        ty = _next_t(a + (sa > 0), cy, sy)
        while min(tx, ty) < r:
            if tx < ty:
                b += sb
                tx = _next_t(b + (sb > 0), cx, sx)
            else:
                a += sa
                ty = _next_t(a + (sa > 0), cy, sy)
            mark(a, b)
        # the hit cell (for a max-range beam, the cell at its end)
        hx, hy = x + (r + HIT_EPS) * ux, y + (r + HIT_EPS) * uy
        mark(math.floor((hy - oy) / kc), math.floor((hx - ox) / kc))
    return known


def clip_action(action, cfg: EnvConfig) -> tuple[float, float]:
    """Clip (v, omega) to [0, v_max] x [-w_max, w_max]."""
    v = min(max(float(action[0]), 0.0), cfg.v_max)
    w = min(max(float(action[1]), -cfg.w_max), cfg.w_max)
    return v, w


def ref_move(m: Map, pose, action, goal, cfg: EnvConfig) -> tuple[Pose, bool, bool]:
    """One control step of Euler sub-steps; stops at the first collision (checked first) or goal."""
    v, w = clip_action(action, cfg)
    x, y, th = (float(p) for p in pose)
    gx, gy = float(goal[0]), float(goal[1])
    n = cfg.num_substeps
    h = cfg.control_dt / n
    for _ in range(n):
        x, y, th = x + v * math.cos(th) * h, y + v * math.sin(th) * h, th + w * h
        th = float(wrap_angle(th))
        if ref_collides(m, x, y, cfg.radius):
            return (x, y, th), True, False
        if math.hypot(gx - x, gy - y) <= cfg.goal_radius:
            return (x, y, th), False, True
    return (x, y, th), False, False


def ref_observation(pose, goal, action, ranges: np.ndarray, cfg: EnvConfig) -> np.ndarray:
    """The 61-value observation from a pose, goal, (clipped) action and the scan's ranges."""
    x, y, th = (float(p) for p in pose)
    v, w = clip_action(action, cfg)
    dx, dy = float(goal[0]) - x, float(goal[1]) - y
    d = math.hypot(dx, dy)
    bearing = float(wrap_angle(math.atan2(dy, dx) - th))
    obs = [min(d, cfg.max_range) / cfg.max_range, bearing / math.pi, v / cfg.v_max, w / cfg.w_max]
    g = cfg.beam_group
    for k in range(cfg.num_groups):
        obs.append(min(float(r) / cfg.max_range for r in ranges[k * g : (k + 1) * g]))
    return np.array(obs)


class RefRobot:
    """One robot (pose, goal, known grid, step count) stepped by the oracle; no auto-reset."""

    def __init__(self, m: Map, cfg: EnvConfig) -> None:
        """Bind the robot to a map and configuration."""
        self.m = m
        self.cfg = cfg
        self.known = np.zeros(knowledge_shape(m, cfg), bool)
        self.pose: Pose = (0.0, 0.0, 0.0)
        self.goal: tuple[float, float] = (0.0, 0.0)
        self.steps = 0
        self.ranges = np.zeros(cfg.num_beams)

    def reset(self, pose, goal, noise: np.ndarray | None = None) -> np.ndarray:
        """Start an episode: clear the known grid, seed it with the first scan, return the obs."""
        self.pose = tuple(float(p) for p in pose)
        self.goal = (float(goal[0]), float(goal[1]))
        self.steps = 0
        self.ranges = ref_lidar(self.m, self.pose, self.cfg, noise)
        self.known = ref_known_cells(self.m, self.pose, self.ranges, self.cfg)
        return ref_observation(self.pose, self.goal, (0.0, 0.0), self.ranges, self.cfg)

    def step(self, action, noise: np.ndarray | None = None):
        """Move, scan, update knowledge: (obs, reward, collided, reached, timed_out, gain)."""
        cfg = self.cfg
        act = clip_action(action, cfg)
        self.pose, collided, reached = ref_move(self.m, self.pose, act, self.goal, cfg)
        self.ranges = ref_lidar(self.m, self.pose, cfg, noise)
        new = ref_known_cells(self.m, self.pose, self.ranges, cfg)
        gain = int(np.count_nonzero(new & ~self.known))
        self.known |= new
        self.steps += 1
        timed_out = (self.steps >= cfg.max_steps) and not collided and not reached
        if collided:
            reward = OURS_COLLISION
        elif reached:
            reward = OURS_SUCCESS
        elif timed_out:
            reward = OURS_TIMEOUT
        else:
            d = math.hypot(self.goal[0] - self.pose[0], self.goal[1] - self.pose[1])
            front = min(float(r) / cfg.max_range for r in self.ranges[front_slice(cfg)])
            reward = gain / d + front + act[0] - abs(act[1])
        obs = ref_observation(self.pose, self.goal, act, self.ranges, cfg)
        return obs, float(reward), collided, reached, timed_out, gain


# --------------------------------------------------------------------------------------------------
# VECTORISED baseline: NumPy over robots and beams
# --------------------------------------------------------------------------------------------------


class MapTables:
    """Per-map arrays for the vectorised code (padded grids, clearance field, spawn cells)."""

    def __init__(self, m: Map, cfg: EnvConfig) -> None:
        """Build the padded occupancy, the empty-space field and the spawn/region tables."""
        occ = np.asarray(m.occupied, bool)
        self.h, self.w = occ.shape
        self.res = float(m.resolution)
        self.ox, self.oy = (float(v) for v in m.origin)
        self.ka, self.kb = knowledge_shape(m, cfg)
        # ray casting: one ring of occupied cells outside the image, flattened
        pad1 = np.pad(occ, 1, constant_values=True)
        self.wp = self.w + 2
        self.occ1 = pad1.ravel()
        # Chebyshev distance (cells) to the nearest occupied-or-outside cell: all cells closer than
        # k are free, so a ray may advance (k - 1) * res from anywhere in the cell safely.
        self.cheb1 = ndimage.distance_transform_cdt(~pad1, metric="chessboard").ravel()
        # collision: a wide occupied border and the window of cells that a disc can touch
        self.cw = int(math.ceil(cfg.radius / self.res)) + 1
        self.cpad = self.cw + 1
        self.occc = np.pad(occ, self.cpad, constant_values=True)
        d = np.arange(-self.cw, self.cw + 1)
        self.cdi, self.cdj = (a.ravel() for a in np.meshgrid(d, d, indexing="ij"))
        # spawning: clearance of cell centres to occupied squares and the image edge
        need = cfg.radius + cfg.spawn_margin
        sw = int(math.ceil(need / self.res)) + 1
        padw = np.pad(occ, sw, constant_values=True)
        spawn = np.ones_like(occ)
        region = np.ones_like(occ)
        for di in range(-sw, sw + 1):
            for dj in range(-sw, sw + 1):
                dist = self.res * math.hypot(max(abs(di) - 0.5, 0.0), max(abs(dj) - 0.5, 0.0))
                if dist > need:
                    continue
                shifted = padw[sw + di : sw + di + self.h, sw + dj : sw + dj + self.w]
                if dist < need:
                    spawn &= ~shifted
                if dist <= cfg.radius:
                    region &= ~shifted
        self.labels = ndimage.label(region)[0].ravel()  # 4-connected regions of the disc
        self.spawn_idx = np.flatnonzero(spawn.ravel())
        if self.spawn_idx.size < 2:
            raise ValueError(f"map {m.name!r} has fewer than two cells where the robot can spawn")


def _tnext(b: np.ndarray, g: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Vectorised ray time to grid line b; infinite for axis-parallel components."""
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(s), (b - g) * s, np.inf)


def _inv(u: np.ndarray, cell: float) -> np.ndarray:
    """cell / u, infinite where u == 0."""
    with np.errstate(divide="ignore"):
        return np.where(u != 0, cell / np.where(u != 0, u, 1.0), np.inf)


def vec_cast(
    tab: MapTables,
    gx: np.ndarray,
    gy: np.ndarray,
    ux: np.ndarray,
    uy: np.ndarray,
    max_range: float,
    skip: bool = True,
) -> np.ndarray:
    """Ranges of many rays (grid-unit origins, unit directions) by a masked, compacted DDA.

    With `skip`, rays in open space first jump by the Chebyshev clearance of their cell (never past
    an occupied cell, and the hit time is still the exact grid-line time), then take one DDA step.
    """
    h, w, wp, res = tab.h, tab.w, tab.wp, tab.res
    n = gx.shape[0]
    out = np.zeros(n)
    i0 = np.floor(gy).astype(np.int64)
    j0 = np.floor(gx).astype(np.int64)
    inside = (i0 >= 0) & (i0 < h) & (j0 >= 0) & (j0 < w)
    cell0 = (np.clip(i0, -1, h) + 1) * wp + np.clip(j0, -1, w) + 1
    live = inside & ~tab.occ1[cell0]
    idx = np.flatnonzero(live)
    gx, gy, ux, uy = gx[idx], gy[idx], ux[idx], uy[idx]
    cell = cell0[idx]
    i, j = i0[idx], j0[idx]
    sj = np.sign(ux).astype(np.int64)
    si = np.sign(uy).astype(np.int64)
    sx, sy = _inv(ux, res), _inv(uy, res)
    bx = (j + (sj > 0)).astype(float)
    by = (i + (si > 0)).astype(float)
    tx, ty = _tnext(bx, gx, sx), _tnext(by, gy, sy)
    t = np.zeros(idx.size)
    eps = 1e-6 * res
    while idx.size:
        done = np.zeros(idx.size, bool)
        if skip:
            k = tab.cheb1[cell]
            jm = np.flatnonzero(k >= 2)
            if jm.size:
                tn = t[jm] + (k[jm] - 1) * res - eps
                far = tn >= max_range
                out[idx[jm[far]]] = max_range
                done[jm[far]] = True
                jm, tn = jm[~far], tn[~far]
                jj = np.floor(gx[jm] + tn * ux[jm] / res).astype(np.int64)
                ii = np.floor(gy[jm] + tn * uy[jm] / res).astype(np.int64)
                cell[jm] = (ii + 1) * wp + jj + 1
                bx[jm] = jj + (sj[jm] > 0)
                by[jm] = ii + (si[jm] > 0)
                tx[jm] = _tnext(bx[jm], gx[jm], sx[jm])
                ty[jm] = _tnext(by[jm], gy[jm], sy[jm])
                t[jm] = tn
        # one exact DDA step for every live ray (x when strictly first, y otherwise)
        xs = tx < ty
        t = np.where(xs, tx, ty)
        cell += np.where(xs, sj, si * wp)
        bx += np.where(xs, sj, 0)
        by += np.where(xs, 0, si)
        tx = np.where(xs, (bx - gx) * sx, tx)
        ty = np.where(xs, ty, (by - gy) * sy)
        far = t >= max_range
        hit = ~far & tab.occ1[cell]
        out[idx[far]] = max_range
        out[idx[hit]] = t[hit]
        done |= far | hit
        if done.any():
            keep = ~done
            idx, gx, gy, ux, uy = idx[keep], gx[keep], gy[keep], ux[keep], uy[keep]
            cell, sj, si, sx, sy = cell[keep], sj[keep], si[keep], sx[keep], sy[keep]
            bx, by, tx, ty, t = bx[keep], by[keep], tx[keep], ty[keep], t[keep]
    return out


def _beam_dirs(poses: np.ndarray, cfg: EnvConfig) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions [N, num_beams] of all beams."""
    ang = poses[:, 2:3] + beam_offsets(cfg)[None, :]
    return np.cos(ang), np.sin(ang)


def vec_lidar(
    m: Map | MapTables,
    poses: np.ndarray,
    cfg: EnvConfig,
    noise: np.ndarray | None = None,
    skip: bool = True,
) -> np.ndarray:
    """Ranges [N, num_beams] of all robots' scans; `noise` [N, num_beams] offsets already drawn."""
    tab = m if isinstance(m, MapTables) else MapTables(m, cfg)
    poses = np.asarray(poses, float).reshape(-1, 3)
    nb = cfg.num_beams
    ux, uy = _beam_dirs(poses, cfg)
    gx = np.repeat((poses[:, 0] - tab.ox) / tab.res, nb)
    gy = np.repeat((poses[:, 1] - tab.oy) / tab.res, nb)
    r = vec_cast(tab, gx, gy, ux.ravel(), uy.ravel(), cfg.max_range, skip).reshape(-1, nb)
    if noise is not None:
        r = np.clip(r + noise, 0.0, cfg.max_range)
    return r


def vec_known_cells(
    m: Map | MapTables, poses: np.ndarray, ranges: np.ndarray, cfg: EnvConfig
) -> np.ndarray:
    """[N, Ka*Kb] bool: the coarse cells each robot's scan makes known (row-major cells)."""
    tab = m if isinstance(m, MapTables) else MapTables(m, cfg)
    poses = np.asarray(poses, float).reshape(-1, 3)
    n, nb = ranges.shape
    ka, kb, kc = tab.ka, tab.kb, cfg.knowledge_cell
    kk = ka * kb
    marks = np.zeros(n * kk, bool)
    ux2, uy2 = _beam_dirs(poses, cfg)
    ux, uy, r = ux2.ravel(), uy2.ravel(), ranges.ravel()
    px = np.repeat(poses[:, 0], nb)
    py = np.repeat(poses[:, 1], nb)
    base = np.repeat(np.arange(n) * kk, nb)

    def mark(base: np.ndarray, a: np.ndarray, b: np.ndarray, go: np.ndarray | None = None) -> None:
        ok = (a >= 0) & (a < ka) & (b >= 0) & (b < kb)
        if go is not None:
            ok &= go
        marks[(base + a * kb + b)[ok]] = True

    # hit cells (for max-range beams, the cell at the end)
    hx, hy = px + (r + HIT_EPS) * ux, py + (r + HIT_EPS) * uy
    mark(
        base,
        np.floor((hy - tab.oy) / kc).astype(np.int64),
        np.floor((hx - tab.ox) / kc).astype(np.int64),
    )
    # segment traversal, start cell included; rays are dropped in batches once many have ended
    cx, cy = (px - tab.ox) / kc, (py - tab.oy) / kc
    b = np.floor(cx).astype(np.int64)
    a = np.floor(cy).astype(np.int64)
    mark(base, a, b)
    sb, sa = np.sign(ux).astype(np.int64), np.sign(uy).astype(np.int64)
    sx, sy = _inv(ux, kc), _inv(uy, kc)
    bx, by = (b + (sb > 0)).astype(float), (a + (sa > 0)).astype(float)
    tx, ty = _tnext(bx, cx, sx), _tnext(by, cy, sy)
    while True:
        go = np.minimum(tx, ty) < r
        count = np.count_nonzero(go)
        if not count:
            break
        if count < 0.6 * go.size:
            base, r, cx, cy, a, b = base[go], r[go], cx[go], cy[go], a[go], b[go]
            sa, sb, sx, sy, tx, ty = sa[go], sb[go], sx[go], sy[go], tx[go], ty[go]
            bx, by, go = bx[go], by[go], go[go]
        xs = tx < ty
        stx, sty = go & xs, go & ~xs
        b += sb * stx
        a += sa * sty
        bx += sb * stx
        by += sa * sty
        tx = np.where(stx, (bx - cx) * sx, tx)
        ty = np.where(sty, (by - cy) * sy, ty)
        mark(base, a, b, go)
    return marks.reshape(n, kk)


def vec_collides(tab: MapTables, x: np.ndarray, y: np.ndarray, radius: float) -> np.ndarray:
    """[N] bool: discs touching an occupied closed square or the outside of the image."""
    res, ox, oy = tab.res, tab.ox, tab.oy
    ci = np.clip(np.floor((y - oy) / res).astype(np.int64), -1, tab.h)
    cj = np.clip(np.floor((x - ox) / res).astype(np.int64), -1, tab.w)
    i = ci[:, None] + tab.cdi[None, :]
    j = cj[:, None] + tab.cdj[None, :]
    occ = tab.occc[i + tab.cpad, j + tab.cpad]
    xc, yc = x[:, None], y[:, None]
    dx = np.maximum(np.maximum(ox + j * res - xc, 0.0), xc - (ox + (j + 1) * res))
    dy = np.maximum(np.maximum(oy + i * res - yc, 0.0), yc - (oy + (i + 1) * res))
    touch = (occ & (dx * dx + dy * dy <= radius * radius)).any(axis=1)
    outside = (x < ox) | (x > ox + tab.w * res) | (y < oy) | (y > oy + tab.h * res)
    return touch | outside


def vec_move(
    tab: MapTables, poses: np.ndarray, actions: np.ndarray, goals: np.ndarray, cfg: EnvConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised `ref_move` on clipped actions: (poses [N,3], collided [N], reached [N])."""
    x, y, th = poses[:, 0].copy(), poses[:, 1].copy(), poses[:, 2].copy()
    v, w = actions[:, 0], actions[:, 1]
    n = cfg.num_substeps
    h = cfg.control_dt / n
    moving = np.ones(x.shape[0], bool)
    collided = np.zeros_like(moving)
    reached = np.zeros_like(moving)
    for _ in range(n):
        nx = x + v * np.cos(th) * h
        ny = y + v * np.sin(th) * h
        nth = wrap_angle(th + w * h)
        x, y, th = np.where(moving, nx, x), np.where(moving, ny, y), np.where(moving, nth, th)
        col = moving & vec_collides(tab, x, y, cfg.radius)
        collided |= col
        moving &= ~col
        rch = moving & (np.hypot(goals[:, 0] - x, goals[:, 1] - y) <= cfg.goal_radius)
        reached |= rch
        moving &= ~rch
        if not moving.any():
            break
    return np.stack([x, y, th], axis=1), collided, reached


def vec_observation(
    poses: np.ndarray, goals: np.ndarray, actions: np.ndarray, ranges: np.ndarray, cfg: EnvConfig
) -> np.ndarray:
    """Observations [N, 61] from poses, goals, clipped actions and ranges."""
    dx, dy = goals[:, 0] - poses[:, 0], goals[:, 1] - poses[:, 1]
    d = np.hypot(dx, dy)
    bearing = wrap_angle(np.arctan2(dy, dx) - poses[:, 2])
    groups = (ranges / cfg.max_range).reshape(ranges.shape[0], cfg.num_groups, cfg.beam_group)
    head = np.stack(
        [
            np.minimum(d, cfg.max_range) / cfg.max_range,
            bearing / np.pi,
            actions[:, 0] / cfg.v_max,
            actions[:, 1] / cfg.w_max,
        ],
        axis=1,
    )
    return np.concatenate([head, groups.min(axis=2)], axis=1)


def sample_start_goal(
    tab: MapTables, cfg: EnvConfig, rng: np.random.Generator, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """n (start [n,3], goal [n,2]) pairs: spawnable cell centres, one region, >= min distance."""
    poses = np.zeros((n, 3))
    goals = np.zeros((n, 2))
    pending = np.arange(n)
    for _ in range(1000):
        if not pending.size:
            break
        s = rng.choice(tab.spawn_idx, pending.size)
        g = rng.choice(tab.spawn_idx, pending.size)
        sx = tab.ox + (s % tab.w + 0.5) * tab.res
        sy = tab.oy + (s // tab.w + 0.5) * tab.res
        gx = tab.ox + (g % tab.w + 0.5) * tab.res
        gy = tab.oy + (g // tab.w + 0.5) * tab.res
        far = np.hypot(gx - sx, gy - sy) >= cfg.min_goal_distance
        ok = (tab.labels[s] == tab.labels[g]) & far
        sel = pending[ok]
        poses[sel, 0], poses[sel, 1] = sx[ok], sy[ok]
        goals[sel, 0], goals[sel, 1] = gx[ok], gy[ok]
        pending = pending[~ok]
    if pending.size:
        raise RuntimeError("could not sample start/goal pairs: no region holds two far-apart cells")
    poses[:, 2] = np.pi - rng.uniform(0.0, 2.0 * np.pi, n)  # uniform in (-pi, pi]
    return poses, goals


class RefVecEnv:
    """N robots on one map stepped in lockstep by vectorised NumPy; auto-reset, `ours` reward."""

    def __init__(
        self,
        m: Map,
        cfg: EnvConfig,
        num_envs: int,
        seed: int = 0,
        noise: bool = True,
        skip: bool = True,
    ) -> None:
        """Precompute the map tables; `noise` adds range noise, `skip` enables empty-space jumps."""
        self.m, self.cfg, self.n = m, cfg, int(num_envs)
        self.noise, self.skip = noise, skip
        self.rng = np.random.default_rng(seed)
        self.tab = MapTables(m, cfg)
        self.kk = self.tab.ka * self.tab.kb
        self.poses = np.zeros((self.n, 3))
        self.goals = np.zeros((self.n, 2))
        self.known = np.zeros((self.n, self.kk), bool)
        self.steps = np.zeros(self.n, np.int64)
        self.ranges = np.zeros((self.n, cfg.num_beams))

    def _scan(self, poses: np.ndarray) -> np.ndarray:
        """Ranges at poses, with noise when enabled."""
        noise = None
        if self.noise:
            noise = self.rng.uniform(
                -self.cfg.range_noise, self.cfg.range_noise, (poses.shape[0], self.cfg.num_beams)
            )
        return vec_lidar(self.tab, poses, self.cfg, noise, self.skip)

    def _start(self, sel: np.ndarray, poses: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """Begin episodes of robots `sel`: clear and seed their knowledge, return their obs."""
        self.poses[sel], self.goals[sel] = poses, goals
        self.steps[sel] = 0
        r = self._scan(poses)
        self.ranges[sel] = r
        self.known[sel] = vec_known_cells(self.tab, poses, r, self.cfg)
        return vec_observation(poses, goals, np.zeros((len(poses), 2)), r, self.cfg)

    def reset(self) -> np.ndarray:
        """Fresh episodes for all robots; observations [N, 61]."""
        poses, goals = sample_start_goal(self.tab, self.cfg, self.rng, self.n)
        return self._start(np.arange(self.n), poses, goals)

    def set_state(self, poses: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """Begin episodes at given poses and goals (as `reset` would); observations [N, 61]."""
        return self._start(np.arange(self.n), np.asarray(poses, float), np.asarray(goals, float))

    def step(self, actions: np.ndarray):
        """Advance all robots one control step: (obs [N,61], reward [N], done [N], info)."""
        cfg = self.cfg
        act = np.asarray(actions, float).reshape(self.n, 2)
        act = np.stack(
            [np.clip(act[:, 0], 0.0, cfg.v_max), np.clip(act[:, 1], -cfg.w_max, cfg.w_max)], axis=1
        )
        self.poses, collided, reached = vec_move(self.tab, self.poses, act, self.goals, cfg)
        self.ranges = self._scan(self.poses)
        new = vec_known_cells(self.tab, self.poses, self.ranges, cfg)
        gain = np.count_nonzero(new & ~self.known, axis=1)
        self.known |= new
        self.steps += 1
        timeout = (self.steps >= cfg.max_steps) & ~collided & ~reached
        d = np.hypot(self.goals[:, 0] - self.poses[:, 0], self.goals[:, 1] - self.poses[:, 1])
        front = self.ranges[:, front_slice(cfg)].min(axis=1) / cfg.max_range
        with np.errstate(divide="ignore"):
            shaped = gain / np.maximum(d, 1e-12) + front + act[:, 0] - np.abs(act[:, 1])
        reward = np.where(
            collided,
            OURS_COLLISION,
            np.where(reached, OURS_SUCCESS, np.where(timeout, OURS_TIMEOUT, shaped)),
        )
        obs = vec_observation(self.poses, self.goals, act, self.ranges, cfg)
        done = collided | reached | timeout
        info = {
            "success": reached & ~collided,
            "collision": collided,
            "timeout": timeout,
            "gain": gain,
            "final_obs": obs.copy(),
            "final_pose": self.poses.copy(),
        }
        sel = np.flatnonzero(done)
        if sel.size:
            poses, goals = sample_start_goal(self.tab, self.cfg, self.rng, sel.size)
            obs[sel] = self._start(sel, poses, goals)
        return obs, reward, done, info
