"""Where the env step's time goes: each part of `NavEnv.step` timed alone, per map.

For N robots on one map, the robots first drive `--warm-steps` random-action steps (so poses,
grids and episode lengths look like training, not like a fresh reset), then each part runs
vmapped over the N robots in a jitted scan of K calls, timed round-robin with the full step:

* ``lidar``: `scan_bank_with_returns` at the robots' poses (the 684-beam march);
* ``knowledge``: `update_knowledge` of each robot's grid from its scan at its pose (the known
  cells and G);
* ``integrate``: `NavEnv.integrate` (the collision-checked sub-steps of the motion);
* ``reward``: the reward function on the step's inputs;
* ``reset``: drawing every robot's next episode (`_reset_state`) and the leaf-wise select that
  applies it to the robots that finished;
* ``step``: the whole `batch_step` (the parts above plus what glues them).

Each part runs over the robots as `batch_step` does (in chunks of `EnvConfig.step_chunk` robots
on a CPU), so its share is the share it has inside the step.

Every part's rate is robot-calls/s and its share is its time over the full step's; the parts do
not add up to the step exactly (XLA fuses across them in the real step). Grid and window sizes of
the known-cell grid are reported per map, since they are what changes with the map's size.

    python -m jaxnav.bench parts --maps all --robots 1024
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp

import jaxnav
from jaxnav.bench.common import log, now_utc, parser, print_document, provenance, uniform_actions
from jaxnav.bench.timing import Runner, strong_types, time_round_robin
from jaxnav.config import EnvConfig
from jaxnav.mapgen import load_maps
from jaxnav.maps import bundled_map_names
from jaxnav.rewards import RewardInputs
from jaxnav.sim.knowledge import update_knowledge
from jaxnav.sim.lidar import scan_bank_with_returns

PARTS = ("lidar", "knowledge", "integrate", "reward", "reset", "step")


def _rollout(env, params, n: int, steps: int, seed: int = 0):
    """Robots after `steps` random-action steps from a reset (their state, last actions)."""

    def body(carry, key):
        state = carry
        k_act, k_step = jax.random.split(key)
        actions = uniform_actions(k_act, n, env.cfg)
        _, state, *_ = env.batch_step(k_step, state, actions, params)
        return state, None

    key = jax.random.PRNGKey(seed)
    _, state = jax.jit(env.batch_reset, static_argnums=2)(key, params, n)
    if not steps:
        return state
    keys = jax.random.split(jax.random.fold_in(key, 1), steps)
    return jax.jit(lambda s, k: jax.lax.scan(body, s, k)[0])(state, keys)


def scans(env, params, state) -> jax.Array:
    """The robots' scans at their poses [n, num_beams] metres (0 for a dropped beam)."""
    cfg = env.cfg

    def one(key, m, p):
        r, ret = scan_bank_with_returns(params.bank, m, p, cfg, key, params.range_noise)
        return jnp.where(ret, r, 0.0)

    keys = jax.random.split(jax.random.PRNGKey(7), state.pose.shape[0])
    return jax.jit(jax.vmap(one))(keys, state.map_id, state.pose)


def part_functions(env, params, n: int, ranges: jax.Array):
    """name -> `f(key, state) -> scalar` for each part, vmapped over the `n` robots; the
    known-cell part updates from `ranges` [n, num_beams], the scans at the robots' poses."""
    cfg = env.cfg
    chunk = env.step_chunk(n)

    def robots(fn):
        """`fn` over the robot axis as `batch_step` runs it: chunks of `chunk` robots in a loop
        on a CPU (`EnvConfig.step_chunk`), one vmap otherwise."""
        if not chunk:
            return jax.vmap(fn)
        return lambda *xs: jax.lax.map(lambda x: fn(*x), xs, batch_size=chunk)

    def lidar(key, state):
        keys = jax.random.split(key, n)
        r, ret = robots(
            lambda k, m, p: scan_bank_with_returns(params.bank, m, p, cfg, k, params.range_noise)
        )(keys, state.map_id, state.pose)
        return r.sum() + ret.sum()

    def knowledge(key, state):
        known, gain = robots(
            lambda kn, m, p, r: update_knowledge(env.knowledge, kn, params.bank, m, p, r, cfg)
        )(state.known, state.map_id, state.pose, ranges)
        return gain.sum() + known.sum()

    def integrate(key, state):
        actions = uniform_actions(key, n, cfg)
        pose, vel, _, col, reach, _ = robots(lambda s, a: env.integrate(s, a, params))(
            state, actions
        )
        return pose.sum() + vel.sum() + col.sum() + reach.sum()

    def reward(key, state):
        u = jax.random.uniform(key, (n, cfg.num_beams))
        inputs = RewardInputs(
            distance=u[:, 0] * 10,
            prev_distance=u[:, 1] * 10,
            gain=u[:, 2] * 50,
            ranges_norm=u,
            lidar_min=u[:, : cfg.num_groups],
            v=u[:, 3],
            omega=u[:, 4] - 0.5,
            collided=u[:, 5] < 0.01,
            reached=u[:, 6] < 0.01,
            timed_out=u[:, 7] < 0.01,
        )
        return robots(env.reward_fn)(inputs).sum()

    def reset(key, state):
        keys = jax.random.split(key, n)
        done = jax.random.uniform(jax.random.fold_in(key, 1), (n,)) < 0.01
        fresh = robots(lambda k, s: env._reset_state(k, s, params))(keys, state)
        nxt = jax.tree_util.tree_map(
            lambda r, m: jnp.where(done.reshape((-1,) + (1,) * (m.ndim - 1)), r, m), fresh, state
        )
        return sum(jnp.sum(x.astype(jnp.float32)) for x in jax.tree_util.tree_leaves(nxt))

    def step(key, state):
        k_act, k_step = jax.random.split(key)
        obs, nxt, rew, *_ = env.batch_step(k_step, state, uniform_actions(k_act, n, cfg), params)
        return obs.sum() + rew.sum() + nxt.known.sum()

    return {
        "lidar": lidar,
        "knowledge": knowledge,
        "integrate": integrate,
        "reward": reward,
        "reset": reset,
        "step": step,
    }


