"""Benchmarks, run as ``python -m jaxnav.bench <name> [flags]``; each prints ONE JSON document on
stdout (progress and library chatter go to stderr).

``env``: robot-steps per second of the full environment step (kinematics, LiDAR, information gain
G, reward, auto-reset) for N robots, three implementations side by side in the same run:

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
compilation cache is switched off so compile times are real.

    python -m jaxnav.bench env                       # sizes 1 64 1024 4096
    python -m jaxnav.bench env --quick --skip-peers  # CI smoke test, well under a minute

``learner``: gradient updates/s of one full SAC `update` (critic step, Polyak targets, actor
step, temperature step; `jaxnav.agents.sac`) with the paper networks (3 x 512 ReLU, obs 61,
action 2) at batch 256 and 1024, on pre-sampled batches in one jitted `lax.scan` of K updates
per timed call (state donated; median of the timed calls after a warm-up). Beside it, in the
same run and round-robin:

* ``matmul``: the float32 `jnp.dot` [B, 512] x [512, 512] (the update's dominant shape), chained
  in a jitted loop with as many FLOPs per call as an update call; the update's analytic matmul
  FLOPs (`sac_update_flops`) over its time, divided by this rate, is ``fraction_of_peak_<B>``.
* ``torch`` / ``torch_1thread``: the same SAC update in plain PyTorch (`torch_sac`: same
  networks, losses, Adam, batches and noise, checked against jaxnav's first update in
  ``torch_equivalence``), eager, all cores / one thread; ``speedup_vs_torch_<B>`` is against the
  faster of the two. ``torch_compile`` (``--torch-compile``): the same under `torch.compile`.
  ``torch_matmul``: `torch.mm` at the same shape (torch's own peak, in ``diagnostics``). torch
  is optional (null entries with a reason when it is missing).
* ``jaxnav_sequential`` (CPU, not with --quick): the same update compiled with XLA's
  memory-optimised instead of its concurrency-optimised schedule (`SEQUENTIAL_OPTIONS`), in
  ``variants``; `jaxnav.training` compiles with the defaults, as the ``jaxnav`` row does.

The last stdout line is the whole JSON document (on one line).

    python -m jaxnav.bench learner                       # batches 256 1024, paper networks
    python -m jaxnav.bench learner --quick --skip-peers  # smoke test

``scaling``: training robot-steps/s and updates/s against the number of devices (forced host
devices on CPU) and robots; see ``jaxnav.bench_scaling``.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import hashlib
import importlib.metadata
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import jaxnav
from jaxnav import mapgen
from jaxnav.config import EnvConfig

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_MAP = REPO_ROOT / "maps" / "train_small.yaml"
DEFAULT_SIZES = (1, 64, 1024, 4096)
QUICK_SIZES = (1, 64)
QUICK_STEPS = 4
BIG_FLEET = 16_384  # robots for the memory check
BIG_MAP_M = 60.0  # side of the memory check's square map, metres
MEMORY_LIMIT = 8 * 2**30  # bytes: state + map bank must fit in this
NUMPY_TARGET_S = 8.0  # seconds of timed NumPy steps aimed for per size
IMPLEMENTATIONS = ("jaxnav", "numpy", "jaxmarl", "jaxmarl_no_reset")

Entry = dict[str, Any]


# ------------------------------------------------------------------------------------------ timing
_T0 = time.perf_counter()


def log(msg: str) -> None:
    """Progress line on stderr, with seconds since import."""
    print(f"[bench {time.perf_counter() - _T0:6.1f}s] {msg}", file=sys.stderr, flush=True)


def time_call(call: Callable[[Any], Any], carry: Any) -> tuple[Any, float]:
    """One ``carry = call(carry)``, blocked on with ``jax.block_until_ready``: (carry, seconds)."""
    t0 = time.perf_counter()
    carry = jax.block_until_ready(call(carry))
    return carry, time.perf_counter() - t0


@dataclass
class Runner:
    """One implementation at one size, ready to time: ``carry = call(carry)`` advances `steps`
    steps of `n` robots."""

    n: int
    steps: int
    call: Callable[[Any], Any]
    carry: Any
    repeats: int
    warmup: int = 1
    report: Callable[[Any], dict] = lambda carry: {}  # extra fields, from the final carry
    extra: dict = field(default_factory=dict)  # fields known before timing
    may_fail: bool = False  # a peer: an exception becomes a null entry with its reason


def null_entry(reason: str) -> Entry:
    """A size that was not measured, and why."""
    return {"robot_steps_per_s": None, "reason": reason}


def time_round_robin(
    runners: dict[str, Runner], size_label: str = "N"
) -> tuple[dict[str, list[float]], dict[str, list[float]], dict[str, str]]:
    """Warm every runner up, then time their calls round-robin, so that all implementations see
    the same machine load. Returns (warm-up times, timed calls, failures) per runner name; a
    runner with `may_fail` that raises is recorded in failures and not called again."""
    warm: dict[str, list[float]] = {name: [] for name in runners}
    timed: dict[str, list[float]] = {name: [] for name in runners}
    failed: dict[str, str] = {}

    def once(name: str, r: Runner, into: list[float]) -> None:
        if name in failed:
            return
        try:
            r.carry, dt = time_call(r.call, r.carry)
        except Exception as e:  # a peer that cannot run here; jaxnav errors propagate
            if not r.may_fail:
                raise
            failed[name] = f"{type(e).__name__}: {e}"
            log(f"{name}: {size_label}={r.n} failed: {failed[name]}")
        else:
            into.append(dt)

    for name, r in runners.items():
        log(f"{name}: {size_label}={r.n}, {r.steps} per call, warm-up x{r.warmup}")
        for _ in range(r.warmup):
            once(name, r, warm[name])
    for i in range(max((r.repeats for r in runners.values()), default=0)):
        for name, r in runners.items():
            if i < r.repeats:
                once(name, r, timed[name])
    return warm, timed, failed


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


def strong_types(tree):
    """The tree with weak types removed, so a jitted loop's output has its input's types."""
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.asarray(x).dtype), tree)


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


Maker = Callable[[int, int], "Runner | str"]  # (n, steps) -> a runner, or why there is none


# ------------------------------------------------------------------------------------------ jaxnav
def jaxnav_step_fn(env, n: int):
    """`step_fn(key, state, params)` for `scan_runner`: uniform random actions, one step."""
    cfg = env.cfg
    low = jnp.array([0.0, -cfg.w_max], jnp.float32)
    high = jnp.array([cfg.v_max, cfg.w_max], jnp.float32)

    def step_fn(key, state, params):
        k_act, k_step = jax.random.split(key)
        actions = jax.random.uniform(k_act, (n, 2), jnp.float32, low, high)
        obs, state, reward, _, _, info = env.batch_step(k_step, state, actions, params)
        return state, reward.sum() + obs.sum() + info["final_obs"].sum()

    return step_fn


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
        _, state = reset(jax.random.PRNGKey(0), params, n)
        return scan_runner(jaxnav_step_fn(env, n), state, params, n, steps, repeats)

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


# ------------------------------------------------------------------------------------------ report
def machine_info() -> dict:
    """Platform, CPUs, load and JAX versions/devices."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "cpus_usable": usable,
        "loadavg_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "jax": jax.__version__,
        "jaxlib": importlib.metadata.version("jaxlib"),
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
    }


