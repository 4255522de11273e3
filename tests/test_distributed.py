"""Data parallelism over devices and processes (`jaxnav.distributed`), on CPU.

Device counts are fixed when JAX starts, so every check runs in a subprocess: forced host devices
(`--xla_force_host_platform_device_count`) stand in for several accelerators, and two processes
on localhost (one CPU device each, gloo collectives) for several hosts. The global config, not
the device count, fixes a run's result: an update on a batch split over 2 devices equals the
1-device update, and a 2-process run ends with the parameters of the 1-process 2-device run.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
FORCE = "--xla_force_host_platform_device_count"
# A short smoke run with updates: 8 robots, 50 iterations, warm-up 160 transitions (20
# iterations), then 30 updates of batch 64; two chunks of 25 iterations.
RUN = ["--preset", "smoke", "--total-steps", "400", "--warmup-steps", "160"]
RUN += ["--log-every", "25", "--eval-trials", "0"]  # parameters are the point, not the evaluation
TOL = 1e-5
"""Parameter tolerance between device counts (the reduction order of the gradient sums)."""


def jax_env(devices: int | None) -> dict[str, str]:
    """Environment for a child: `devices` forced CPU devices (None: JAX's default, one), the
    shared compilation cache, and no distributed settings inherited from the caller."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    flags = [f for f in env.get("XLA_FLAGS", "").split() if not f.startswith(FORCE)]
    if devices is not None:
        flags.append(f"{FORCE}={devices}")
    env["XLA_FLAGS"] = " ".join(flags)
    env["JAX_PLATFORMS"] = "cpu"
    env["JAX_COMPILATION_CACHE_DIR"] = os.environ.get(
        "JAX_COMPILATION_CACHE_DIR", str(ROOT / ".jax_cache")
    )
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.5"
    env["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
    return env


def python(args: list[str], devices: int | None, check: bool = True, **kw):
    proc = subprocess.run(
        [sys.executable, *args],
        cwd=ROOT,
        env=jax_env(devices),
        capture_output=True,
        text=True,
        timeout=600,
        **kw,
    )
    if check:
        assert proc.returncode == 0, proc.stderr[-4000:]
    return proc


def actor(run_dir: Path) -> dict[str, np.ndarray]:
    """The exported actor's float weights."""
    with np.load(run_dir / "actor.npz") as f:
        return {k: f[k] for k in f.files if k.startswith("layer")}


def max_diff(a: dict, b: dict) -> float:
    assert a.keys() == b.keys()
    return max(float(np.abs(a[k] - b[k]).max()) for k in a)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


UPDATE_CHECK = textwrap.dedent(
    """
    import json, re
    import jax, jax.numpy as jnp, numpy as np
    from jaxnav import distributed
    from jaxnav.agents import AgentConfig, make_agent
    from jaxnav.agents.base import Transition
    from jaxnav.replay import replay_add, replay_init, replay_sample

    assert jax.device_count() == 2
    mesh = distributed.data_mesh()
    whole, split = distributed.replicated(mesh), distributed.split_leading(mesh)
    B, D = 64, 61
    k = jax.random.split(jax.random.PRNGKey(7), 8)
    batch = Transition(
        obs=jax.random.uniform(k[0], (B, D), minval=-1, maxval=1),
        action=jax.random.uniform(k[1], (B, 2)) * jnp.array([0.5, 1.0]),
        reward=jax.random.normal(k[2], (B,)),
        next_obs=jax.random.uniform(k[3], (B, D), minval=-1, maxval=1),
        terminated=(jax.random.uniform(k[4], (B,)) < 0.2).astype(jnp.float32),
    )
    out = {}
    for algo in ("sac", "td3"):
        agent = make_agent(AgentConfig(algo=algo, hidden=(32, 32), batch_size=B))
        state = agent.init(k[5], D)
        ref_state, ref_losses = jax.jit(agent.update)(state, batch, k[6])  # one device
        update = jax.jit(agent.update, out_shardings=whole)
        split_batch = jax.device_put(batch, split)
        assert split_batch.obs.addressable_shards[0].data.shape == (B // 2, D)
        hlo = update.lower(jax.device_put(state, whole), split_batch, k[6]).compile().as_text()
        new_state, losses = update(jax.device_put(state, whole), split_batch, k[6])
        leaves = jax.tree_util.tree_leaves((new_state, losses))
        refs = jax.tree_util.tree_leaves((ref_state, ref_losses))
        out[algo] = {
            "max_abs_diff": max(float(jnp.abs(a - b).max()) for a, b in zip(leaves, refs)),
            "moved": float(max(jnp.abs(a - b).max() for a, b in zip(
                jax.tree_util.tree_leaves(ref_state.critic_params),
                jax.tree_util.tree_leaves(state.critic_params)))),
            "replicated": all(x.sharding.is_fully_replicated for x in leaves),
            "all_reduces": hlo.count(" all-reduce("),
        }

    # Sampling from a buffer split over the devices moves the sampled rows, not the buffer.
    E, C = 8, 500
    replay = replay_init(E, C, D)
    obs = jax.random.uniform(k[7], (E, D), minval=-1, maxval=1)
    for _ in range(3):
        replay = replay_add(replay, obs, obs[:, :2], obs[:, 0], obs, obs[:, 0] > 0, obs[:, 1] > 0)
    replay = jax.device_put(replay, replay.replace(
        **{f: split for f in "obs action reward next_obs terminated done".split()},
        ptr=whole, size=whole))
    sample = jax.jit(lambda r, key: jax.lax.with_sharding_constraint(
        replay_sample(r, key, B), split))
    hlo = sample.lower(replay, k[0]).compile().as_text()
    sizes = []
    for line in hlo.splitlines():
        m = re.search(r"= \\(?(\\w+)\\[([\\d,]*)\\].* (all-gather|all-reduce|all-to-all|"
                      r"collective-permute|reduce-scatter)(-start)?\\(", line)
        if m:
            sizes.append(int(np.prod([int(x) for x in m.group(2).split(",") if x] or [1])))
    got = jax.tree_util.tree_leaves(sample(replay, k[0]))
    local = jax.device_put(jax.device_get(replay), jax.devices()[0])
    want = jax.tree_util.tree_leaves(replay_sample(local, k[0], B))
    out["sample"] = {"collective_sizes": sizes, "buffer_size": E * C * D,
                     "equal": all(bool((np.asarray(a) == np.asarray(b)).all())
                                  for a, b in zip(got, want))}
    print(json.dumps(out))
    """
)


def test_one_update_on_two_devices_equals_the_one_device_update() -> None:
    proc = python(["-c", UPDATE_CHECK], devices=2)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    for algo in ("sac", "td3"):
        r = out[algo]
        assert r["max_abs_diff"] <= TOL, (algo, r)
        assert r["moved"] > 10 * TOL, (algo, r)  # one Adam step moves weights by ~lr = 3e-4
        assert r["replicated"], algo  # parameters and losses stay replicated
        assert r["all_reduces"] >= 1, algo  # gradients are summed across the devices
    s = out["sample"]
    assert s["equal"]  # the same transitions as sampled from an unsplit buffer
    # Only sampled rows and indices cross devices (the 8 x 500 x 61 buffer stays put).
    assert s["collective_sizes"] and max(s["collective_sizes"]) <= 64 * 61, s


@pytest.fixture(scope="module")
def two_device_run(tmp_path_factory) -> Path:
    """`train.py` in one process on 2 forced CPU devices."""
    out = tmp_path_factory.mktemp("dist") / "two_devices"
    proc = python(["train.py", *RUN, "--out", str(out)], devices=2)
    assert "2 cpu devices in 1 process" in proc.stdout
    assert "final evaluation skipped (--eval-trials 0)" in proc.stdout
    return out


def test_train_py_uses_every_local_device(two_device_run: Path) -> None:
    summary = json.loads((two_device_run / "summary.json").read_text())
    assert summary["devices"] == 2 and summary["processes"] == 1
    assert summary["eval"] == {}  # --eval-trials 0
    assert summary["iterations"] == 50 and summary["env_steps"] == 400
    config = json.loads((two_device_run / "config.json").read_text())
    assert len(config["devices"]) == 2 and config["train"]["num_envs"] == 8  # the global count


def two_processes(flags_of, tmp_path: Path, name: str) -> list[str]:
    """Run train.py as processes 0 and 1 on localhost (one CPU device each, gloo collectives)
    with `flags_of(i)` added; returns their logs after asserting both exited 0."""
    port = free_port()
    procs, logs = [], []
    for i in range(2):
        flags = ["--coordinator", f"127.0.0.1:{port}", "--num-processes", "2"]
        flags += ["--process-id", str(i), *flags_of(i)]
        log = (tmp_path / f"{name}{i}.log").open("w")
        logs.append(log)
        procs.append(
            subprocess.Popen(
                [sys.executable, "train.py", *RUN, *flags],
                cwd=ROOT,
                env=jax_env(None),  # one CPU device per process
                stdout=log,
                stderr=subprocess.STDOUT,
                text=True,
            )
        )
    try:
        codes = [p.wait(timeout=600) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        for log in logs:
            log.close()
    texts = [(tmp_path / f"{name}{i}.log").read_text() for i in range(2)]
    assert codes == [0, 0], "\n\n".join(t[-3000:] for t in texts)
    return texts


# two processes train and resume (6 min on a slow 2-core host); the one-process two-device tests
# stay in the default run
@pytest.mark.slow
def test_two_processes_resume_and_match_the_one_process_two_device_run(
    two_device_run: Path, tmp_path: Path
) -> None:
    """Two processes with their own --out stop halfway (process 0 checkpoints iteration 25),
    resume, and end with the parameters of the uninterrupted 1-process 2-device run."""
    ckpt = ["--checkpoint-every", "25"]
    half = lambda i: [*ckpt, "--total-steps", "200", "--out", str(tmp_path / f"p{i}")]  # noqa: E731
    texts = two_processes(half, tmp_path, "half")
    assert "2 cpu devices in 2 processes" in texts[0]
    # Process 0 keeps the checkpoints; process 1 resumes from what process 0 broadcasts.
    assert [p.name for p in (tmp_path / "p0" / "checkpoints").iterdir()] == ["25"]
    assert not (tmp_path / "p1" / "checkpoints").exists()
    rest = lambda i: [*ckpt, "--resume", str(tmp_path / f"p{i}")]  # noqa: E731
    texts = two_processes(rest, tmp_path, "resume")
    for i, text in enumerate(texts):
        assert f"resumed {tmp_path / f'p{i}'} at iteration 25" in text, text[-3000:]

    summaries = [json.loads((tmp_path / f"p{i}" / "summary.json").read_text()) for i in range(2)]
    for s in summaries:  # each process wrote its own folder
        assert s["devices"] == 2 and s["processes"] == 2 and s["iterations"] == 50
    assert summaries[0]["param_checksum"] == summaries[1]["param_checksum"]
    assert max_diff(actor(tmp_path / "p0"), actor(tmp_path / "p1")) == 0
    assert sorted(p.name for p in (tmp_path / "p0" / "checkpoints").iterdir()) == ["25", "50"]

    # The same global run as the single process on two devices: same episodes chunk by chunk,
    # parameters equal up to float tolerance (observed: bit-identical).
    reference = actor(two_device_run)
    assert max_diff(actor(tmp_path / "p0"), reference) <= TOL
    episodes = lambda d: [r.split(",")[3] for r in (d / "metrics.csv").read_text().split()[1:]]  # noqa: E731
    assert episodes(tmp_path / "p0") == episodes(two_device_run)
    # The equality is meaningful: 30 updates moved the actor far beyond the tolerance from its
    # initialisation (and tests/test_training.py shows another seed gives other parameters).
    assert max_diff(reference, initial_actor(seed=0)) > 1000 * TOL


def initial_actor(seed: int) -> dict[str, np.ndarray]:
    """The smoke preset's actor at initialisation, in actor.npz naming (same key derivation as
    `make_train`'s init)."""
    import jax

    from jaxnav.agents import AgentConfig, make_agent
    from jaxnav.export import actor_layers

    k_agent = jax.random.split(jax.random.PRNGKey(seed), 3)[0]
    params = make_agent(AgentConfig(hidden=(32, 32), batch_size=64)).init(k_agent, 61)
    out = {}
    for i, (w, b) in enumerate(actor_layers(params.actor_params, "sac")):
        out[f"layer{i}_kernel"], out[f"layer{i}_bias"] = w, b
    return out


def test_num_envs_not_divisible_by_the_devices_fails_before_compiling(tmp_path: Path) -> None:
    proc = python(
        ["train.py", *RUN, "--num-envs", "9", "--out", str(tmp_path / "r")], devices=2, check=False
    )
    assert proc.returncode == 2
    assert "num_envs (9) must be divisible by the number of devices (2)" in proc.stderr
    assert not (tmp_path / "r" / "config.json").exists()


@pytest.mark.slow  # a benchmark's smoke test (4 min on a slow 2-core host)
def test_bench_scaling_runs_at_tiny_sizes() -> None:
    proc = python(["-m", "jaxnav.bench", "scaling", "--quick"], devices=None)
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    assert doc["bench"] == "scaling" and doc["forced_host_devices"]
    assert sorted(doc["results"]) == ["1", "2"]
    for d, entries in doc["results"].items():
        entry = entries["8"]
        assert entry["devices"] == int(d) and entry["robots_per_device"] == 8 // int(d)
        assert entry["robot_steps_per_s"] > 0 and entry["updates_per_s"] > 0
        assert entry["compiles"] == 1
        assert entry["param_rel_diff_vs_1_device"] <= 1e-6


@pytest.mark.slow
def test_shared_run_folder_is_written_by_process_zero_only(tmp_path: Path) -> None:
    port = free_port()
    out = tmp_path / "shared"
    procs = [
        subprocess.Popen(
            [sys.executable, "train.py", *RUN, "--out", str(out), "--coordinator"]
            + [f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", str(i)],
            cwd=ROOT,
            env=jax_env(None),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for i in range(2)
    ]
    texts = [p.communicate(timeout=600)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], texts[0][-3000:] + texts[1][-3000:]
    assert "written by a lower-numbered process" in texts[1]
    assert "written by a lower-numbered process" not in texts[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["processes"] == 2
    assert not list(out.glob(".jaxnav-process-*"))  # the ownership markers are cleaned up
    assert len((out / "metrics.csv").read_text().split()) == 1 + 2  # written once, not twice
    # Resume: process 0 writes the shared folder's checkpoints, process 1 reads them.
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["50"]
    more = lambda i: ["--resume", str(out), "--total-steps", "600"]  # noqa: E731
    texts = two_processes(more, tmp_path, "shared-resume")
    assert all(f"resumed {out} at iteration 50" in t or "at iteration 50" in t for t in texts)
    assert json.loads((out / "summary.json").read_text())["iterations"] == 75
    assert len((out / "metrics.csv").read_text().split()) == 1 + 3


@pytest.mark.slow
def test_one_device_matches_two_devices_and_another_seed_does_not(
    two_device_run: Path, tmp_path: Path
) -> None:
    python(["train.py", *RUN, "--out", str(tmp_path / "one")], devices=None)
    python(["train.py", *RUN, "--seed", "1", "--out", str(tmp_path / "seed1")], devices=None)
    reference = actor(two_device_run)
    assert max_diff(actor(tmp_path / "one"), reference) <= TOL
    assert max_diff(actor(tmp_path / "seed1"), reference) > 1000 * TOL


@pytest.mark.slow
def test_resume_on_two_devices_is_exact(two_device_run: Path, tmp_path: Path) -> None:
    part = tmp_path / "part"
    periodic = ["--eval-maps", "maps/train_small.yaml", "--eval-every", "25"]
    periodic += ["--periodic-eval-trials", "2"]  # evaluation of the replicated actor mid-run
    python(["train.py", *RUN, *periodic, "--total-steps", "200", "--out", str(part)], devices=2)
    python(["train.py", *RUN, *periodic, "--resume", str(part)], devices=2)
    resumed = json.loads((part / "summary.json").read_text())
    reference = json.loads((two_device_run / "summary.json").read_text())
    assert resumed["iterations"] == 50 and resumed["devices"] == 2
    assert resumed["param_checksum"] == reference["param_checksum"]
    assert len((part / "eval.csv").read_text().split()) == 1 + 2
