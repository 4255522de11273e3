"""Robot-steps/s of the full env step: jaxnav, the NumPy reference, JaxMARL's JaxNav.

The full environment step (kinematics, LiDAR, information gain G, reward, auto-reset) for N
robots, three implementations side by side in the same run:

* ``jaxnav``: ``env.batch_step`` in a jitted ``lax.scan`` of K steps (random actions drawn inside,
  carry donated), after a warm-up call; best of a few repeats.
* ``numpy``: the vectorised NumPy reference ``jaxnav.reference.RefVecEnv`` (same simulator
  semantics); a few single steps per size, under a total time budget.
* ``jaxmarl``: JaxMARL's JaxNav (``jaxmarl.make("jaxnav", num_agents=1)``), its auto-resetting
  ``step`` vmapped over N environments, timed exactly like jaxnav. It has a lighter sensor and a
  shorter control step; both are recorded under ``implementations``. ``jaxmarl_no_reset`` times
  its ``step_env`` alone, to show what its auto-reset costs.

Per size, every implementation is warmed up (compiled) first, then their timed calls alternate
round-robin, so all of them see the same machine load; the machine may be shared, so read the
ratios rather than the absolute rates. Also: the first-compile time of the vmapped step, env-state
bytes per robot, and whether 16 384 robots on a 60 x 60 m map fit in 8 GiB. The persistent
compilation cache is switched off so compile times are real. The JSON document is printed
indented.

    python -m jaxnav.bench env                       # sizes 1 64 1024 4096
    python -m jaxnav.bench env --quick --skip-peers  # CI smoke test, well under a minute
    python -m jaxnav.bench env --maps all --sizes 1024  # per map, against JaxMARL

Per-map mode (``--maps``): jaxnav's step on each map and JaxMARL's auto-reset step (its own
generated maps; the same runner for every map) are timed round-robin in one run per size, so the
ratios of every map share the machine's load. The NumPy reference and the memory check are left
out there.
"""

from __future__ import annotations

import argparse
import functools
import importlib.metadata
import math
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxnav
from jaxnav import mapgen
from jaxnav.bench.common import (
    DEFAULT_MAP,
    git_commit,
    loadavg,
    log,
    machine_info,
    now_utc,
    parser,
    print_document,
    source_digest,
    uniform_actions,
)
from jaxnav.bench.timing import Entry, Runner, strong_types, time_round_robin
from jaxnav.config import EnvConfig

DEFAULT_SIZES = (1, 64, 1024, 4096)
QUICK_SIZES = (1, 64)
QUICK_STEPS = 4
BIG_FLEET = 16_384  # robots for the memory check
BIG_MAP_M = 60.0  # side of the memory check's square map, metres
MEMORY_LIMIT = 8 * 2**30  # bytes: state + map bank must fit in this
NUMPY_TARGET_S = 8.0  # seconds of timed NumPy steps aimed for per size
IMPLEMENTATIONS = ("jaxnav", "numpy", "jaxmarl", "jaxmarl_no_reset")

Maker = Callable[[int, int], "Runner | str"]  # (n, steps) -> a runner, or why there is none


# ------------------------------------------------------------------------------------------ timing
def null_entry(reason: str) -> Entry:
    """A size that was not measured, and why."""
    return {"robot_steps_per_s": None, "reason": reason}


def measure(runners: dict[str, Runner]) -> dict[str, Entry]:
    """`time_round_robin`, then robot-steps/s from each runner's best call."""
    warm, timed, failed = time_round_robin(runners, "N")
    entries = {}
    for name, r in runners.items():
        if name in failed:
            entries[name] = null_entry(f"failed: {failed[name]}")
            continue
        best = min(timed[name])
        entries[name] = {
            "robot_steps_per_s": r.n * r.steps / best,
            "num_robots": r.n,
            "steps_per_call": r.steps,
            "best_s": best,
            "times_s": timed[name],
            "warmup_s": warm[name],
            **r.extra,
            **r.report(r.carry),
        }
    return entries


def tree_nbytes(tree) -> int:
    """Bytes of all array leaves (arrays or `jax.ShapeDtypeStruct`s)."""
    return int(sum(math.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree)))