def git_commit() -> str | None:
    """HEAD of the repository the package lives in, or None."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return out.stdout.strip() or None


def source_digest() -> str:
    """SHA-256 over the package's .py files (path and bytes): the code measured, edits included."""
    h = hashlib.sha256()
    pkg = Path(__file__).resolve().parent
    for f in sorted(pkg.rglob("*.py")):
        h.update(str(f.relative_to(pkg)).encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def ratios(results: dict, sizes) -> dict:
    """jaxnav's rate over each peer's, per size (None where either is missing)."""

    def rate(impl, n):
        entry = results.get(impl, {}).get(str(n)) or {}
        return entry.get("robot_steps_per_s")

    out = {}
    for peer in IMPLEMENTATIONS[1:]:
        if peer in results:
            out[f"jaxnav_over_{peer}"] = {
                str(n): (rate("jaxnav", n) / rate(peer, n) if rate(peer, n) else None)
                for n in sizes
            }
    return out


def run_env(args: argparse.Namespace) -> dict:
    """The `env` benchmark document."""
    jax.config.update("jax_enable_compilation_cache", False)
    sizes = list(args.sizes or (QUICK_SIZES if args.quick else DEFAULT_SIZES))
    steps = args.steps or (QUICK_STEPS if args.quick else None)
    repeats = args.repeats or (2 if args.quick else 3)
    map_path = Path(args.map)
    m = jaxnav.load_map(str(map_path))
    doc = {
        "bench": "env",
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "commit": git_commit(),
        "argv": sys.argv[1:],
        "map": {
            "path": str(map_path),
            "cells": list(m.occupied.shape),
            "resolution_m": m.resolution,
            "size_m": [m.occupied.shape[1] * m.resolution, m.occupied.shape[0] * m.resolution],
        },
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
    doc["machine"]["loadavg_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    return doc


# ----------------------------------------------------------------------------------------- learner
PAPER_OBS_DIM = EnvConfig().obs_dim  # 61: goal distance, bearing, v, omega + 57 LiDAR groups
ACTION_DIM = 2
LEARNER_BATCHES = (256, 1024)
LEARNER_WORK = 2048  # default updates per timed call: LEARNER_WORK // batch, clamped to 2..16
LEARNER_REPEATS = 9
LEARNER_TARGETS = {"fraction_of_peak_1024": 0.8, "speedup_vs_torch_256": 1.3}
TORCH_PEERS = ("torch", "torch_1thread", "torch_compile")
LEARNER_IMPLEMENTATIONS = ("jaxnav", "jaxnav_sequential", "matmul", *TORCH_PEERS, "torch_matmul")
SEQUENTIAL_OPTIONS = {"xla_cpu_enable_concurrency_optimized_scheduler": False}
"""XLA:CPU compile options of the `jaxnav_sequential` variant: XLA's memory-optimised schedule
instead of the concurrency-optimised default, so the update's ops run one after another, each
with all threads (by default independent ops run side by side on the thread pool)."""


def dense_dims(d_in: int, hidden, d_out: int) -> list[tuple[int, int]]:
    """(in, out) of each dense layer of an MLP `d_in -> hidden... -> d_out`."""
    dims = [d_in, *hidden, d_out]
    return list(zip(dims[:-1], dims[1:], strict=True))


def sac_update_flops(batch: int, obs_dim: int, hidden, action_dim: int = ACTION_DIM) -> dict:
    """Matmul FLOPs of one `jaxnav.agents.sac` `update` at batch B, counted analytically.

    A dense layer [B, k] x [k, n] costs 2 B k n FLOPs per pass; its backward has two passes of
    the same cost, the weight gradient (x^T g) and the input gradient (g W^T), each done only
    where something needs it. Biases, activations, the squashing, losses and Adam are not
    counted (they are O(B n) or O(params), not matmuls). Networks: actor `obs_dim -> hidden ->
    (mean, log_std)` (two `hidden[-1] x action_dim` heads, counted as one 2 * action_dim wide
    layer), each critic `obs_dim + action_dim -> hidden -> 1`, two critics.

    Notation: A_f / C_f = forward of the actor / ONE critic; X_w = all weight gradients;
    X_i = all input gradients; X_i' = input gradients without the first layer's (the gradient
    with respect to the network's input, which nothing needs when the input is data).
    The passes one SAC update runs:

    1. next action: actor forward on next_obs (no gradient) ........................ A_f
    2. target: both target critics forward on (next_obs, next_u) (no gradient) ...... 2 C_f
    3. critic step: both critics forward on (obs, u_batch), backward to their
       parameters ................................................... 2 C_f + 2 C_w + 2 C_i'
    4. actor step: actor forward on obs; both (updated) critics forward on (obs, u);
       backward through the critics to u only (their input gradients, all layers: the first
       one's is the gradient with respect to [obs, u], computed for all obs_dim + action_dim
       columns), then through the actor to its parameters .......... A_f + A_w + A_i' + 2 C_f
                                                                        + 2 C_i
    5. temperature step: no matmul.

    Total = 2 A_f + A_w + A_i' + 6 C_f + 2 C_w + 2 C_i' + 2 C_i. With B = 256 and the paper's
    3 x 512 networks that is 4.515 GFLOP (17.64 MFLOP per sample), 95 % of it in 32 products of
    the [B, 512] x [512, 512] size. (Summed over the dot instructions of XLA's compiled update the
    count agrees to within 0.1 %.)
    """
    actor = dense_dims(obs_dim, hidden, 2 * action_dim)
    critic = dense_dims(obs_dim + action_dim, hidden, 1)
    cost = lambda layers: sum(2 * batch * k * n for k, n in layers)
    a_f = a_w = cost(actor)
    a_i1 = cost(actor[1:])
    c_f = c_w = c_i = cost(critic)
    c_i1 = cost(critic[1:])
    passes = {
        "next_actor_forward": a_f,
        "target_critics_forward": 2 * c_f,
        "critic_step": 2 * c_f + 2 * c_w + 2 * c_i1,
        "actor_step": a_f + a_w + a_i1 + 2 * c_f + 2 * c_i,
    }
    return {"total": sum(passes.values()), "passes": passes}


def learner_data(batch: int, k: int, obs_dim: int, cfg) -> tuple[Any, jax.Array]:
    """`k` pre-sampled replay batches (a `Transition` with leaves [k, batch, ...], physical
    actions within the bounds, 10 % terminal) and `k` update keys: the same data for every
    implementation."""
    from jaxnav.agents import Transition

    rng = np.random.default_rng(batch)
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    data = Transition(
        obs=f32(rng.uniform(-1.0, 1.0, (k, batch, obs_dim))),
        action=f32(
            np.stack(
                [
                    rng.uniform(0.0, cfg.v_max, (k, batch)),
                    rng.uniform(-cfg.w_max, cfg.w_max, (k, batch)),
                ],
                axis=-1,
            )
        ),
        reward=f32(rng.normal(size=(k, batch))),
        next_obs=f32(rng.uniform(-1.0, 1.0, (k, batch, obs_dim))),
        terminated=f32(rng.uniform(size=(k, batch)) < 0.1),
    )
    return data, jax.random.split(jax.random.PRNGKey(batch), k)


def jaxnav_learner_runner(
    agent, data, keys, obs_dim: int, repeats: int, flops: int, compiler_options=None
) -> Runner:
    """`agent.update` over the `k` pre-sampled batches in one jitted, state-donating `lax.scan`;
    the critic and actor losses are summed into the carry so nothing is dropped. XLA
    `compiler_options` (None: the defaults, as `jaxnav.training` compiles) go to `jax.jit`."""
    k, batch = keys.shape[0], data.obs.shape[1]

    def updates(carry, data, keys):
        def body(c, xs):
            state, acc = c
            state, m = agent.update(state, *xs)
            return (state, acc + m["critic_loss"] + m["actor_loss"]), None

        return jax.lax.scan(body, carry, (data, keys))[0]

    run = jax.jit(updates, donate_argnums=0, compiler_options=compiler_options)
    state = jax.tree.map(jnp.copy, agent.init(jax.random.PRNGKey(0), obs_dim))  # own buffers
    carry = strong_types((state, jnp.zeros((), jnp.float32)))
    return Runner(
        n=batch,
        steps=k,
        call=lambda c: run(c, data, keys),
        carry=carry,
        repeats=repeats,
        report=lambda c: {
            "compiles": run._cache_size(),
            "checksum_finite": math.isfinite(float(c[1])),
            "updates_done": int(c[0].step),
        },
        extra={"flops_per_update": flops, "compiler_options": compiler_options},
    )


def matmul_runner(batch: int, width: int, dots: int, repeats: int) -> Runner:
    """`dots` chained float32 `jnp.dot`s [batch, width] x [width, width] in one jitted
    `fori_loop` (x <- x W, W orthogonal so x keeps its scale; each dot needs the previous one,
    so XLA can neither hoist nor drop any)."""
    rng = np.random.default_rng(0)
    w = jnp.asarray(np.linalg.qr(rng.normal(size=(width, width)))[0], jnp.float32)
    x = jnp.asarray(rng.normal(size=(batch, width)), jnp.float32)
    dot = lambda i, x: jnp.dot(x, w)  # default precision, as in the update (f32 on CPU)
    run = jax.jit(lambda x: jax.lax.fori_loop(0, dots, dot, x), donate_argnums=0)
    flops = 2 * batch * width * width
    return Runner(
        n=batch,
        steps=dots,
        call=run,
        carry=x,
        repeats=repeats,
        report=lambda c: {
            "compiles": run._cache_size(),
            "checksum_finite": bool(jnp.isfinite(c).all()),
        },
        extra={
            "shape": [[batch, width], [width, width]],
            "flops_per_dot": flops,
            "dots_per_call": dots,
        },
    )


# ------------------------------------------------------------------------------------ torch peer
def torch_sac(cfg, obs_dim: int, threads: int):
    """A plain PyTorch SAC learner with jaxnav's networks, losses and Adam settings: returns
    (modules dict, `update(batch, eps) -> losses tensor [3]`).

    Same as `jaxnav.agents.sac`: actor `obs_dim -> hidden (ReLU) -> mean, log_std` heads with
    log_std squashed into [log_std_min, log_std_max] by tanh; two independent critics
    `[obs, u] -> hidden (ReLU) -> 1` and their Polyak targets; the normalised-box squashing
    (u0 = tanh(z0 / 2), u1 = tanh(z1)) with its exact log-det; critic step, Polyak step, actor
    step against the updated critics, temperature step from the pre-update log-probabilities;
    Adam (betas 0.9/0.999, eps 1e-8) for all three. The Gaussian noise `eps` [2, B, 2] (next
    action, policy action) is passed in, so the update is a deterministic function of its
    inputs. Made fair: `torch.set_num_threads(threads)`; the target under `torch.no_grad`; the
    critics' parameters frozen during the actor step (so no critic weight gradients are
    computed there); fused (else foreach) Adam; Polyak by `torch._foreach_lerp_`; the
    temperature's one-number gradient written directly (it is -mean(logp + target_entropy)).
    """
    import copy

    import torch
    from torch import nn

    torch.set_num_threads(threads)
    log2 = math.log(2.0)
    half_log_2pi = 0.5 * math.log(2.0 * math.pi)

    def mlp(d_in: int) -> nn.Sequential:
        layers: list[nn.Module] = []
        for width in cfg.hidden:
            layers += [nn.Linear(d_in, width), nn.ReLU()]
            d_in = width
        return nn.Sequential(*layers)

    class Actor(nn.Module):
        def __init__(self):
            super().__init__()
            self.torso = mlp(obs_dim)
            self.mean = nn.Linear(cfg.hidden[-1], ACTION_DIM)
            self.log_std = nn.Linear(cfg.hidden[-1], ACTION_DIM)

        def forward(self, obs):
            x = self.torso(obs)
            span = cfg.log_std_max - cfg.log_std_min
            log_std = cfg.log_std_min + 0.5 * span * (torch.tanh(self.log_std(x)) + 1.0)
            return self.mean(x), log_std

    class Critic(nn.Module):
        def __init__(self):
            super().__init__()
            self.torso = mlp(obs_dim + ACTION_DIM)
            self.out = nn.Linear(cfg.hidden[-1], 1)

        def forward(self, obs, u):
            return self.out(self.torso(torch.cat([obs, u], dim=-1)))[..., 0]

    def sample(mean, log_std, eps):
        """(u, log p(u)) of the squashed reparameterised Gaussian sample."""
        z = mean + torch.exp(log_std) * eps
        u = torch.stack([torch.tanh(0.5 * z[..., 0]), torch.tanh(z[..., 1])], dim=-1)
        logn = (-0.5 * eps.square() - log_std - half_log_2pi).sum(-1)  # (z - mean) / std = eps
        z0, z1 = z[..., 0], z[..., 1]
        ld0 = log2 - nn.functional.softplus(-z0) - nn.functional.softplus(z0)
        ld1 = 2.0 * (log2 - z1 - nn.functional.softplus(-2.0 * z1))
        return u, logn - (ld0 + ld1)

    actor, q1, q2 = Actor(), Critic(), Critic()
    q1_t, q2_t = copy.deepcopy(q1), copy.deepcopy(q2)
    for p in [*q1_t.parameters(), *q2_t.parameters()]:
        p.requires_grad_(False)
    log_alpha = torch.tensor(math.log(cfg.init_temperature), requires_grad=True)
    critic_params = [*q1.parameters(), *q2.parameters()]
    target_params = [*q1_t.parameters(), *q2_t.parameters()]

    adam_kind = []

    def adam(params, lr):
        for kind in ("fused", "foreach"):
            try:
                opt = torch.optim.Adam(params, lr=lr, betas=(0.9, 0.999), eps=1e-8, **{kind: True})
            except (RuntimeError, TypeError, ValueError):
                continue
            adam_kind.append(kind)
            return opt
        adam_kind.append("for-loop")
        return torch.optim.Adam(params, lr=lr, betas=(0.9, 0.999), eps=1e-8)

    actor_opt = adam(actor.parameters(), cfg.actor_lr)
    critic_opt = adam(critic_params, cfg.critic_lr)
    alpha_opt = adam([log_alpha], cfg.alpha_lr)
    scale = torch.tensor([0.5 * cfg.v_max, cfg.w_max])
    shift = torch.tensor([1.0, 0.0])

    def update(obs, action, reward, next_obs, terminated, eps):
        """One SAC update; returns the losses (critic, actor, alpha) as a tensor [3]."""
        alpha = log_alpha.detach().exp()
        u_batch = (action / scale - shift).clamp(-1.0, 1.0)
        with torch.no_grad():
            next_mean, next_log_std = actor(next_obs)
            next_u, next_logp = sample(next_mean, next_log_std, eps[0])
            next_q = torch.minimum(q1_t(next_obs, next_u), q2_t(next_obs, next_u))
            target = reward + cfg.gamma * (1.0 - terminated) * (next_q - alpha * next_logp)
        critic_loss = 0.5 * (
            (q1(obs, u_batch) - target).square().mean()
            + (q2(obs, u_batch) - target).square().mean()
        )
        critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        critic_opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(target_params, critic_params, cfg.tau)

        for p in critic_params:
            p.requires_grad_(False)
        mean, log_std = actor(obs)
        u, logp = sample(mean, log_std, eps[1])
        actor_loss = (alpha * logp - torch.minimum(q1(obs, u), q2(obs, u))).mean()
        actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        actor_opt.step()
        for p in critic_params:
            p.requires_grad_(True)

        logp = logp.detach()
        alpha_loss = -(log_alpha.detach() * (logp + cfg.target_entropy)).mean()
        log_alpha.grad = -(logp + cfg.target_entropy).mean()
        alpha_opt.step()
        return torch.stack([critic_loss.detach(), actor_loss.detach(), alpha_loss])

    modules = {
        **{"actor": actor, "q1": q1, "q2": q2, "q1_t": q1_t, "q2_t": q2_t},
        **{"log_alpha": log_alpha, "adam": "/".join(sorted(set(adam_kind)))},
    }
    return modules, update


def torch_load_jax_params(modules, actor_params, critic_params) -> None:
    """Copy flax parameters (kernels [in, out], critics stacked on axis 0) into the modules."""
    import torch

    t = lambda a: torch.from_numpy(np.array(a, np.float32))

    def load(linear, p):
        with torch.no_grad():
            linear.weight.copy_(t(p["kernel"]).T)
            linear.bias.copy_(t(p["bias"]))

    a = actor_params["params"]
    actor = modules["actor"]
    for i, layer in enumerate(actor.torso[::2]):
        load(layer, a["torso"][f"hidden_{i}"])
    load(actor.mean, a["mean"])
    load(actor.log_std, a["log_std"])
    c = critic_params["params"]["critics"]
    for j, (q, q_t) in enumerate([("q1", "q1_t"), ("q2", "q2_t")]):
        pick = jax.tree.map(lambda x, j=j: x[j], c)
        for name in (q, q_t):
            for i, layer in enumerate(modules[name].torso[::2]):
                load(layer, pick["torso"][f"hidden_{i}"])
            load(modules[name].out, pick["out"])


def torch_noise(keys: jax.Array, batch: int) -> np.ndarray:
    """The standard-normal draws jaxnav's `update(state, batch, key)` makes for each key:
    [k, 2 (next action, policy action), batch, 2]."""

    def one(key):
        return jnp.stack([jax.random.normal(k, (batch, ACTION_DIM)) for k in jax.random.split(key)])

    return np.asarray(jax.vmap(one)(keys))


def torch_inputs(data, keys) -> tuple:
    """The pre-sampled batches and noise as float32 torch tensors, each [k, ...]."""
    import torch

    t = lambda a: torch.from_numpy(np.array(a, np.float32))
    noise = torch_noise(keys, data.obs.shape[1])
    return (
        t(data.obs),
        t(data.action),
        t(data.reward),
        t(data.next_obs),
        t(data.terminated),
        t(noise),
    )


def torch_runner(update, inputs, repeats: int, flops: int, threads: int, extra: dict) -> Runner:
    """`k` calls of the torch `update` on the pre-sampled batches per timed call, in a plain
    Python loop under `torch` eager (or compiled) execution, with `threads` intra-op threads."""
    import torch

    k = inputs[0].shape[0]

    def call(acc):
        torch.set_num_threads(threads)  # the peers share one process
        for i in range(k):
            losses = update(*(x[i] for x in inputs))
        return acc + float(losses.sum())

    return Runner(
        n=int(inputs[0].shape[1]),
        steps=k,
        call=call,
        carry=0.0,
        repeats=repeats,
        report=lambda c: {"checksum_finite": math.isfinite(c)},
        extra={"flops_per_update": flops, **extra},
        may_fail=True,
    )


def torch_matmul_runner(batch: int, width: int, dots: int, repeats: int, threads: int) -> Runner:
    """torch's own float32 GEMM rate at the same shape, timed like `matmul_runner`: `dots`
    chained `torch.mm(x, w, out=...)` (two ping-pong buffers, no allocation), `threads`
    threads. It tells how fast the torch peer's matmuls could be, hence the most any
    implementation can gain over it by matmul speed alone."""
    import torch

    rng = np.random.default_rng(0)
    w = torch.from_numpy(np.linalg.qr(rng.normal(size=(width, width)))[0].astype(np.float32))
    bufs = [torch.from_numpy(rng.normal(size=(batch, width)).astype(np.float32)), None]
    bufs[1] = torch.empty_like(bufs[0])

    def call(acc):
        torch.set_num_threads(threads)
        with torch.no_grad():
            for i in range(dots):
                torch.mm(bufs[i % 2], w, out=bufs[(i + 1) % 2])
        return acc + float(bufs[dots % 2][0, 0])

    return Runner(
        n=batch,
        steps=dots,
        call=call,
        carry=0.0,
        repeats=repeats,
        report=lambda c: {"checksum_finite": math.isfinite(c)},
        extra={
            "shape": [[batch, width], [width, width]],
            "flops_per_dot": 2 * batch * width * width,
            "dots_per_call": dots,
            "threads": threads,
        },
        may_fail=True,
    )


def torch_equivalence(agent, cfg, obs_dim: int, data, keys, threads: int) -> dict:
    """One update from the same parameters, batch and noise in jaxnav and in the torch peer:
    the largest differences of the losses and of the updated parameters, beside the largest
    parameter change (evidence that the torch peer computes the same update)."""
    state = agent.init(jax.random.PRNGKey(0), obs_dim)
    names = ("actor", "q1", "q2")
    params = lambda mods: [p.detach().numpy().copy() for n in names for p in mods[n].parameters()]
    modules, update = torch_sac(cfg, obs_dim, threads)
    torch_load_jax_params(modules, state.actor_params, state.critic_params)
    before = params(modules)
    first = jax.tree.map(lambda x: x[:1], data), keys[:1]
    losses = update(*(x[0] for x in torch_inputs(*first))).double().numpy()
    new, m = jax.jit(agent.update)(state, jax.tree.map(lambda x: x[0], data), keys[0])
    ref_modules, _ = torch_sac(cfg, obs_dim, threads)
    torch_load_jax_params(ref_modules, new.actor_params, new.critic_params)
    got, ref = params(modules), params(ref_modules)
    jl = np.array([m["critic_loss"], m["actor_loss"], m["alpha_loss"]], np.float64)
    return {
        "losses": ["critic", "actor", "alpha"],
        "losses_jaxnav": jl.tolist(),
        "losses_torch": losses.tolist(),
        "max_abs_loss_diff": float(np.max(np.abs(jl - losses))),
        "max_abs_param_diff_after_update": max(
            float(np.max(np.abs(a - b))) for a, b in zip(got, ref, strict=True)
        ),
        "max_abs_param_change": max(
            float(np.max(np.abs(a - b))) for a, b in zip(ref, before, strict=True)
        ),
        "log_alpha_jaxnav": float(new.log_alpha),
        "log_alpha_torch": modules["log_alpha"].item(),
    }


def learner_null_entry(reason: str | None) -> Entry:
    """An implementation that was not measured at a batch size, and why."""
    return {"updates_per_s": None, "gflop_per_s": None, "median_s": None, "reason": reason}


def measure_median(runners: dict[str, Runner]) -> dict[str, Entry]:
    """`time_round_robin`, then each entry reports the MEDIAN call (`median_s`) with all times.
    A peer that fails gets a null entry with its reason."""
    warm, timed, failed = time_round_robin(runners, "B")
    entries: dict[str, Entry] = {}
    for name, r in runners.items():
        if name in failed or not timed[name]:
            entries[name] = learner_null_entry(f"failed: {failed.get(name)}")
            continue
        entries[name] = {
            "median_s": float(np.median(timed[name])),
            "times_s": timed[name],
            "warmup_s": warm[name],
            **r.extra,
            **r.report(r.carry),
        }
    return entries


def learner_updates_per_call(batch: int) -> int:
    """Default updates per timed call: about LEARNER_WORK samples, 2 to 16 updates."""
    return int(min(16, max(2, LEARNER_WORK // batch)))


def torch_status() -> tuple[Any, str | None, dict]:
    """(the torch module, None, settings), or (None, why the torch peer cannot run, settings).

    Before importing torch, OMP_WAIT_POLICY defaults to PASSIVE: torch's OpenMP threads
    otherwise spin at every barrier, and on a shared machine (more runnable threads than cores)
    that made 2-thread torch updates up to 100x slower here; set it yourself to override."""
    already = "torch" in sys.modules
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    settings = {
        "omp_wait_policy": os.environ["OMP_WAIT_POLICY"],
        "imported_before_bench": already,  # then the wait policy above may not apply
    }
    try:
        import torch
    except Exception as e:  # not installed (an optional peer) or broken
        reason = f"torch unavailable: {type(e).__name__}: {e} (optional: pip install torch)"
        return None, reason, settings
    return torch, None, {"version": torch.__version__, **settings}


def run_learner(args: argparse.Namespace) -> dict:
    """The `learner` benchmark document."""
    from jaxnav.agents import AgentConfig, make_agent

    jax.config.update("jax_enable_compilation_cache", False)
    batches = list(args.batches or LEARNER_BATCHES)
    hidden = tuple(args.hidden)
    repeats = args.repeats or (2 if args.quick else LEARNER_REPEATS)
    obs_dim = args.obs_dim
    width = max(hidden)
    machine = machine_info()
    threads = int(machine["cpus_usable"] or 1)
    torch, torch_reason, torch_settings = (
        (None, "skipped (--skip-peers)", {}) if args.skip_peers else torch_status()
    )
    skip_reasons = {
        "torch_compile": None if args.torch_compile else "skipped (opt-in: --torch-compile)",
        "torch_1thread": None if threads > 1 else "skipped (one core: same as torch)",
    }
    peers = {  # name -> (threads, torch.compile?)
        "torch": (threads, False),
        "torch_1thread": (1, False),
        "torch_compile": (threads, True),
    }
    doc: dict[str, Any] = {
        "bench": "learner",
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine,
        "commit": git_commit(),
        "source_sha256": source_digest(),
        "argv": sys.argv[1:],
        "xla_flags": os.environ.get("XLA_FLAGS"),
        "update": "jaxnav.agents.sac update: critic step + Polyak targets + actor step + "
        "temperature step (all Adam), float32, default matmul precision",
        "networks": {
            "obs_dim": obs_dim,
            "action_dim": ACTION_DIM,
            "hidden": list(hidden),
            "activation": "relu",
            "critics": 2,
        },
        "batches": batches,
        "repeats": repeats,
        "metric": "updates_per_s = updates_per_call / median_s, the median timed call after a "
        "warm-up; per batch, jaxnav, the matmul reference and the torch peers are warmed up, then "
        "their timed calls alternate (round-robin) under the same load",
        "flop_count": sac_update_flops.__doc__.split("\n\n", 1)[1].strip(),
        "targets": LEARNER_TARGETS,
    }
    t0 = time.perf_counter()
    results: dict[str, dict[str, Entry]] = {name: {} for name in LEARNER_IMPLEMENTATIONS}
    equivalence = {}
    flops = {}
    per_call = {}
    for b in batches:
        k = args.updates or (2 if args.quick else learner_updates_per_call(b))
        per_call[str(b)] = k
        cfg = AgentConfig(hidden=hidden, batch_size=b)
        agent = make_agent(cfg)
        count = sac_update_flops(b, obs_dim, hidden)
        flops[str(b)] = count
        dot_flops = 2 * b * width * width
        dots = max(1, round(count["total"] * k / dot_flops))  # the same work as one update call
        data, keys = learner_data(b, k, obs_dim, cfg)
        runners = {
            "jaxnav": jaxnav_learner_runner(agent, data, keys, obs_dim, repeats, count["total"]),
            "matmul": matmul_runner(b, width, dots, repeats),
        }
        if jax.default_backend() == "cpu" and not args.quick:
            runners["jaxnav_sequential"] = jaxnav_learner_runner(
                agent, data, keys, obs_dim, repeats, count["total"], SEQUENTIAL_OPTIONS
            )
        if torch is not None:
            inputs = torch_inputs(data, keys)
            if not equivalence:  # once, at the first batch size
                log(f"torch: B={b} equivalence check against jaxnav (one update)")
                equivalence = {"batch": b}
                equivalence.update(torch_equivalence(agent, cfg, obs_dim, data, keys, threads))
            init = agent.init(jax.random.PRNGKey(0), obs_dim)
            for name, (n_threads, compiled) in peers.items():
                if skip_reasons.get(name):
                    continue
                modules, update = torch_sac(cfg, obs_dim, n_threads)
                torch_load_jax_params(modules, init.actor_params, init.critic_params)
                if compiled:
                    update = torch.compile(update)
                extra = {"adam": modules["adam"], "threads": n_threads, "compiled": compiled}
                runners[name] = torch_runner(
                    update, inputs, repeats, count["total"], n_threads, extra
                )
            runners["torch_matmul"] = torch_matmul_runner(b, width, dots, repeats, threads)
        for name, entry in measure_median(runners).items():
            med = entry["median_s"]
            if med is not None:
                if name in ("matmul", "torch_matmul"):
                    entry["gflop_per_s"] = dot_flops * dots / med / 1e9
                else:
                    entry["updates_per_s"] = k / med
                    entry["gflop_per_s"] = count["total"] * k / med / 1e9
            results[name][str(b)] = entry
        del runners
    skip_reasons["jaxnav_sequential"] = (
        "skipped (--quick)" if args.quick else f"skipped ({jax.default_backend()} backend)"
    )
    for name in ("jaxnav_sequential", *TORCH_PEERS, "torch_matmul"):
        reason = skip_reasons.get(name) if name == "jaxnav_sequential" else None
        reason = reason or torch_reason or skip_reasons.get(name)
        for b in batches:
            results[name].setdefault(str(b), learner_null_entry(reason))

    def rate(name: str, b: int, key: str) -> float | None:
        return (results[name].get(str(b)) or {}).get(key)

    def paired(name: str, b: int, ref: str, scale: float) -> float | None:
        """Median over rounds of `scale` * t_ref / t_name: each ratio from two adjacent calls."""
        t, r = (results[n].get(str(b), {}).get("times_s") for n in (name, ref))
        if not t or not r or len(t) != len(r):
            return None
        return float(np.median([scale * tr / tn for tn, tr in zip(t, r, strict=True)]))

    paired_ratios: dict[str, float | None] = {}
    for b in batches:
        k, mm = per_call[str(b)], results["matmul"].get(str(b), {})
        if "flops_per_dot" in mm:
            scale = flops[str(b)]["total"] * k / (mm["flops_per_dot"] * mm["dots_per_call"])
            paired_ratios[f"fraction_of_peak_{b}"] = paired("jaxnav", b, "matmul", scale)
            paired_ratios[f"sequential_fraction_of_peak_{b}"] = paired(
                "jaxnav_sequential", b, "matmul", scale
            )
        for name in TORCH_PEERS:
            paired_ratios[f"speedup_vs_{name}_{b}"] = paired("jaxnav", b, name, 1.0)
        tm = results["torch_matmul"].get(str(b), {})
        if "flops_per_dot" in tm:
            scale = flops[str(b)]["total"] * k / (tm["flops_per_dot"] * tm["dots_per_call"])
            paired_ratios[f"torch_fraction_of_torch_peak_{b}"] = paired(
                "torch", b, "torch_matmul", scale
            )

    headline: dict[str, Any] = {}
    diagnostics: dict[str, float | None] = {}
    variants: dict[str, float | None] = {}
    for b in sorted({*batches, *LEARNER_BATCHES}):
        jx, mm = rate("jaxnav", b, "gflop_per_s"), rate("matmul", b, "gflop_per_s")
        headline[f"fraction_of_peak_{b}"] = jx / mm if jx and mm else None
        ju = rate("jaxnav", b, "updates_per_s")
        torch_ups = None  # the faster eager torch's updates/s
        # Against the faster eager torch (all cores or one thread), and torch.compile.
        for key, names in (
            ("speedup_vs_torch", ("torch", "torch_1thread")),
            ("speedup_vs_torch_compile", ("torch_compile",)),
        ):
            rated = [(rate(n, b, "updates_per_s"), n) for n in names if rate(n, b, "updates_per_s")]
            tu, best = max(rated) if rated else (None, None)
            headline[f"{key}_{b}"] = ju / tu if ju and tu else None
            if key == "speedup_vs_torch":
                headline[f"torch_peer_{b}"] = best
                torch_ups = tu
                tm, tg = (
                    rate("torch_matmul", b, "gflop_per_s"),
                    best and rate(best, b, "gflop_per_s"),
                )
                diagnostics[f"torch_fraction_of_torch_peak_{b}"] = tg / tm if tg and tm else None
                diagnostics[f"xla_matmul_over_torch_matmul_{b}"] = mm / tm if mm and tm else None
            if not (ju and tu):
                entry = results[names[0]].get(str(b)) or {}
                headline[f"{key}_{b}_reason"] = entry.get("reason") or f"batch {b} not run"
        js = rate("jaxnav_sequential", b, "gflop_per_s")
        if js:  # the variant, against the same references
            ts = rate("jaxnav_sequential", b, "updates_per_s")
            variants[f"sequential_fraction_of_peak_{b}"] = js / mm if mm else None
            variants[f"sequential_speedup_vs_torch_{b}"] = ts / torch_ups if torch_ups else None
            variants[f"sequential_over_default_{b}"] = js / jx if jx else None
        if not (jx and mm):
            headline[f"fraction_of_peak_{b}_reason"] = f"batch {b} not run"
    doc.update(
        updates_per_call=per_call,
        flops_per_update=flops,
        results=results,
        paired_ratios=paired_ratios,
        diagnostics=diagnostics,
        variants=variants or None,
        variants_note="jaxnav_sequential: the same update compiled with XLA compile options "
        f"{SEQUENTIAL_OPTIONS} (not what jaxnav.training uses today), against the same matmul "
        "and torch references",
        diagnostics_note="torch_fraction_of_torch_peak: the faster eager torch update's GFLOP/s "
        "over torch.mm's at the same shape; xla_matmul_over_torch_matmul: jnp.dot's rate over "
        "torch.mm's. speedup_vs_torch ~ xla_matmul_over_torch_matmul * fraction_of_peak / "
        "torch_fraction_of_torch_peak, so the first bounds what matmul speed alone can give",
        paired_note="median over rounds of the ratio of two adjacent timed calls (less sensitive "
        "to load changing during the run than the ratio of medians above)",
        torch_settings=torch_settings or None,
        torch_equivalence=equivalence or None,
        meets_targets={
            key: (headline[key] >= target if headline[key] is not None else None)
            for key, target in LEARNER_TARGETS.items()
        },
        total_s=time.perf_counter() - t0,
        **headline,
    )
    doc["machine"]["loadavg_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    return doc


def build_parser() -> argparse.ArgumentParser:
    """The command line: one sub-command per benchmark."""
    parser = argparse.ArgumentParser(
        prog="python -m jaxnav.bench", description=__doc__.split("\n\n")[0]
    )
    sub = parser.add_subparsers(dest="bench", required=True)
    env = sub.add_parser(
        "env",
        help="robot-steps/s of the full env step: jaxnav vs NumPy reference vs JaxMARL JaxNav",
        description="Robot-steps per second of the full environment step for N robots, jaxnav "
        "beside the NumPy reference and JaxMARL's JaxNav, plus compile time and memory.",
    )
    env.add_argument(
        "--sizes", type=int, nargs="+", metavar="N",
        help=f"robot counts N (default {' '.join(map(str, DEFAULT_SIZES))}; "
        f"--quick: {' '.join(map(str, QUICK_SIZES))})",
    )  # fmt: skip
    env.add_argument("--map", default=str(DEFAULT_MAP), help="map YAML (default: %(default)s)")
    env.add_argument(
        "--steps", type=int, metavar="K",
        help="steps per timed jitted scan (default: about 8192/N, clamped to 4..64; "
        f"--quick: {QUICK_STEPS})",
    )  # fmt: skip
    env.add_argument(
        "--repeats", type=int, help="timed calls per size, best reported (default 3; --quick: 2)"
    )
    env.add_argument(
        "--quick", action="store_true",
        help="smoke test: sizes 1 and 64, few steps, no XLA memory analysis (well under a minute)",
    )  # fmt: skip
    env.add_argument(
        "--skip-peers", action="store_true", help="time jaxnav only (omit numpy and jaxmarl)"
    )
    env.add_argument(
        "--numpy-budget-s", type=float, default=120.0,
        help="cap on seconds spent on the NumPy reference; sizes past it report null "
        "(default: %(default)s)",
    )  # fmt: skip
    learner = sub.add_parser(
        "learner",
        help="SAC gradient updates/s and GFLOP/s vs the same-shape matmul rate and PyTorch",
        description="Gradient updates per second of one full jaxnav SAC update (critic, targets, "
        "actor, temperature) with the paper networks, its achieved GFLOP/s against the float32 "
        "jnp.dot rate at the dominant shape, and a plain PyTorch SAC update on the same data.",
    )
    learner.add_argument(
        "--batches", type=int, nargs="+", metavar="B",
        help=f"batch sizes (default {' '.join(map(str, LEARNER_BATCHES))})",
    )  # fmt: skip
    learner.add_argument(
        "--hidden", type=int, nargs="+", default=[512, 512, 512], metavar="W",
        help="hidden widths of the actor and of each critic (default: %(default)s, the paper's)",
    )  # fmt: skip
    learner.add_argument(
        "--obs-dim", type=int, default=PAPER_OBS_DIM, help="observation size (default %(default)s)"
    )
    learner.add_argument(
        "--updates", type=int, metavar="K",
        help=f"updates per timed call (default: {LEARNER_WORK}/B clamped to 2..16; --quick: 2)",
    )  # fmt: skip
    learner.add_argument(
        "--repeats", type=int,
        help=f"timed calls per batch, median reported (default {LEARNER_REPEATS}; --quick: 2)",
    )  # fmt: skip
    learner.add_argument(
        "--quick", action="store_true",
        help="smoke test: 2 updates per call, 2 repeats",
    )  # fmt: skip
    learner.add_argument(
        "--skip-peers", action="store_true", help="time jaxnav and the matmul only (no torch)"
    )
    learner.add_argument(
        "--torch-compile", action="store_true",
        help="also time the torch peer under torch.compile (minutes of compiling per batch size)",
    )  # fmt: skip
    for module in EXTRA_BENCHES.values():
        module().add_parser(sub)
    return parser


def _module(name: str):
    return lambda: importlib.import_module(f"jaxnav.{name}")


EXTRA_BENCHES = {
    "scaling": _module("bench_scaling"),  # training throughput against the device count
    "soak": _module("bench_soak"),  # random-action soak over every bundled map (issue 6.5)
    "gpu": _module("bench_gpu"),  # the accelerator check: env speed, time to 90 % on test_1
    "eval": _module("bench_eval"),  # eval.py's protocol, worst case: 500 trials x 1500 steps
}
"""Benchmarks in modules of their own: each has `add_parser(sub)` and `run(args) -> dict`, and
may have `exit_status(doc) -> int`."""


@contextlib.contextmanager
def stdout_to_stderr():
    """Send all output meant for stdout to stderr, at the file-descriptor level (jaxmarl prints
    on import and resets `sys.stdout` to `sys.__stdout__`); yields a stream on the real stdout."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        with os.fdopen(os.dup(saved), "w") as real, contextlib.redirect_stdout(sys.stderr):
            yield real
    finally:
        sys.stdout.flush()
        sys.__stdout__.flush()
        os.dup2(saved, 1)
        os.close(saved)


def main(argv: list[str] | None = None) -> None:
    """Parse flags, run the benchmark with stdout sent to stderr, print the JSON on stdout."""
    args = build_parser().parse_args(argv)
    status = 0
    with stdout_to_stderr() as real_stdout:
        if args.bench == "learner":  # one line: the last stdout line is the whole document
            real_stdout.write(json.dumps(run_learner(args)) + "\n")
        elif args.bench in EXTRA_BENCHES:  # one line too
            module = EXTRA_BENCHES[args.bench]()
            doc = module.run(args)
            real_stdout.write(json.dumps(doc) + "\n")
            status = getattr(module, "exit_status", lambda _: 0)(doc)
        else:
            json.dump(run_env(args), real_stdout, indent=2)
            real_stdout.write("\n")
    if status:
        sys.exit(status)


if __name__ == "__main__":
    main()
