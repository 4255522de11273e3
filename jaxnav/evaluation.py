"""§8 evaluation: fixed start/goal pairs, keyed trials, exact binomial intervals.

Per map, trial ``t`` (0-based) uses pair ``t mod P`` and its own key
``k_t = jax.random.fold_in(jax.random.PRNGKey(seed), t)``, split as
``k_head, k_reset, k_run = jax.random.split(k_t, 3)``: the start heading is
``uniform(k_head, [-pi, pi))``, ``k_reset`` is the key of `env.reset_to` (first scan's noise) and
step ``i`` (0-based) of the trial uses ``jax.random.fold_in(k_run, i)``. A trial's result depends on
nothing else, given a per-row policy, but for rounding: XLA compiles each batch size on its own,
and on a CPU the last bits of a row can differ between batch sizes, which a long trial may turn
into another outcome (rarely; measured in BENCHMARKS.md, `eval`). Results are reproducible for
the same trial count, chunk size and machine.

A map's trials run in chunks (on a CPU 32 trials each, grouped by pair; on an accelerator all at
once), one jitted rollout call per chunk: the env steps the chunk's trials in lockstep inside a
`lax.while_loop` that ends when every one of them has finished its first episode, or after
`cfg.max_steps` steps, so a pair that runs to the timeout keeps only its own chunks stepping.
Each trial counts its first episode only: its outcome, step count, path length and stuck test
are frozen at its first done and what follows the env's auto-reset is ignored.

Definitions of the per-trial quantities:

- path length: sum over the trial's steps of |Δxy| between consecutive *pre-reset* poses, the last
  step included (the env returns the post-reset state, so each step's pose after the move is
  read from `info["final_pose"]`).
- stuck: a timeout whose robot stayed within `STUCK_RADIUS` (2 m) of one point over its last
  `STUCK_STEPS` (200) steps, i.e. the smallest circle enclosing the positions before and after each
  of those steps (the last 201 positions p_{n-200}..p_n of p_0 = start .. p_n = terminal; all of
  them when n < 200) has a radius <= 2 m. The positions are kept in a per-trial ring on the device;
  the exact smallest enclosing circle (Welzl's algorithm) is computed on the host.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from jaxnav.config import EVAL_ENV, EnvConfig
from jaxnav.env import EnvParams, NavEnv, make_env
from jaxnav.maps import Map, load_map, load_pairs
from jaxnav.planning import WaypointTable, waypoints_from
from jaxnav.sim.kinematics import collides
from jaxnav.sim.spawn import sample_start_goal

CI_LEVELS = (0.90, 0.95, 0.99)
"""Confidence levels of the reported Clopper-Pearson intervals."""
DEFAULT_PAIR_COUNT = 15
"""Start/goal pairs drawn for a map without a `STEM.pairs.yaml` file."""
DEFAULT_PAIRS_SEED = 0
"""Seed of the fixed key the default pairs are drawn from (independent of the trial seed)."""
STUCK_STEPS = 200
"""A timeout is stuck when the robot stayed near one point over this many last steps."""
STUCK_RADIUS = 2.0
"""Metres: radius of the circle a stuck robot stayed inside."""
OUTCOMES = ("running", "success", "collision", "timeout")
"""Names of the per-trial outcome codes 0..3 (0 only while a trial runs)."""
CPU_TRIAL_CHUNK = 32
"""Trials per rollout call on a CPU (see `run_trials`): measured against 16, 64 and all at once."""

EvalRecord = dict[str, Any]
"""One map's evaluation summary (plain, JSON-able dict; see `summarize`)."""
PolicyFn = Callable[[jax.Array], jax.Array]
"""Deterministic, jittable policy: obs [T, 61] -> physical actions [T, 2] (v m/s, omega rad/s)."""


