"""Random-action soak over every bundled map, counting broken simulator invariants.

N robots with uniform random actions step through all maps in `maps/` (one MapBank, robots
spread over the maps at random and redrawing their map every `--switch-every` of their own
episodes) for `--robot-steps` robot-steps (10 million by default; issue 6.5). After every step
the compiled loop counts, on the device, the invariant violations:

* `nonfinite`: NaN or inf in the observation, the reward, the pre-reset observation, the gain G,
  the goal distance or the robot's pose and velocity;
* `obs_out_of_range`: a LiDAR value outside [0, 1] (they are normalised by the maximum range);
* `outside_map`: a robot whose position is outside its map's world rectangle;
* `overlapping`: a robot (after the step's auto-reset) whose disc overlaps an occupied cell,
  which the collision check must have prevented.

It prints one JSON document (one line): the counts (all zero when the simulator is sound),
episodes by outcome and per map, the rate, machine and commit. Exit status 1 when any count is
non-zero.

    python -m jaxnav.bench soak                          # 10 M robot-steps, 1024 robots
    python -m jaxnav.bench soak --robot-steps 20000 --robots 16   # seconds (tests)
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import make_env
from jaxnav.bench.common import log, parser, print_document, provenance, uniform_actions
from jaxnav.config import FIDELITIES, EnvConfig, fidelity_config
from jaxnav.mapgen import MAPS_DIR  # the bundled maps/ folder
from jaxnav.sim.kinematics import collides

VIOLATIONS = ("nonfinite", "obs_out_of_range", "outside_map", "overlapping")
"""The invariants counted per robot-step (see the module docstring)."""
DEFAULT_ROBOT_STEPS = 10_000_000
STEPS_PER_CALL = 256
"""Control steps per compiled call (one progress update each)."""


def build_parser() -> argparse.ArgumentParser:
    """The `soak` benchmark's flags."""
    p = parser("soak", __doc__)
    p.add_argument(
        "--robot-steps", type=int, default=DEFAULT_ROBOT_STEPS,
        help="robot-steps in all (default %(default)s), rounded up to whole calls",
    )  # fmt: skip
    p.add_argument("--robots", type=int, default=1024, help="robots in lockstep (%(default)s)")
    p.add_argument(
        "--maps", nargs="+", metavar="YAML",
        help="map files (default: every maps/*.yaml, the eight bundled maps)",
    )  # fmt: skip
    p.add_argument(
        "--switch-every", type=int, default=20,
        help="each robot redraws its map after this many of its episodes (%(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--fidelity", default="default", choices=sorted(FIDELITIES),
        help="simulator fidelity (%(default)s)",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="random seed (%(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    return p


def bundled_maps() -> list[Path]:
    """Every map YAML in maps/ (not the pairs files)."""
    return sorted(p for p in MAPS_DIR.glob("*.yaml") if not p.name.endswith(".pairs.yaml"))


def violations(env, params, state, obs, reward, info) -> jax.Array:
    """[len(VIOLATIONS)] int32 counts over the robots of one step's outputs (see VIOLATIONS)."""
    bank = params.bank
    values = (obs, reward, info["final_obs"], info["gain"], info["distance"])
    values += (state.pose, state.velocity)
    nonfinite = sum(jnp.sum(~jnp.isfinite(v), dtype=jnp.int32) for v in values)
    frames = obs.reshape(obs.shape[0], env.cfg.obs_history, env.cfg.frame_dim)
    lidar = frames[:, :, 4:]
    out_of_range = jnp.sum((lidar < 0.0) | (lidar > 1.0), dtype=jnp.int32)
    xy = state.pose[:, :2]
    lo, size = bank.origin[state.map_id], bank.size_m[state.map_id]
    outside = jnp.sum(jnp.any((xy < lo) | (xy > lo + size), axis=-1), dtype=jnp.int32)
    radius = jnp.full(xy.shape[:1], env.cfg.radius) if state.radius is None else state.radius
    hit = jax.vmap(lambda m, p, r: collides(bank, m, p, r, env.window))(state.map_id, xy, radius)
    return jnp.stack([nonfinite, out_of_range, outside, jnp.sum(hit, dtype=jnp.int32)])


def make_soak(env, params, num_robots: int, steps: int):
    """A jitted `soak(carry) -> carry` of `steps` random-action steps; carry = (key, state,
    violation counts [4], outcome counts [3] (success, collision, timeout), episodes per map
    [M])."""
    num_maps = params.bank.num_maps

    def body(carry, _):
        key, state, bad, outcomes, per_map = carry
        key, k_act, k_step = jax.random.split(key, 3)
        actions = uniform_actions(k_act, num_robots, env.cfg)
        obs, state, reward, _, _, info = env.batch_step(k_step, state, actions, params)
        ended = jnp.stack([info["success"], info["collision"], info["timeout"]], -1)
        done = jnp.any(ended, axis=-1)
        per_map = per_map + jnp.zeros(num_maps, jnp.int32).at[info["map_id"]].add(done)
        outcomes = outcomes + jnp.sum(ended, axis=0, dtype=jnp.int32)
        bad = bad + violations(env, params, state, obs, reward, info)
        return (key, state, bad, outcomes, per_map), None

    def soak(carry):
        return jax.lax.scan(body, carry, None, length=steps)[0]

    return jax.jit(soak, donate_argnums=0)


def run(args: argparse.Namespace) -> dict:
    """The soak document; see the module docstring."""
    from tqdm import tqdm

    if args.robots < 1 or args.robot_steps < 1 or args.switch_every < 1:
        raise SystemExit("bench soak: --robots, --robot-steps and --switch-every must be >= 1")
    map_files = [Path(m) for m in args.maps] if args.maps else bundled_maps()
    cfg = fidelity_config(args.fidelity, EnvConfig(map_switch_episodes=args.switch_every))
    env, params = make_env([str(m) for m in map_files], cfg)
    calls = math.ceil(args.robot_steps / (args.robots * STEPS_PER_CALL))
    steps = min(STEPS_PER_CALL, math.ceil(args.robot_steps / args.robots))
    soak = make_soak(env, params, args.robots, steps)
    key, k_reset = jax.random.split(jax.random.PRNGKey(args.seed))
    _, state = jax.jit(env.batch_reset, static_argnums=2)(k_reset, params, args.robots)
    carry = (
        key,
        state,
        jnp.zeros(len(VIOLATIONS), jnp.int32),
        jnp.zeros(3, jnp.int32),
        jnp.zeros(params.bank.num_maps, jnp.int32),
    )
    log(f"soak: {args.robots} robots x {steps * calls} steps on {len(map_files)} maps")
    t0 = time.perf_counter()
    carry = jax.block_until_ready(soak(carry))  # the first call compiles
    compile_and_first_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    bar = tqdm(total=calls, initial=1, desc="soak", unit="call", disable=args.no_progress)
    for _ in range(calls - 1):
        carry = soak(carry)
        jax.block_until_ready(carry[2])
        bar.update(1)
    bar.close()
    steady_s = time.perf_counter() - t1
    _, state, bad, outcomes, per_map = jax.device_get(carry)
    robot_steps = args.robots * steps * calls
    counts = {name: int(v) for name, v in zip(VIOLATIONS, bad, strict=True)}
    return {
        "bench": "soak",
        "robot_steps": robot_steps,
        "robots": args.robots,
        "steps_per_robot": steps * calls,
        "fidelity": args.fidelity,
        "maps": [m.stem for m in map_files],
        "violations": counts,
        "ok": not any(counts.values()),
        "episodes": dict(zip(("success", "collision", "timeout"), map(int, outcomes), strict=True)),
        "episodes_per_map": dict(zip(env.bank.names, map(int, per_map), strict=True)),
        "robot_steps_per_s": (
            args.robots * steps * (calls - 1) / steady_s if calls > 1 and steady_s > 0 else None
        ),
        "first_call_s": compile_and_first_s,
        "wall_s": time.perf_counter() - t0,
        "finite_final_state": bool(np.isfinite(state.pose).all()),
        **provenance(),
    }


def main(argv: list[str]) -> int:
    """Run the soak with these flags and print its document on stdout; 1 when it counted any
    violation, else 0."""
    doc = print_document(lambda: run(build_parser().parse_args(argv)))
    if not doc["ok"]:
        print(f"bench soak: invariant violations: {doc['violations']}", file=sys.stderr)
        return 1
    return 0
