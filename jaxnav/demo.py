"""`python -m jaxnav.demo`: a hand-written reactive policy (no learning) driving robots in NavEnv.

Each robot heads for its goal and slows down / turns away when the LiDAR sees an obstacle ahead.
Its first episode is recorded and drawn with `jaxnav.viz.plot_trajectories`.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.config import EnvConfig
from jaxnav.env import EnvParams, NavEnv, make_env
from jaxnav.maps import load_map
from jaxnav.sim.lidar import beam_offsets

SLOW_AT = 1.2  # metres of free path ahead below which the robot slows and turns away
STOP_AT = 0.3  # metres of free path ahead at which it stops and only turns
CORRIDOR_MARGIN = 0.12  # metres beside the robot's disc that count as its path
OUTCOMES = ("success", "collision", "timeout")


def group_angles(cfg: EnvConfig) -> np.ndarray:
    """[num_groups] mean beam angle of each LiDAR group relative to the heading, radians."""
    return beam_offsets(cfg).reshape(cfg.num_groups, cfg.beam_group).mean(axis=1)


def reactive_policy(obs: jax.Array, cfg: EnvConfig) -> jax.Array:
    """[N, 2] (v m/s, ω rad/s) from [N, obs_dim] observations: goal seeking plus front avoidance.

    Steers at the goal bearing (ω = clip(2·bearing)); the free path ahead is the nearer of the
    three front group minima and the closest return inside the robot's forward corridor; as it
    shrinks the robot slows (v = v_max at SLOW_AT, 0 at STOP_AT) and turns toward the side with
    more room.
    """
    rng = cfg.max_range
    angles = jnp.asarray(group_angles(cfg))
    bearing = obs[:, 1] * jnp.pi  # radians, positive = goal to the left
    lidar = obs[:, 4:] * rng  # [N, 57] metres, group 0 rightmost
    forward = lidar * jnp.cos(angles)
    in_corridor = (jnp.abs(lidar * jnp.sin(angles)) < cfg.radius + CORRIDOR_MARGIN) & (forward > 0)
    corridor = jnp.min(jnp.where(in_corridor, forward - cfg.radius, rng), axis=1)
    mid = cfg.num_groups // 2  # the group straight ahead (28 of 57)
    front = jnp.min(lidar[:, mid - 1 : mid + 2], axis=1)  # obs[4+27:4+30] by default, metres
    ahead = jnp.minimum(front - cfg.radius, corridor)
    free = jnp.clip((ahead - STOP_AT) / (SLOW_AT - STOP_AT), 0.0, 1.0)
    w_goal = jnp.clip(2.0 * bearing, -cfg.w_max, cfg.w_max)
    half = cfg.num_groups // 2
    left = jnp.mean(lidar[:, half + 1 :], axis=1)
    right = jnp.mean(lidar[:, :half], axis=1)
    w_away = jnp.where(left >= right, cfg.w_max, -cfg.w_max)
    omega = free * w_goal + (1.0 - free) * w_away
    v = cfg.v_max * free * jnp.clip(jnp.cos(bearing), 0.2, 1.0)
    return jnp.stack([v, omega], axis=1)


def make_rollout(env: NavEnv, num_robots: int, num_steps: int):
    """Jitted `(key, params) -> (start state, (poses [T,N,3], success, collision, timeout [T,N]))`.

    Reset and all steps compile into one program; poses are taken before each step, so a robot's
    recorded path ends at its last pose before the move that finished the episode.
    """

    def step(carry, _):
        key, obs, state, params = carry
        key, k_step = jax.random.split(key)
        action = reactive_policy(obs, env.cfg)
        obs, nxt, _, _, _, info = env.batch_step(k_step, state, action, params)
        out = (state.pose, info["success"], info["collision"], info["timeout"])
        return (key, obs, nxt, params), out

    @jax.jit
    def rollout(key: jax.Array, params: EnvParams):
        k_reset, k_run = jax.random.split(key)
        obs, state = env.batch_reset(k_reset, params, num_robots)
        _, out = jax.lax.scan(step, (k_run, obs, state, params), None, length=num_steps)
        return state, out

    return rollout


def first_episodes(
    poses: np.ndarray, success: np.ndarray, collision: np.ndarray, timeout: np.ndarray
) -> tuple[list[np.ndarray], list[str]]:
    """Per robot, the [T_i, 2] pre-step positions of its first episode and its outcome."""
    flags = np.stack([success, collision, timeout], axis=-1)  # [T, N, 3]
    done = flags.any(axis=-1)
    paths, outcomes = [], []
    for i in range(poses.shape[1]):
        ends = np.flatnonzero(done[:, i])
        if len(ends):
            t = int(ends[0])
            paths.append(poses[: t + 1, i, :2])
            outcomes.append(OUTCOMES[int(np.argmax(flags[t, i]))])
        else:
            paths.append(poses[:, i, :2])
            outcomes.append("running")
    return paths, outcomes


def run_demo(
    map_path: str | Path = "maps/train_small.yaml",
    robots: int = 8,
    steps: int = 300,
    seed: int = 0,
    out: str | Path = "runs/demo",
    max_steps: int | None = None,
) -> dict:
    """Run the reactive policy and write `out/trajectories.png`; returns counts and the path."""
    m = load_map(map_path)
    cfg = EnvConfig(max_steps=max_steps or steps)
    env, params = make_env([m], cfg)
    t0 = time.perf_counter()
    state, outs = make_rollout(env, robots, steps)(jax.random.PRNGKey(seed), params)
    poses, success, collision, timeout = (np.asarray(a) for a in outs)
    elapsed = time.perf_counter() - t0
    paths, outcomes = first_episodes(poses, success, collision, timeout)
    from jaxnav.viz import plot_trajectories

    counts = {k: outcomes.count(k) for k in (*OUTCOMES, "running")}
    title = (
        f"{m.name}: reactive policy, {robots} robots, {steps} steps - "
        f"{counts['success']} success, {counts['collision']} collision, "
        f"{counts['timeout']} timeout"
    )
    png = plot_trajectories(
        m,
        paths,
        starts=np.asarray(state.pose[:, :2]),
        goals=np.asarray(state.goal),
        outcomes=outcomes,
        path=Path(out) / "trajectories.png",
        title=title,
        goal_radius=cfg.goal_radius,
    )
    return {**counts, "png": png, "seconds": elapsed}


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(
        prog="python -m jaxnav.demo",
        description="Drive robots with a hand-written reactive policy (no learning) and plot "
        "each robot's first episode.",
    )
    parser.add_argument(
        "--map", default="maps/train_small.yaml", help="map_server YAML of the map to drive on"
    )
    parser.add_argument("--robots", type=int, default=8, help="number of robots run in lockstep")
    parser.add_argument("--steps", type=int, default=300, help="control steps to simulate")
    parser.add_argument("--seed", type=int, default=0, help="PRNG seed for starts, goals, noise")
    parser.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="episode step limit before a timeout (default: --steps, so every episode ends)",
    )
    parser.add_argument(
        "--out", default="runs/demo", help="output folder; trajectories.png is written there"
    )
    args = parser.parse_args(argv)
    if args.robots < 1 or args.steps < 1:
        parser.error("--robots and --steps must be >= 1")
    res = run_demo(args.map, args.robots, args.steps, args.seed, args.out, args.max_steps)
    robots = f"{args.robots} robot" + "s" * (args.robots != 1)
    print(
        f"{robots}, {args.steps} steps: {res['success']} successes, "
        f"{res['collision']} collisions, {res['timeout']} timeouts"
        + (f", {res['running']} unfinished" if res["running"] else "")
        + f" ({res['seconds']:.1f} s incl. compile)"
    )
    print(f"wrote {res['png']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
