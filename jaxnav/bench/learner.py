"""SAC gradient updates/s and GFLOP/s, beside the same-shape matmul rate and PyTorch.

One full SAC `update` (critic step, Polyak targets, actor step, temperature step;
`jaxnav.agents.sac`) with the paper networks (3 x 512 ReLU, obs 61, action 2) at batch 256 and
1024, on pre-sampled batches in one jitted `lax.scan` of K updates per timed call (state donated;
median of the timed calls after a warm-up). Beside it, in the same run and round-robin:

* ``matmul``: the float32 `jnp.dot` [B, 512] x [512, 512] (the update's dominant shape), chained
  in a jitted loop with as many FLOPs per call as an update call; the update's analytic matmul
  FLOPs (`sac_update_flops`) over its time, divided by this rate, is ``fraction_of_peak_<B>``.
* ``torch`` / ``torch_1thread``: the same SAC update in plain PyTorch (`jaxnav.bench.torch_peer`:
  same networks, losses, Adam, batches and noise, checked against jaxnav's first update in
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
"""

from __future__ import annotations

import argparse
import math
import os
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.agents import Transition, make_agent
from jaxnav.bench.common import (
    git_commit,
    loadavg,
    log,
    machine_info,
    now_utc,
    parser,
    print_document,
    source_digest,
)
from jaxnav.bench.timing import Entry, Runner, strong_types, time_round_robin
from jaxnav.bench.torch_peer import (
    ACTION_DIM,
    torch_equivalence,
    torch_inputs,
    torch_load_jax_params,
    torch_matmul_runner,
    torch_runner,
    torch_sac,
    torch_status,
)
from jaxnav.config import AgentConfig, EnvConfig

ENV = EnvConfig()
"""The simulator whose observation size and action bounds the learner is timed with."""
PAPER_OBS_DIM = ENV.obs_dim  # 61: goal distance, bearing, v, omega + 57 LiDAR groups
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


def learner_data(batch: int, k: int, obs_dim: int, cfg: EnvConfig) -> tuple[Any, jax.Array]:
    """`k` pre-sampled replay batches (a `Transition` with leaves [k, batch, ...], physical
    actions within the bounds of `cfg`, 10 % terminal) and `k` update keys: the same data for
    every implementation."""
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


def run(args: argparse.Namespace) -> dict:
    """The `learner` benchmark document."""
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
        "date": now_utc(),
        "machine": machine,
        "commit": git_commit(),
        "source_sha256": source_digest(),
        "argv": args.argv,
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
        agent = make_agent(cfg, ENV)
        count = sac_update_flops(b, obs_dim, hidden)
        flops[str(b)] = count
        dot_flops = 2 * b * width * width
        dots = max(1, round(count["total"] * k / dot_flops))  # the same work as one update call
        data, keys = learner_data(b, k, obs_dim, ENV)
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
                equivalence.update(torch_equivalence(agent, cfg, ENV, obs_dim, data, keys, threads))
            init = agent.init(jax.random.PRNGKey(0), obs_dim)
            for name, (n_threads, compiled) in peers.items():
                if skip_reasons.get(name):
                    continue
                modules, update = torch_sac(cfg, ENV, obs_dim, n_threads)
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
    doc["machine"]["loadavg_end"] = loadavg()
    return doc


def build_parser() -> argparse.ArgumentParser:
    """The `learner` benchmark's flags."""
    p = parser("learner", __doc__)
    p.add_argument(
        "--batches", type=int, nargs="+", metavar="B",
        help=f"batch sizes (default {' '.join(map(str, LEARNER_BATCHES))})",
    )  # fmt: skip
    p.add_argument(
        "--hidden", type=int, nargs="+", default=[512, 512, 512], metavar="W",
        help="hidden widths of the actor and of each critic (default: %(default)s, the paper's)",
    )  # fmt: skip
    p.add_argument(
        "--obs-dim", type=int, default=PAPER_OBS_DIM, help="observation size (default %(default)s)"
    )
    p.add_argument(
        "--updates", type=int, metavar="K",
        help=f"updates per timed call (default: {LEARNER_WORK}/B clamped to 2..16; --quick: 2)",
    )  # fmt: skip
    p.add_argument(
        "--repeats", type=int,
        help=f"timed calls per batch, median reported (default {LEARNER_REPEATS}; --quick: 2)",
    )  # fmt: skip
    p.add_argument("--quick", action="store_true", help="smoke test: 2 updates per call, 2 repeats")
    p.add_argument(
        "--skip-peers", action="store_true", help="time jaxnav and the matmul only (no torch)"
    )
    p.add_argument(
        "--torch-compile", action="store_true",
        help="also time the torch peer under torch.compile (minutes of compiling per batch size)",
    )  # fmt: skip
    return p


def main(argv: list[str]) -> int:
    """Run the `learner` benchmark with these flags; print its document on stdout (one line)."""
    args = build_parser().parse_args(argv)
    args.argv = ["learner", *argv]
    print_document(lambda: run(args))
    return 0