def part_runner(fn, state, n: int, calls: int, repeats: int) -> Runner:
    """`calls` evaluations of `fn` at the same robots in one jitted scan (outputs summed)."""

    def run(carry):
        def body(c, _):
            key, acc = c
            key, k = jax.random.split(key)
            return (key, acc + fn(k, state).astype(jnp.float32)), None

        return jax.lax.scan(body, carry, None, length=calls)[0]

    call = jax.jit(run)
    carry = strong_types((jax.random.PRNGKey(3), jnp.zeros((), jnp.float32)))
    return Runner(n=n, steps=calls, call=call, carry=carry, repeats=repeats)


def profile_map(
    name: str, cfg: EnvConfig, n: int, calls: int, repeats: int, warm: int, which=PARTS
) -> dict:
    """The timings of the parts `which` on one map (shares of the step when it is timed)."""
    env, params = jaxnav.make_env(load_maps([name]), cfg)
    state = _rollout(env, params, n, warm)
    fns = part_functions(env, params, n, scans(env, params, state))
    runners = {p: part_runner(fns[p], state, n, calls, repeats) for p in which}
    _, timed, _ = time_round_robin(runners, "part")
    best = {p: min(timed[p]) for p in which}
    grid = env.knowledge
    m = params.bank
    return {
        "map": name,
        "map_m": [float(v) for v in m.size_m[0]],
        "map_cells": list(m.grid_shape),
        "knowledge_grid": list(grid.shape),
        "knowledge_view": list(grid.view_shape),
        "parts": {
            p: {
                "robot_calls_per_s": n * calls / best[p],
                "us_per_robot": 1e6 * best[p] / (n * calls),
                "share_of_step": best[p] / best["step"] if "step" in best else None,
            }
            for p in which
        },
    }


def run(args: argparse.Namespace) -> dict:
    """The JSON document: per map, the parts' rates and shares of the full step."""
    names = bundled_map_names() if args.maps == ["all"] else args.maps
    cfg = EnvConfig()
    out = []
    for name in names:
        log(f"parts: {name}, N={args.robots}")
        out.append(
            profile_map(
                name, cfg, args.robots, args.calls, args.repeats, args.warm_steps, args.parts
            )
        )
    return {
        "bench": "parts",
        "date": now_utc(),
        **provenance(),
        "backend": jax.default_backend(),
        "num_robots": args.robots,
        "calls": args.calls,
        "warm_steps": args.warm_steps,
        "maps": out,
    }


def build_parser() -> argparse.ArgumentParser:
    """Flags of `python -m jaxnav.bench parts`."""
    p = parser("parts", __doc__)
    p.add_argument(
        "--maps", nargs="+", default=["train_small", "train_large", "test_1", "test_3"],
        help="bundled map names, map YAML paths or procedural specs; 'all' = every bundled map",
    )  # fmt: skip
    p.add_argument(
        "--parts", nargs="+", choices=PARTS, default=list(PARTS),
        help="the parts to time (default: all; shares need `step`)",
    )  # fmt: skip
    p.add_argument("--robots", type=int, default=1024, help="robots N (default: %(default)s)")
    p.add_argument("--calls", type=int, default=8, help="calls per timed scan (default: 8)")
    p.add_argument("--repeats", type=int, default=3, help="timed scans, best kept (default: 3)")
    p.add_argument(
        "--warm-steps", type=int, default=200,
        help="random-action steps before timing, so the state looks like training (default: 200)",
    )  # fmt: skip
    return p


def main(argv: list[str]) -> int:
    """Entry point; prints the JSON document."""
    args = build_parser().parse_args(argv)
    if args.robots < 1 or args.calls < 1 or args.repeats < 1 or args.warm_steps < 0:
        build_parser().error("--robots, --calls and --repeats must be >= 1, --warm-steps >= 0")
    print_document(lambda: run(args), indent=1)
    return 0