def scan_runner(step_fn, state, aux, n: int, steps: int, repeats: int, **kw) -> Runner:
    """A runner for a jitted, carry-donating `lax.scan` of `steps` calls ``state, check =
    step_fn(key, state, aux)``; the checks are summed into the carry so XLA cannot drop outputs."""

    def rollout(carry, aux):
        def body(c, _):
            key, st, acc = c
            key, k = jax.random.split(key)
            st, check = step_fn(k, st, aux)
            return (key, st, acc + check.astype(jnp.float32)), None

        return jax.lax.scan(body, carry, None, length=steps)[0]

    run = jax.jit(rollout, donate_argnums=0)
    carry = strong_types((jax.random.PRNGKey(1), state, jnp.zeros((), jnp.float32)))
    return Runner(
        n=n,
        steps=steps,
        call=lambda c: run(c, aux),
        carry=carry,
        repeats=repeats,
        report=lambda c: {
            "compiles": run._cache_size(),  # 1 = the timed calls reused the warm-up's program
            "checksum_finite": math.isfinite(float(c[2])),
        },
        **kw,
    )


def auto_steps(n: int) -> int:
    """Default K for N robots: about 8k robot-steps per timed call, 4 to 64 steps."""
    return int(min(64, max(4, 8192 // n)))


# ------------------------------------------------------------------------------------------ jaxnav
def jaxnav_step_fn(env, n: int):
    """`step_fn(key, state, params)` for `scan_runner`: uniform random actions, one step."""

    def step_fn(key, state, params):
        k_act, k_step = jax.random.split(key)
        actions = uniform_actions(k_act, n, env.cfg)
        obs, state, reward, _, _, info = env.batch_step(k_step, state, actions, params)
        return state, reward.sum() + obs.sum() + info["final_obs"].sum()

    return step_fn


def jaxnav_runner(env, params, reset, n: int, steps: int, repeats: int) -> Runner:
    """The timed scan of `steps` random-action `batch_step`s of `n` robots reset by `reset` (the
    jitted `batch_reset`)."""
    _, state = reset(jax.random.PRNGKey(0), params, n)
    return scan_runner(jaxnav_step_fn(env, n), state, params, n, steps, repeats)


def jaxnav_compile_seconds(env, params, reset, n: int) -> float:
    """Seconds of the first call (trace + compile + run) of a freshly jitted `batch_step`; the
    robots come from `reset` (the jitted `batch_reset`), which is not timed."""
    _, state = reset(jax.random.PRNGKey(0), params, n)
    state = jax.block_until_ready(state)
    actions = jnp.zeros((n, 2), jnp.float32)
    fresh = jax.jit(lambda k, s, a, p: env.batch_step(k, s, a, p))
    t0 = time.perf_counter()
    jax.block_until_ready(fresh(jax.random.PRNGKey(1), state, actions, params))
    return time.perf_counter() - t0


def jaxnav_big_fleet_memory(cfg: EnvConfig, analyse_step: bool) -> dict:
    """State + map-bank bytes for 16 384 robots on a 60 x 60 m map, by shape only (no allocation);
    with `analyse_step`, also XLA's temporary-buffer estimate for one `batch_step` (a compile)."""
    room = mapgen.room_with_boxes(BIG_MAP_M, BIG_MAP_M, n_boxes=40, seed=0)
    env, params = jaxnav.make_env([room], cfg)
    key = jax.random.PRNGKey(0)
    obs, state = jax.eval_shape(lambda k, p: env.batch_reset(k, p, BIG_FLEET), key, params)
    state_b, bank_b = tree_nbytes(state), tree_nbytes(params)
    out = {
        "num_robots": BIG_FLEET,
        "map_m": [BIG_MAP_M, BIG_MAP_M],
        "map_cells": list(room.occupied.shape),
        "state_bytes": state_b,
        "state_bytes_per_robot": state_b / BIG_FLEET,
        "map_bank_bytes": bank_b,
        "obs_bytes": tree_nbytes(obs),
        "total_bytes": state_b + bank_b,
        "limit_bytes": MEMORY_LIMIT,
        "fits": state_b + bank_b <= MEMORY_LIMIT,
    }
    if analyse_step:
        actions = jax.ShapeDtypeStruct((BIG_FLEET, 2), jnp.float32)
        compiled = jax.jit(env.batch_step).lower(key, state, actions, params).compile()
        mem = compiled.memory_analysis()
        temp = getattr(mem, "temp_size_in_bytes", None) if mem is not None else None
        outputs = getattr(mem, "output_size_in_bytes", None) if mem is not None else None
        out["step_temp_bytes"] = temp
        out["step_output_bytes"] = outputs
        if temp is not None and outputs is not None:
            peak = state_b + bank_b + temp + outputs
            out["fits_with_step_buffers"] = peak <= MEMORY_LIMIT
        out["step_buffers_note"] = (
            f"XLA memory analysis of one batch_step on {jax.default_backend()}; "
            "other backends allocate differently"
        )
    return out


def bench_jaxnav(map_path: Path, sizes, repeats: int, analyse_step: bool) -> tuple[Maker, dict]:
    """jaxnav's runner maker, plus its compile time, state bytes per robot, the 16 384-robot
    memory check and its settings."""
    cfg = EnvConfig()
    env, params = jaxnav.make_env([str(map_path)], cfg)
    reset = jax.jit(env.batch_reset, static_argnums=2)
    n_compile = 1024 if 1024 in sizes else max(sizes)
    log(f"jaxnav: first compile of batch_step at N={n_compile}")
    compile_s = jaxnav_compile_seconds(env, params, reset, n_compile)
    log("jaxnav: memory check for 16384 robots on a 60 m map")
    fits = jaxnav_big_fleet_memory(cfg, analyse_step)
    _, state = jax.eval_shape(lambda k, p: reset(k, p, max(sizes)), jax.random.PRNGKey(0), params)

    def make(n: int, steps: int) -> Runner:
        return jaxnav_runner(env, params, reset, n, steps, repeats)

    return make, {
        "compile_s": compile_s,
        "compile_num_robots": n_compile,
        "state_bytes_per_robot": tree_nbytes(state) / max(sizes),
        "fits": fits,
        "meta": {
            "version": importlib.metadata.version("jaxnav"),
            "source_sha256": source_digest(),
            "sensor": {
                "beams": cfg.num_beams,
                "fov_deg": cfg.fov_deg,
                "max_range_m": cfg.max_range,
                "method": "exact grid traversal of the occupancy map (closed cells)",
                "observation_groups": cfg.num_groups,
            },
            "control_dt_s": cfg.control_dt,
            "substeps_per_step": cfg.num_substeps,
            "knowledge_cell_m": cfg.knowledge_cell,
            "actions": {"v": [0.0, cfg.v_max], "omega": [-cfg.w_max, cfg.w_max]},
        },
    }


# ------------------------------------------------------------------------------------------- numpy
def bench_numpy(map_path: Path, repeats: int, budget_s: float) -> tuple[Maker, dict]:
    """`RefVecEnv`'s runner maker: single timed steps, as many as fit ~NUMPY_TARGET_S per size;
    sizes that would overrun `budget_s` (all NumPy seconds together) get a reason instead."""
    from jaxnav.reference import RefVecEnv

    cfg = EnvConfig()
    m = jaxnav.load_map(str(map_path))
    spent = [0.0]  # NumPy seconds so far: resets and steps
    per_robot = [None]  # seconds per robot for a reset (~ one step), from the last size

    def make(n: int, steps: int) -> Runner | str:
        left = budget_s - spent[0]
        guess = per_robot[0] * n * 2 if per_robot[0] is not None else 0.0  # reset + one step
        if left <= 0 or guess > left:
            return (
                f"skipped: about {guess:.0f} s needed for reset + one step, {max(left, 0):.0f} s "
                f"left of the --numpy-budget-s {budget_s:g} s"
            )
        env = RefVecEnv(m, cfg, num_envs=n, seed=0)
        t0 = time.perf_counter()
        env.reset()
        est = time.perf_counter() - t0  # a reset costs about one step (one scan per robot)
        spent[0] += est
        per_robot[0] = est / n
        left = budget_s - spent[0]
        reps = int(max(1, min(repeats, NUMPY_TARGET_S // max(est, 1e-9), left // max(est, 1e-9))))

        def step(rng):
            t = time.perf_counter()
            actions = np.stack(
                [rng.uniform(0.0, cfg.v_max, n), rng.uniform(-cfg.w_max, cfg.w_max, n)], axis=1
            )
            env.step(actions)
            spent[0] += time.perf_counter() - t
            return rng

        return Runner(
            n=n,
            steps=1,
            call=step,
            carry=np.random.default_rng(1),
            repeats=reps,
            warmup=1 if est < 1.0 else 0,  # the reset already ran the scan code
            extra={"reset_s": est},
        )

    return make, {"class": "jaxnav.reference.RefVecEnv", "seed": 0, "sensor": "same as jaxnav"}


# ----------------------------------------------------------------------------------------- jaxmarl
def jaxmarl_meta(jaxmarl, env) -> dict:
    """Version, sensor, control step and map settings of JaxMARL's JaxNav, read from the env."""
    g = lambda obj, name: getattr(obj, name, None)
    space = env.action_space(env.agents[0])
    m = env.map_obj
    factor = g(env, "lidar_angle_factor")
    return {
        "version": getattr(jaxmarl, "__version__", None),
        "make": 'jaxmarl.make("jaxnav", num_agents=1)',
        "sensor": {
            "beams": g(env, "lidar_num_beams"),
            "fov_deg": 360.0 * factor if factor is not None else None,
            "max_range_m": g(env, "lidar_max_range"),
            "range_resolution_m": g(env, "lidar_range_resolution"),
            "samples_per_beam": int(env.lidar_ranges.shape[0]),
            "method": "point samples along each beam every range_resolution_m",
        },
        "control_dt_s": g(env, "dt"),
        "map": {
            "type": type(m).__name__,
            "map_size_cells": list(g(m, "map_size") or []),
            "cell_size_m": g(m, "cell_size"),
            "fill": g(m, "fill"),
        },
        "actions": {
            "low": np.asarray(space.low).tolist(),
            "high": np.asarray(space.high).tolist(),
        },
        "auto_reset_note": (
            "MultiAgentEnv.step computes a full reset (new random map + start/goal sampling) "
            "every step and selects it where the episode ended"
        ),
    }


def jaxmarl_step_fn(env, n: int, auto_reset: bool):
    """`step_fn(key, state, aux)`: actions sampled from its action space, vmapped `step` (or
    `step_env`, without the auto-reset, when `auto_reset` is False)."""
    spaces = [env.action_space(a) for a in env.agents]
    vstep = jax.vmap(env.step if auto_reset else env.step_env)

    def step_fn(key, state, aux):
        k_act, k_step = jax.random.split(key)
        act_keys = jax.random.split(k_act, len(spaces))
        actions = {
            a: jax.vmap(sp.sample)(jax.random.split(k, n))
            for a, sp, k in zip(env.agents, spaces, act_keys, strict=True)
        }
        obs, state, rewards, _, _ = vstep(jax.random.split(k_step, n), state, actions)
        check = sum(rewards[a].sum() + obs[a].sum() for a in env.agents)
        return state, check

    return step_fn


def bench_jaxmarl(repeats: int) -> tuple[dict[str, Maker], dict]:
    """Runner makers for JaxMARL's JaxNav with (`jaxmarl`) and without (`jaxmarl_no_reset`) its
    auto-reset; if it cannot be imported here, makers that return the reason."""
    names = ("jaxmarl", "jaxmarl_no_reset")
    try:
        import jaxmarl

        env = jaxmarl.make("jaxnav", num_agents=1)
        meta = jaxmarl_meta(jaxmarl, env)
    except Exception as e:  # any failure becomes a recorded reason
        reason = f"jaxmarl unavailable: {type(e).__name__}: {e}"
        log(reason)
        return {name: (lambda n, steps: reason) for name in names}, {"reason": reason}
    reset = jax.jit(jax.vmap(env.reset))

    def maker(auto_reset: bool) -> Maker:
        def make(n: int, steps: int) -> Runner | str:
            try:
                _, state = reset(jax.random.split(jax.random.PRNGKey(0), n))
            except Exception as e:
                return f"jaxmarl reset failed: {type(e).__name__}: {e}"
            fn = jaxmarl_step_fn(env, n, auto_reset)
            return scan_runner(fn, state, None, n, steps, repeats, may_fail=True)

        return make

    return {"jaxmarl": maker(True), "jaxmarl_no_reset": maker(False)}, meta


def time_sizes(makers: dict[str, Maker], sizes, steps) -> dict[str, dict[str, Entry]]:
    """{name: {str(N): Entry}}: per size, every maker's runner timed round-robin with the others
    (`steps` per call, or `auto_steps`); a maker's reason where it has no runner."""
    results: dict[str, dict[str, Entry]] = {name: {} for name in makers}
    for n in sizes:
        k = steps or auto_steps(n)
        runners = {}
        for name, make in makers.items():
            made = make(n, k)
            if isinstance(made, Runner):
                runners[name] = made
            else:
                log(f"{name}: N={n} {made}")
                results[name][str(n)] = null_entry(made)
        for name, entry in measure(runners).items():
            results[name][str(n)] = entry
        del runners
    return results


def rate_of(results: dict, impl: str, n: int) -> float | None:
    """robot_steps_per_s of `impl` at N = `n` in `time_sizes`' results, or None."""
    return (results.get(impl, {}).get(str(n)) or {}).get("robot_steps_per_s")


def ratios(results: dict, sizes) -> dict:
    """jaxnav's rate over each peer's, per size (None where either is missing)."""

    def rate(impl, n):
        return rate_of(results, impl, n)

    out = {}
    for peer in IMPLEMENTATIONS[1:]:
        if peer in results:
            out[f"jaxnav_over_{peer}"] = {
                str(n): (rate("jaxnav", n) / rate(peer, n) if rate(peer, n) else None)
                for n in sizes
            }
    return out


def map_summary(m) -> dict:
    """Cells, resolution and size of a `Map` for the document."""
    return {
        "cells": list(m.occupied.shape),
        "resolution_m": m.resolution,
        "size_m": [m.occupied.shape[1] * m.resolution, m.occupied.shape[0] * m.resolution],
    }


def run_per_map(args: argparse.Namespace) -> dict:
    """The per-map document (`--maps`): jaxnav on each map and JaxMARL, round-robin per size."""
    from jaxnav.mapgen import load_maps
    from jaxnav.maps import bundled_map_names

    sizes = list(args.sizes or (QUICK_SIZES if args.quick else DEFAULT_SIZES))
    steps = args.steps or (QUICK_STEPS if args.quick else None)
    repeats = args.repeats or (2 if args.quick else 3)
    specs = bundled_map_names() if args.maps == ["all"] else args.maps
    maps = load_maps(specs)
    machine = machine_info()
    cfg = EnvConfig()
    envs = {m.name: jaxnav.make_env([m], cfg) for m in maps}
    makers: dict[str, Maker] = {}
    for name, (env, params) in envs.items():
        reset = jax.jit(env.batch_reset, static_argnums=2)
        makers[name] = functools.partial(
            lambda n, k, env, params, reset: jaxnav_runner(env, params, reset, n, k, repeats),
            env=env, params=params, reset=reset,
        )  # fmt: skip
    implementations = {"jaxnav": {"beams": cfg.num_beams, "max_range_m": cfg.max_range}}
    if not args.skip_peers:
        jm_makers, implementations["jaxmarl"] = bench_jaxmarl(repeats)
        makers["jaxmarl"] = jm_makers["jaxmarl"]
    t0 = time.perf_counter()
    results = time_sizes(makers, sizes, steps)

    def rate(name, n):
        return rate_of(results, name, n)

    per_map = {
        m.name: {
            **map_summary(m),
            "robot_steps_per_s": {str(n): rate(m.name, n) for n in sizes},
            "jaxnav_over_jaxmarl": {
                str(n): rate(m.name, n) / rate("jaxmarl", n)
                if rate(m.name, n) and rate("jaxmarl", n)
                else None
                for n in sizes
            },
        }
        for m in maps
    }
    doc = {
        "bench": "env",
        "mode": "per-map",
        "date": now_utc(),
        "machine": machine,
        "commit": git_commit(),
        "argv": args.argv,
        "sizes": sizes,
        "steps_per_call": {str(n): steps or auto_steps(n) for n in sizes},
        "repeats": repeats,
        "maps": per_map,
        "jaxmarl": results.get("jaxmarl"),
        "implementations": implementations,
        "total_s": time.perf_counter() - t0,
    }
    doc["machine"]["loadavg_end"] = loadavg()
    return doc


def run(args: argparse.Namespace) -> dict:
    """The `env` benchmark document."""
    jax.config.update("jax_enable_compilation_cache", False)
    if args.maps:
        return run_per_map(args)
    sizes = list(args.sizes or (QUICK_SIZES if args.quick else DEFAULT_SIZES))
    steps = args.steps or (QUICK_STEPS if args.quick else None)
    repeats = args.repeats or (2 if args.quick else 3)
    map_path = Path(args.map)
    m = jaxnav.load_map(str(map_path))
    doc = {
        "bench": "env",
        "date": now_utc(),
        "machine": machine_info(),
        "commit": git_commit(),
        "argv": args.argv,
        "map": {"path": str(map_path), **map_summary(m)},
        "sizes": sizes,
        "steps_per_call": {str(n): steps or auto_steps(n) for n in sizes},
        "repeats": repeats,
        "metric": "robot_steps_per_s = N * steps_per_call / best_s; per size, the implementations"
        " are warmed up, then their timed calls alternate (round-robin) under the same load",
    }
    t0 = time.perf_counter()
    make_jaxnav, jn = bench_jaxnav(map_path, sizes, repeats, analyse_step=not args.quick)
    makers: dict[str, Maker] = {"jaxnav": make_jaxnav}
    implementations = {"jaxnav": jn["meta"]}
    if not args.skip_peers:
        makers["numpy"], implementations["numpy"] = bench_numpy(
            map_path, repeats, args.numpy_budget_s
        )
        jm_makers, implementations["jaxmarl"] = bench_jaxmarl(repeats)
        makers.update(jm_makers)
    results = time_sizes(makers, sizes, steps)
    doc.update(
        results=results,
        ratios=ratios(results, sizes),
        compile_s=jn["compile_s"],
        compile_num_robots=jn["compile_num_robots"],
        state_bytes_per_robot=jn["state_bytes_per_robot"],
        fits_16384_on_60m_in_8GiB=jn["fits"],
        implementations=implementations,
        total_s=time.perf_counter() - t0,
    )
    doc["machine"]["loadavg_end"] = loadavg()
    return doc


def build_parser() -> argparse.ArgumentParser:
    """The `env` benchmark's flags."""
    p = parser("env", __doc__)
    p.add_argument(
        "--sizes", type=int, nargs="+", metavar="N",
        help=f"robot counts N (default {' '.join(map(str, DEFAULT_SIZES))}; "
        f"--quick: {' '.join(map(str, QUICK_SIZES))})",
    )  # fmt: skip
    p.add_argument("--map", default=str(DEFAULT_MAP), help="map YAML (default: %(default)s)")
    p.add_argument(
        "--maps", nargs="+", metavar="MAP",
        help="per-map mode: bundled map names, map YAML paths or procedural specs ('all' = every "
        "bundled map), each timed beside JaxMARL in one run (replaces --map; no NumPy reference)",
    )  # fmt: skip
    p.add_argument(
        "--steps", type=int, metavar="K",
        help="steps per timed jitted scan (default: about 8192/N, clamped to 4..64; "
        f"--quick: {QUICK_STEPS})",
    )  # fmt: skip
    p.add_argument(
        "--repeats", type=int, help="timed calls per size, best reported (default 3; --quick: 2)"
    )
    p.add_argument(
        "--quick", action="store_true",
        help="smoke test: sizes 1 and 64, few steps, no XLA memory analysis (well under a minute)",
    )  # fmt: skip
    p.add_argument(
        "--skip-peers", action="store_true", help="time jaxnav only (omit numpy and jaxmarl)"
    )
    p.add_argument(
        "--numpy-budget-s", type=float, default=120.0,
        help="cap on seconds spent on the NumPy reference; sizes past it report null "
        "(default: %(default)s)",
    )  # fmt: skip
    return p


def main(argv: list[str]) -> int:
    """Run the `env` benchmark with these flags; print its document, indented, on stdout."""
    args = build_parser().parse_args(argv)
    args.argv = ["env", *argv]
    print_document(lambda: run(args), indent=2)
    return 0