# --------------------------------------------------------------------------- statistics


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) two-sided binomial interval for k successes in n trials."""
    k, n = int(k), int(n)
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n and n >= 1, got k={k}, n={n}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    alpha = 1.0 - level
    lo = 0.0 if k == 0 else float(stats.beta.ppf(alpha / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - alpha / 2, k + 1, n - k))
    return lo, hi


def pair_interval(rate: float, pairs: int, level: float = 0.95) -> tuple[float, float]:
    """Interval for a success `rate` measured over `pairs` start/goal pairs, the pairs taken as
    the independent samples: the Clopper-Pearson bounds with k = pairs * rate successes out of
    n = pairs (k need not be whole; the beta quantiles take it as it is).

    A deterministic policy's trials of one pair differ only in start heading and sensor noise,
    and in practice nearly all succeed or all fail, so 500 trials over 15 pairs say about as
    much as 15 trials. Each pair's success fraction lies in [0, 1], so its variance is at most
    that of a 0/1 trial with the same mean: this interval is conservative where outcomes vary
    within a pair, and exact where every pair is all or nothing.
    """
    if pairs < 1 or not 0.0 <= rate <= 1.0:
        raise ValueError(f"need pairs >= 1 and a rate in [0, 1], got {pairs}, {rate}")
    alpha = 1.0 - level
    k = pairs * float(rate)
    lo = 0.0 if k <= 0 else float(stats.beta.ppf(alpha / 2, k, pairs - k + 1))
    hi = 1.0 if k >= pairs else float(stats.beta.ppf(1 - alpha / 2, k + 1, pairs - k))
    return lo, hi


def pairs_tried(per_pair: Sequence[dict]) -> int:
    """How many pairs of a record's `per_pair` list had at least one trial (the samples of
    `pair_interval`)."""
    return sum(1 for p in per_pair if p["trials"])


def rate_record(k: int, n: int) -> dict[str, Any]:
    """{"rate": k/n, "ci": {"0.90": [lo, hi], "0.95": [...], "0.99": [...]}}."""
    ci = {f"{lvl:.2f}": list(clopper_pearson(k, n, lvl)) for lvl in CI_LEVELS}
    return {"rate": int(k) / int(n), "ci": ci}


def enclosing_radius(points: Any) -> float:
    """Radius of the smallest circle containing all `points` [N, 2] (0 for one point)."""
    pts = np.unique(np.asarray(points, np.float64).reshape(-1, 2), axis=0)
    if len(pts) <= 1:
        return 0.0
    pts = pts[np.random.default_rng(0).permutation(len(pts))]  # expected linear time
    p = [(float(x), float(y)) for x, y in pts]
    c = _diameter(p[0], p[1])
    for i in range(2, len(p)):
        if _inside(c, p[i]):
            continue
        c = (p[i][0], p[i][1], 0.0)  # p[i] lies on the circle of p[:i+1]
        for j in range(i):
            if _inside(c, p[j]):
                continue
            c = _diameter(p[i], p[j])  # p[i] and p[j] on it
            for k in range(j):
                if not _inside(c, p[k]):
                    c = _circumcircle(p[i], p[j], p[k])
    return c[2]


def _inside(c: tuple[float, float, float], q: tuple[float, float]) -> bool:
    """Whether point q lies in circle c = (x, y, r), with a nanometre of slack."""
    return math.hypot(q[0] - c[0], q[1] - c[1]) <= c[2] + 1e-9


def _diameter(a: tuple[float, float], b: tuple[float, float]) -> tuple[float, float, float]:
    """The circle with segment ab as diameter."""
    return ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2, math.hypot(a[0] - b[0], a[1] - b[1]) / 2)


def _circumcircle(a, b, c) -> tuple[float, float, float]:
    """The circle through a, b, c (the widest diameter circle if they are collinear)."""
    bx, by, cx, cy = b[0] - a[0], b[1] - a[1], c[0] - a[0], c[1] - a[1]
    d = 2.0 * (bx * cy - by * cx)
    if abs(d) < 1e-12 * max(1.0, bx * bx + by * by + cx * cx + cy * cy):
        return max((_diameter(a, b), _diameter(a, c), _diameter(b, c)), key=lambda e: e[2])
    b2, c2 = bx * bx + by * by, cx * cx + cy * cy
    ux, uy = (cy * b2 - by * c2) / d, (bx * c2 - cx * b2) / d
    r = max(math.hypot(ux, uy), math.hypot(ux - bx, uy - by), math.hypot(ux - cx, uy - cy))
    return (a[0] + ux, a[1] + uy, r)


# --------------------------------------------------------------------------- pairs


def default_pairs(
    env: NavEnv,
    params: EnvParams,
    map_id: int,
    seed: int = DEFAULT_PAIRS_SEED,
    count: int = DEFAULT_PAIR_COUNT,
) -> np.ndarray:
    """[count, 2, 2] (start xy, goal xy) drawn with the env's spawn sampler from a fixed key."""
    pose, goal = _draw_pairs(
        jnp.uint32(seed), params.bank, jnp.int32(map_id), env.cfg.min_goal_distance, count
    )
    return np.stack([np.asarray(pose)[:, :2], np.asarray(goal)], axis=1).astype(np.float64)


@partial(jax.jit, static_argnums=(3, 4))
def _draw_pairs(seed, bank, map_id, min_goal_distance: float, count: int):
    """(poses [count, 3], goals [count, 2]) from the key PRNGKey(seed)."""
    keys = jax.random.split(jax.random.PRNGKey(seed), count)
    draw = jax.vmap(sample_start_goal, in_axes=(0, None, None, None))
    return draw(keys, bank, map_id, min_goal_distance)


def pairs_path(map_path: Map | str | Path | None) -> Path | None:
    """`STEM.pairs.yaml` beside a map's YAML (None for a map without a file)."""
    if isinstance(map_path, Map):
        map_path = map_path.source
    if map_path is None:
        return None
    p = Path(map_path)
    return p.with_name(f"{p.stem}.pairs.yaml")


def pairs_for(
    map_path: Map | str | Path | None,
    env: NavEnv,
    params: EnvParams,
    map_id: int,
    seed: int = DEFAULT_PAIRS_SEED,
    count: int = DEFAULT_PAIR_COUNT,
) -> np.ndarray:
    """The map's stored pairs (`STEM.pairs.yaml` beside it) if present, else `default_pairs`."""
    path = pairs_path(map_path)
    if path is not None and path.is_file():
        return load_pairs(path)
    return default_pairs(env, params, map_id, seed, count)


def check_pairs(env: NavEnv, params: EnvParams, map_id: int, pairs: Any, name: str) -> np.ndarray:
    """Validated [P, 2, 2] float64 pairs: finite, start disc collision-free on the map."""
    arr = np.asarray(pairs, np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (2, 2) or arr.shape[0] == 0:
        raise ValueError(f"{name}: pairs must be a non-empty [P, 2, 2] array, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: pairs contain NaN or inf")
    xy = jnp.asarray(arr[:, 0], jnp.float32)
    hit = _collide_many(params.bank, jnp.int32(map_id), xy, env.cfg.radius, env.window)
    bad = np.nonzero(np.asarray(hit))[0]
    if len(bad):
        raise ValueError(
            f"{name}: start of pair(s) {bad.tolist()} overlaps an obstacle for radius "
            f"{env.cfg.radius} m"
        )
    return arr


@partial(jax.jit, static_argnums=(3, 4))
def _collide_many(bank, map_id, xy, radius: float, window: int) -> jax.Array:
    """[N] whether a disc at each xy [N, 2] overlaps an obstacle."""
    return jax.vmap(collides, in_axes=(None, None, 0, None, None))(bank, map_id, xy, radius, window)


def trial_keys(seed: int, trials: int) -> jax.Array:
    """[trials, 2] keys: trial t's is fold_in(PRNGKey(seed), t)."""
    return _trial_keys(jnp.uint32(seed), trials)


@partial(jax.jit, static_argnums=1)
def _trial_keys(seed, trials: int) -> jax.Array:
    """Jitted `trial_keys`."""
    base = jax.random.PRNGKey(seed)
    return jax.vmap(lambda t: jax.random.fold_in(base, t))(jnp.arange(trials, dtype=jnp.uint32))


@jax.jit
def start_headings(keys: jax.Array) -> jax.Array:
    """[T] start headings in [-pi, pi) drawn from the trial keys."""
    k_head = jax.vmap(lambda k: jax.random.split(k, 3)[0])(keys)
    return jax.vmap(lambda k: jax.random.uniform(k, (), minval=-jnp.pi, maxval=jnp.pi))(k_head)


# --------------------------------------------------------------------------- rollout


@dataclass(frozen=True)
class TrialResults:
    """Per-trial outcomes of one map (host arrays)."""

    outcome: np.ndarray  # [T] int8 code into OUTCOMES (1 success, 2 collision, 3 timeout)
    steps: np.ndarray  # [T] int32 steps of the first episode
    path_length: np.ndarray  # [T] float64 metres travelled in the first episode
    stuck_radius: np.ndarray  # [T] float64 m: enclosing circle of the last 201 xy (NaN: no timeout)
    stuck: np.ndarray  # [T] bool timeout with stuck_radius <= STUCK_RADIUS
    pair: np.ndarray  # [T] int64 pair index t mod P
    start: np.ndarray  # [T, 3] start pose (x m, y m, theta rad)
    goal: np.ndarray  # [T, 2] goal (x, y) metres
    paths: np.ndarray  # [R, S + 1, 2] float32 xy of the first R trials (p_0 = start)
    valid: np.ndarray  # [R, S + 1] bool: index <= steps of that trial


def guide_tables(map_: Map, pairs: np.ndarray, radius_m: float, lookahead_m: float) -> dict:
    """The global planner's waypoint tables of `pairs` [U, 2, 2] on `map_` for a rollout's
    `guide` (`jaxnav.planning.WaypointTable`, one per pair's goal): {"table": [U, H, W] int32,
    "origin": [2] float32, "resolution": [] float32}."""
    tables = [WaypointTable.build(map_, goal, radius_m, lookahead_m).table for _, goal in pairs]
    return {
        "table": np.stack(tables),
        "origin": np.asarray(map_.origin, np.float32),
        "resolution": np.float32(map_.resolution),
    }


def padded_guides(guides: list[dict | None]) -> list[dict | None]:
    """The maps' `guide_tables` padded to one table shape [U, H, W] (the largest of each) so
    that one compiled rollout serves every map: flat cell indices re-encoded for the padded
    width, the padding repeating each table's edge (a lookup beyond a map's grid reads its
    nearest cell, as the clip into the unpadded table did)."""
    shapes = [g["table"].shape for g in guides if g is not None]
    if not shapes:
        return guides
    u, h, w = (max(dims) for dims in zip(*shapes, strict=True))
    out = []
    for g in guides:
        if g is None:
            out.append(None)
            continue
        table = g["table"]
        gu, gh, gw = table.shape
        flat = (table // gw) * w + table % gw
        pad = ((0, u - gu), (0, h - gh), (0, w - gw))
        out.append(dict(g, table=np.pad(flat, pad, mode="edge").astype(np.int32)))
    return out


def make_rollout(env: NavEnv, policy_fn: PolicyFn, record_paths: int = 0) -> Callable:
    """Jitted `(params, map_id, starts [T, 2], goals [T, 2], keys [T, 2], policy_params=None,
    guide=None) -> device results`; with `policy_params`, the policy is called as
    `policy_fn(policy_params, obs)`, so new weights reuse the compiled rollout.

    With `guide` (`guide_tables`' dict plus "index": [T] int32, each trial's table) the policy
    sees, at every step, the planner's waypoint at the robot's position as its goal, in its
    current and its stacked past observations alike, as it would on a robot under a global
    planner; success is still judged at the trial's goal."""
    cfg = env.cfg
    max_steps = int(cfg.max_steps)
    ring_len = STUCK_STEPS + 1

    def rollout(params: EnvParams, map_id, starts, goals, keys, policy_params=None, guide=None):
        n = keys.shape[0]

        def guided_frames(state):  # [n, frame_dim] with the waypoints as the goals
            xy = state.pose[:, :2]
            table, origin, res = guide["table"], guide["origin"], guide["resolution"]
            goal = waypoints_from(table, origin, res, goals, xy, jnp, guide["index"])
            return jax.vmap(env.frame_toward, in_axes=(0, None, 0))(state, params, goal)

        r = min(record_paths, n)
        split = jax.vmap(lambda k: jax.random.split(k, 3))(keys)
        k_reset, k_run = split[:, 1], split[:, 2]
        heading = start_headings(keys)
        poses = jnp.concatenate([starts, heading[:, None]], axis=1).astype(jnp.float32)
        ids = jnp.full((n,), map_id, jnp.int32)
        obs, state = jax.vmap(env.reset_to, in_axes=(0, None, 0, 0, 0))(
            k_reset, params, ids, poses, goals.astype(jnp.float32)
        )
        xy0 = state.pose[:, :2]
        chunk = env.step_chunk(n)

        def step_all(step_keys, state, action):
            if chunk:
                return jax.lax.map(
                    lambda x: env.step(x[0], x[1], x[2], params),
                    (step_keys, state, action),
                    batch_size=chunk,
                )
            return jax.vmap(env.step, in_axes=(0, 0, 0, None))(step_keys, state, action, params)

        def cond(c):
            return (c["i"] < max_steps) & jnp.any(c["outcome"] == 0)

        def body(c):
            i = c["i"]
            running = c["outcome"] == 0
            seen, past = c["obs"], c["past"]
            if guide is not None:  # the env's stack and push, of the guided frames
                frame = guided_frames(c["state"])
                seen = jax.vmap(env.stack)(frame, past)
                past = jax.vmap(env.push)(frame, past)
            raw = policy_fn(seen) if policy_params is None else policy_fn(policy_params, seen)
            action = jnp.asarray(raw, jnp.float32).reshape(n, 2)
            step_keys = jax.vmap(jax.random.fold_in, in_axes=(0, None))(k_run, i)
            obs, state, _, _, _, info = step_all(step_keys, c["state"], action)
            pre = info["final_pose"][:, :2]  # after the move, before any auto-reset
            code = jnp.where(
                info["success"],
                1,
                jnp.where(info["collision"], 2, jnp.where(info["timeout"], 3, 0)),
            ).astype(jnp.int8)
            seg = jnp.linalg.norm(pre - c["xy"], axis=1)
            slot = (i + 1) % ring_len
            old = c["ring"][:, slot]
            held = jnp.where(running[:r, None], pre[:r], c["paths"][:, i])
            return dict(
                i=i + 1,
                obs=obs,
                past=past,
                state=state,
                outcome=jnp.where(running, code, c["outcome"]),
                steps=jnp.where(running, info["episode_length"], c["steps"]),
                length=c["length"] + jnp.where(running, seg, 0.0),
                xy=jnp.where(running[:, None], pre, c["xy"]),
                ring=c["ring"].at[:, slot].set(jnp.where(running[:, None], pre, old)),
                paths=c["paths"].at[:, i + 1].set(held),
            )

        past = None  # the guided past frames [n, history_steps, frame_dim], newest first
        if guide is not None:
            past = jax.vmap(env.first_history)(guided_frames(state))
        init = dict(
            i=jnp.zeros((), jnp.int32),
            obs=obs,
            past=past,
            state=state,
            outcome=jnp.zeros((n,), jnp.int8),
            steps=jnp.zeros((n,), jnp.int32),
            length=jnp.zeros((n,), jnp.float32),
            xy=xy0,
            ring=jnp.broadcast_to(xy0[:, None], (n, ring_len, 2)),
            paths=jnp.zeros((r, max_steps + 1, 2), jnp.float32).at[:, 0].set(xy0[:r]),
        )
        final = jax.lax.while_loop(cond, body, init)
        return {
            "outcome": final["outcome"],
            "steps": final["steps"],
            "path_length": final["length"],
            "ring": final["ring"],
            "paths": final["paths"],
            "start": state.pose,
            "goal": state.goal,
        }

    return jax.jit(rollout)


def _gather_chunks(parts: list[dict], order: np.ndarray, trials: int, recorded: int) -> dict:
    """The rollout outputs of the chunks of `order` (trials, then padding) in trial order."""
    where = np.empty(trials, np.int64)
    where[order[:trials]] = np.arange(trials)  # the padding after them repeats a trial
    out = {}
    for key in ("outcome", "steps", "path_length", "ring", "start", "goal"):
        out[key] = np.concatenate([np.asarray(p[key]) for p in parts])[where]
    # Each chunk recorded its first rows and the recorded trials lead `order`, so the first
    # `recorded` rows of all chunks' paths are theirs, in order.
    out["paths"] = np.concatenate([np.asarray(p["paths"]) for p in parts])[:recorded]
    return out


def trial_chunk_size(chunk: int, trials: int) -> int:
    """Trials per rollout call for `chunk` (-1 = automatic: `CPU_TRIAL_CHUNK` on a CPU, all at
    once on an accelerator; 0 = all at once), balanced so the chunks have equal sizes."""
    if chunk < 0:
        chunk = CPU_TRIAL_CHUNK if jax.default_backend() == "cpu" else 0
    if chunk == 0 or chunk >= trials:
        return trials
    return -(-trials // -(-trials // chunk))  # ceil(trials / number of chunks)


def trial_order(pair: np.ndarray, recorded: int) -> np.ndarray:
    """Trial indices in the order they are grouped into chunks: the `recorded` ones (whose
    paths are kept) first, then the others by pair, so a pair whose trials all run to the
    timeout keeps as few chunks stepping as possible."""
    rest = np.arange(recorded, len(pair))
    return np.concatenate([np.arange(recorded), rest[np.argsort(pair[recorded:], kind="stable")]])


def run_trials(
    rollout: Callable,
    params: EnvParams,
    map_id: int,
    pairs: np.ndarray,
    trials: int,
    seed: int,
    policy_params=None,
    record_paths: int = 0,
    chunk: int = -1,
    guide: dict | None = None,
) -> TrialResults:
    """Run `trials` keyed trials cycling through `pairs` [P, 2, 2] with a `make_rollout` fn
    (made with the same `record_paths`), `trial_chunk_size(chunk)` trials per call; with
    `guide` (`guide_tables` of the first min(P, trials) pairs) under the global planner.

    Chunks run one after the other, each until its own trials have ended, so trials that end
    early stop costing once their chunk is done; a trial's result does not depend on its chunk.
    """
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    pairs = np.asarray(pairs, np.float64)
    pair = np.arange(trials) % len(pairs)
    recorded = min(record_paths, trials)
    size = trial_chunk_size(chunk, trials)
    order = trial_order(pair, recorded)
    order = np.concatenate([order, np.full(-len(order) % size, order[-1])])  # pad: repeat one
    starts = jnp.asarray(pairs[pair[order], 0], jnp.float32)
    goals = jnp.asarray(pairs[pair[order], 1], jnp.float32)
    keys = trial_keys(seed, trials)[jnp.asarray(order)]
    parts = []
    for lo in range(0, len(order), size):
        part = slice(lo, lo + size)
        chunk_guide = None
        if guide is not None:
            chunk_guide = dict(guide, index=jnp.asarray(pair[order][part], jnp.int32))
        out = rollout(
            params,
            jnp.int32(map_id),
            starts[part],
            goals[part],
            keys[part],
            policy_params,
            chunk_guide,
        )
        parts.append(jax.device_get(out))
    out = _gather_chunks(parts, order, trials, recorded)
    outcome = np.asarray(out["outcome"], np.int8)
    if (outcome == 0).any():
        raise RuntimeError("some trials did not finish within cfg.max_steps (env timeout differs?)")
    steps = np.asarray(out["steps"], np.int32)
    timeout = outcome == OUTCOMES.index("timeout")
    radius = np.full(trials, np.nan)
    for t in np.nonzero(timeout)[0]:
        radius[t] = enclosing_radius(out["ring"][t])
    stuck = timeout & (np.nan_to_num(radius, nan=np.inf) <= STUCK_RADIUS)
    paths = np.array(out["paths"], np.float32)
    idx = np.arange(paths.shape[1])
    valid = idx[None, :] <= steps[: len(paths), None]
    for k in range(len(paths)):  # hold the terminal position after the end (for pictures)
        paths[k, steps[k] + 1 :] = paths[k, steps[k]]
    return TrialResults(
        outcome=outcome,
        steps=steps,
        path_length=np.asarray(out["path_length"], np.float64),
        stuck_radius=radius,
        stuck=stuck,
        pair=pair,
        start=np.asarray(out["start"], np.float64),
        goal=np.asarray(out["goal"], np.float64),
        paths=paths,
        valid=valid,
    )


# --------------------------------------------------------------------------- records


def summarize(res: TrialResults, pairs: np.ndarray) -> EvalRecord:
    """The JSON-able EvalRecord of one map's trials."""
    n = len(res.outcome)
    succ = res.outcome == 1
    coll = res.outcome == 2
    tout = res.outcome == 3
    s_rec, c_rec, t_rec = (rate_record(int(x.sum()), n) for x in (succ, coll, tout))
    per_pair = []
    for p in range(len(pairs)):
        sel = res.pair == p
        per_pair.append(
            {
                "pair": p,
                "start": [float(v) for v in pairs[p, 0]],
                "goal": [float(v) for v in pairs[p, 1]],
                "trials": int(sel.sum()),
                "successes": int((sel & succ).sum()),
                "collisions": int((sel & coll).sum()),
                "timeouts": int((sel & tout).sum()),
            }
        )
    k = int(succ.sum())
    used = pairs_tried(per_pair)
    pair_ci = {f"{lvl:.2f}": list(pair_interval(s_rec["rate"], used, lvl)) for lvl in CI_LEVELS}
    return {
        "trials": n,
        "successes": k,
        "collisions": int(coll.sum()),
        "timeouts": int(tout.sum()),
        "success_rate": s_rec["rate"],
        "collision_rate": c_rec["rate"],
        "timeout_rate": t_rec["rate"],
        "ci": s_rec["ci"],
        "pair_ci": pair_ci,
        "collision_ci": c_rec["ci"],
        "timeout_ci": t_rec["ci"],
        "per_pair": per_pair,
        "stuck": int(res.stuck.sum()),
        "mean_steps_success": float(res.steps[succ].mean()) if k else None,
        "mean_path_length_success": float(res.path_length[succ].mean()) if k else None,
    }


def _stem(m: Map | str | Path) -> str:
    """A map's name (its file stem)."""
    return m.name if isinstance(m, Map) else Path(m).stem


def evaluate_policy(
    policy_fn: PolicyFn,
    maps: Sequence[Map | str | Path] | Map | str | Path,
    cfg: EnvConfig = EVAL_ENV,
    trials: int = 500,
    seed: int = 0,
    pairs: Sequence[Any | None] | None = None,
    record_paths: int = 0,
    guide_lookahead: float = 0.0,
) -> dict[str, EvalRecord]:
    """Evaluate a deterministic policy on each map by the §8 protocol: {stem: EvalRecord}.

    `pairs` gives per map a [P, 2, 2] array or None (None: `pairs_for`: the map's
    `STEM.pairs.yaml`, else 15 pairs drawn from the fixed `DEFAULT_PAIRS_SEED`; `seed` only keys
    the trials). With `record_paths` = R > 0 each record also holds
    `"paths"`: {"xy": [R, S + 1, 2] array, "valid": [R, S + 1] bool array, "outcome": [R] names,
    "start": [R, 3], "goal": [R, 2]} for the first R trials (arrays: pop it before writing JSON).
    With `guide_lookahead` > 0 the policy drives under the global planner (`make_rollout`).
    """
    evaluator = Evaluator(
        policy_fn, maps, cfg, trials, seed, pairs, record_paths, guide_lookahead=guide_lookahead
    )
    return evaluator(None)


class Evaluator:
    """The protocol compiled once for some maps; call it with new policy weights each time.

    `policy_fn(policy_params, obs)` when called with weights, `policy_fn(obs)` with None.
    `trial_chunk`: trials per rollout call (`trial_chunk_size`: -1 automatic, 0 all at once).
    `guide_lookahead` > 0: the policy's goal is the global planner's waypoint this many metres
    of path ahead (`jaxnav.planning`, planned for `cfg.radius`); 0: the goal itself (§8).
    """

    def __init__(
        self,
        policy_fn: Callable,
        maps: Sequence[Map | str | Path] | Map | str | Path,
        cfg: EnvConfig = EVAL_ENV,
        trials: int = 500,
        seed: int = 0,
        pairs: Sequence[Any | None] | None = None,
        record_paths: int = 0,
        trial_chunk: int = -1,
        guide_lookahead: float = 0.0,
    ):
        if isinstance(maps, (Map, str, Path)):
            maps = [maps]
        maps = list(maps)
        if pairs is not None and len(pairs) != len(maps):
            raise ValueError(f"pairs has {len(pairs)} entries for {len(maps)} maps")
        self.stems = [_stem(m) for m in maps]
        if len(set(self.stems)) != len(self.stems):
            raise ValueError(f"map stems must be distinct, got {self.stems}")
        loaded = [m if isinstance(m, Map) else load_map(m) for m in maps]
        self.env, self.params = make_env(loaded, cfg)
        self.rollout = make_rollout(self.env, policy_fn, record_paths)
        self.trials, self.seed, self.record_paths = trials, seed, record_paths
        self.trial_chunk = trial_chunk
        self.pairs, self.pair_files = [], []
        for map_id, (src, stem) in enumerate(zip(maps, self.stems, strict=True)):
            given = None if pairs is None else pairs[map_id]
            file = pairs_path(src) if given is None else None
            if given is None:
                given = pairs_for(src, self.env, self.params, map_id)
            self.pairs.append(check_pairs(self.env, self.params, map_id, given, stem))
            self.pair_files.append(str(file) if file is not None and file.is_file() else None)
        if not guide_lookahead >= 0:
            raise ValueError(f"guide_lookahead must be >= 0 metres, got {guide_lookahead}")
        self.guide_lookahead = float(guide_lookahead)
        self.guides = padded_guides(  # the pairs the trials use: trial t takes pair t mod P
            [
                guide_tables(m, p[:trials], cfg.radius, guide_lookahead)
                if guide_lookahead
                else None
                for m, p in zip(loaded, self.pairs, strict=True)
            ]
        )

    def __call__(self, policy_params=None) -> dict[str, EvalRecord]:
        """{stem: EvalRecord} for the policy with these weights."""
        records: dict[str, EvalRecord] = {}
        for map_id, stem in enumerate(self.stems):
            p = self.pairs[map_id]
            res = run_trials(
                self.rollout,
                self.params,
                map_id,
                p,
                self.trials,
                self.seed,
                policy_params,
                self.record_paths,
                self.trial_chunk,
                self.guides[map_id],
            )
            rec = summarize(res, p)
            rec["seed"] = int(self.seed)
            if self.guide_lookahead:
                rec["guide_lookahead_m"] = self.guide_lookahead
            rec["pairs_file"] = self.pair_files[map_id]
            if self.record_paths > 0:
                rec["paths"] = {
                    "xy": res.paths,
                    "valid": res.valid,
                    "outcome": [OUTCOMES[int(o)] for o in res.outcome[: len(res.paths)]],
                    "start": res.start[: len(res.paths)],
                    "goal": res.goal[: len(res.paths)],
                }
            records[stem] = rec
        return records
