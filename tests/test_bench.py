"""Smoke tests of `python -m jaxnav.bench` (the dispatcher; env, learner, soak, gpu, eval,
parallelism): one
JSON document on stdout with the expected fields and sane values (no timing thresholds: the
machine may be shared). `scaling` is tested in test_distributed.py."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def bench(*argv: str, whole: bool = False) -> dict:
    """`python -m jaxnav.bench ARGV...` in a subprocess (with the tests' quick-compile flags, see
    conftest): the JSON document on its last stdout line (`whole`: stdout is exactly one)."""
    proc = subprocess.run(
        [sys.executable, "-m", "jaxnav.bench", *argv],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout if whole else proc.stdout.strip().splitlines()[-1])


def test_bench_help_lists_every_benchmark_with_one_line(capsys):
    from jaxnav.bench.__main__ import BENCHMARKS, main

    assert main(["--help"]) == 0
    lines = capsys.readouterr().out.splitlines()
    names = {"env", "learner", "eval", "gpu", "parallelism", "parts", "scaling", "seeds", "soak"}
    assert set(BENCHMARKS) == names
    listed = [line.split()[0] for line in lines if line.startswith("  ")]
    assert sorted(listed) == sorted(names)
    assert main(["no-such-bench"]) == 2


@pytest.mark.slow  # a benchmark's smoke test (3 min on a slow 2-core host)
def test_bench_env_quick_prints_json_with_positive_jaxnav_numbers():
    doc = bench("env", "--quick", "--skip-peers", whole=True)

    assert doc["bench"] == "env"
    assert doc["sizes"] == [1, 64]
    assert set(doc["results"]) == {"jaxnav"}  # peers skipped
    for n in doc["sizes"]:
        entry = doc["results"]["jaxnav"][str(n)]
        assert entry["robot_steps_per_s"] > 0
        assert entry["num_robots"] == n
        assert entry["compiles"] == 1  # the timed calls reused the warm-up's compilation
        assert entry["checksum_finite"]
    assert doc["compile_s"] > 0
    assert doc["state_bytes_per_robot"] > 0
    fits = doc["fits_16384_on_60m_in_8GiB"]
    assert fits["num_robots"] == 16384
    assert fits["state_bytes"] > 0 and fits["map_bank_bytes"] > 0
    assert isinstance(fits["fits"], bool)
    assert doc["machine"]["jax"]


def test_bench_env_per_map_mode_times_each_map():
    # One small map, two robots, peers skipped: the per-map document, not the speed.
    argv = ["--maps", "procedural:boxes:size=8", "--sizes", "2", "--steps", "2"]
    doc = bench("env", *argv, "--repeats", "1", "--skip-peers", whole=True)
    assert doc["bench"] == "env" and doc["mode"] == "per-map" and doc["sizes"] == [2]
    (name,) = doc["maps"]
    entry = doc["maps"][name]
    assert entry["size_m"] == [8.0, 8.0]
    assert entry["robot_steps_per_s"]["2"] > 0
    assert entry["jaxnav_over_jaxmarl"] == {"2": None}  # JaxMARL skipped
    assert doc["jaxmarl"] is None


def test_bench_parts_times_every_part_of_the_step(capfd):
    from jaxnav.bench import parts

    # Two cheap parts (the full step's compile would dominate a test).
    argv = ["--maps", "procedural:boxes:size=8", "--robots", "4", "--calls", "1"]
    argv += ["--repeats", "1", "--warm-steps", "0", "--parts", "integrate", "reward"]
    assert parts.main(argv) == 0
    doc = json.loads(capfd.readouterr().out)
    assert doc["bench"] == "parts" and doc["num_robots"] == 4
    (entry,) = doc["maps"]
    assert entry["map"] == "procedural:boxes:size=8" and entry["map_m"] == [8.0, 8.0]
    assert set(entry["parts"]) == {"integrate", "reward"}
    for p in entry["parts"].values():
        assert p["robot_calls_per_s"] > 0 and p["us_per_robot"] > 0
        assert p["share_of_step"] is None  # the step was not timed


@pytest.mark.slow  # two training programs to compile; make_train(num_seeds) is tested in
# test_training.py and train.py --num-seeds in test_train_cli.py
def test_bench_seeds_times_the_batch_against_one_seed_after_another(capfd):
    from jaxnav.bench import seeds

    argv = ["--preset", "smoke", "--num-seeds", "2", "--num-envs", "4", "--iterations", "2"]
    assert seeds.main([*argv, "--repeats", "1", "--warmup-steps", "64"]) == 0
    doc = json.loads(capfd.readouterr().out)
    assert doc["bench"] == "seeds" and doc["num_seeds"] == 2 and doc["num_envs_per_seed"] == 4
    assert set(doc["results"]) == {"batched", "sequential"}
    for side in doc["results"].values():
        assert side["best_s"] > 0 and side["transitions_per_s"] > 0
    assert doc["speedup"] == pytest.approx(
        doc["results"]["sequential"]["best_s"] / doc["results"]["batched"]["best_s"]
    )


def test_sac_update_flop_count_matches_hand_count():
    """Paper networks at B = 256: 2 B (3 A + A_i' + 10 C + 2 C_i') with A = 61*512 + 2*512^2 +
    512*4, A_i' = A - 61*512, C = 63*512 + 2*512^2 + 512, C_i' = C - 63*512."""
    from jaxnav.bench.learner import sac_update_flops

    a, c = 61 * 512 + 2 * 512**2 + 512 * 4, 63 * 512 + 2 * 512**2 + 512
    hand = 2 * 256 * (3 * a + (a - 61 * 512) + 10 * c + 2 * (c - 63 * 512))
    count = sac_update_flops(256, 61, (512, 512, 512))
    assert count["total"] == hand == 4_515_430_400
    assert sum(count["passes"].values()) == count["total"]


def test_bench_learner_quick_prints_json_with_headline_keys():
    """Tiny networks, one batch size, no torch: the last stdout line is the JSON document."""
    doc = bench("learner", "--quick", "--skip-peers", "--batches", "1024", "--hidden", "16")

    assert doc["bench"] == "learner"
    assert doc["batches"] == [1024]
    entry = doc["results"]["jaxnav"]["1024"]
    assert entry["updates_per_s"] > 0 and entry["gflop_per_s"] > 0
    assert entry["compiles"] == 1 and entry["checksum_finite"]
    assert entry["updates_done"] == doc["updates_per_call"]["1024"] * (1 + doc["repeats"])
    assert doc["results"]["matmul"]["1024"]["gflop_per_s"] > 0
    assert doc["fraction_of_peak_1024"] > 0
    assert doc["paired_ratios"]["fraction_of_peak_1024"] > 0
    for key in ("fraction_of_peak_256", "speedup_vs_torch_256", "speedup_vs_torch_1024"):
        assert key in doc and doc[key] is None and doc[f"{key}_reason"]  # not run: says why
    assert doc["results"]["torch"]["1024"]["updates_per_s"] is None
    assert set(doc["meets_targets"]) == {"fraction_of_peak_1024", "speedup_vs_torch_256"}


def test_bench_soak_over_every_bundled_map_counts_no_violation(capfd):
    """`python -m jaxnav.bench soak`, tiny: every bundled map gets episodes, nothing is counted."""
    from jaxnav.bench import soak

    argv = ["--robots", "32", "--robot-steps", "8192", "--switch-every", "1", "--no-progress"]
    assert soak.main(argv) == 0  # 1 on any violation
    doc = json.loads(capfd.readouterr().out.strip().splitlines()[-1])  # fd-level stdout
    assert doc["bench"] == "soak" and doc["ok"] and doc["finite_final_state"]
    assert doc["robot_steps"] == 8192 and doc["steps_per_robot"] == 256
    assert set(doc["violations"]) == set(soak.VIOLATIONS)
    assert not any(doc["violations"].values())
    stems = sorted(p.stem for p in soak.bundled_maps())
    assert len(stems) == 8 and sorted(doc["maps"]) == stems
    assert all(doc["episodes_per_map"][s] > 0 for s in stems), doc["episodes_per_map"]
    assert sum(doc["episodes"].values()) == sum(doc["episodes_per_map"].values())


def test_soak_violations_detects_each_broken_invariant():
    """The soak's counters are not vacuous: a NaN, an out-of-range beam, a robot outside its map
    and a robot inside a wall are each counted."""
    import jax
    import jax.numpy as jnp

    from jaxnav import make_env
    from jaxnav.bench.soak import VIOLATIONS, violations
    from jaxnav.config import EnvConfig

    env, params = make_env([str(REPO / "maps" / "train_small.yaml")], EnvConfig())
    # Jitted: an eager vmapped reset compiles each of its operations (about a minute).
    obs, state = jax.jit(env.batch_reset, static_argnums=2)(jax.random.PRNGKey(0), params, 4)
    info = {"final_obs": obs, "gain": jnp.zeros(4), "distance": jnp.ones(4)}
    reward = jnp.zeros(4)

    count = jax.jit(lambda *args: violations(env, *args))

    def counts(obs=obs, state=state, reward=reward):
        found = count(params, state, obs, reward, info).tolist()
        return dict(zip(VIOLATIONS, found, strict=True))

    assert counts() == dict.fromkeys(VIOLATIONS, 0)
    assert counts(reward=reward.at[1].set(jnp.nan))["nonfinite"] == 1
    assert counts(obs=obs.at[2, -1].set(1.5))["obs_out_of_range"] == 1
    outside = state.replace(pose=state.pose.at[0, 0].set(-5.0))
    assert counts(state=outside)["outside_map"] == 1
    # The map's border is wall: a robot centred on the lower-left corner cell overlaps it.
    origin = params.bank.origin[0]
    in_wall = state.replace(pose=state.pose.at[3, :2].set(origin + 0.01))
    assert counts(state=in_wall)["overlapping"] == 1


def test_bench_gpu_tiny_runs_both_parts():
    """`python -m jaxnav.bench gpu --tiny`: the accelerator check at CPU sizes stays working."""
    doc = bench("gpu", "--tiny", "--sizes", "16", "--train-budget-s", "5", "--eval-trials", "4")
    assert doc["bench"] == "gpu" and doc["tiny"]
    assert list(doc["env"]) == ["16"]
    assert all(e["robot_steps_per_s"] > 0 and e["checksum_finite"] for e in doc["env"].values())
    train = doc["train"]
    assert train["config"]["maps"] == ["train_small", "train_medium", "train_large"]
    assert train["curve"] and train["env_steps"] > 0 and train["losses_finite"]
    point = train["curve"][-1]
    rates = ("success_rate", "collision_rate", "timeout_rate")
    assert sum(point[k] for k in rates) == pytest.approx(1)
    assert train["reached"] == (train["time_to_target_s"] is not None)
    assert train["best"]["success_rate"] == max(p["success_rate"] for p in train["curve"])


def test_bench_eval_worst_case_runs_every_trial_to_the_timeout():
    """`python -m jaxnav.bench eval`, tiny: the standing-still actor makes every trial time out,
    so the timing is the protocol's worst case."""
    doc = bench("eval", "--trials", "40", "--max-steps", "20", "--hidden", "16", "16")
    assert doc["bench"] == "eval" and doc["map"] == "test_3" and doc["trials"] == 40
    assert doc["all_trials_ran_to_the_timeout"] and doc["timeout_rate"] == 1.0
    assert doc["wall_s"] > 0 and doc["trial_steps_per_s"] > 0
    # Timed with the automatic chunks (two calls of 20 on a CPU) and all at once.
    assert [r["trial_chunk"] for r in doc["runs"]] == [-1, 0]
    assert [r["trials_per_call"] for r in doc["runs"]] == [20, 40]
    assert doc["runs"][0]["timeout_rate"] == doc["runs"][1]["timeout_rate"] == 1.0
    assert doc["speedup_auto_chunks_vs_all_at_once"] > 0


def test_parallelism_keeps_the_presets_replay_ratio_and_resumes_by_file(tmp_path, monkeypatch):
    """`bench parallelism`: the learner rule reproduces the default and gpu presets, each (N,
    seed) trains once (a second call reads its file), and the figure draws what exists. The
    training itself (`gpu.time_to_target`) is exercised by `bench gpu --tiny`."""
    from jaxnav.bench import parallelism as par
    from jaxnav.config import PRESETS

    for preset in ("default", "gpu"):
        cfg = PRESETS[preset].train
        rule = par.learner_for(cfg.num_envs)
        assert rule == (cfg.agent.batch_size, cfg.updates_per_iter), preset
    assert par.learner_for(4096) == (4096, 16) and par.learner_for(8) == (256, 1)
    cfg = par.train_config(4096, seed=2)
    assert cfg.num_envs == 4096 and cfg.seed == 2 and not cfg.total_steps
    assert cfg.buffer_size >= 64 * 4096 and cfg.agent.hidden == (256, 256)

    trained = []

    def fake(cfg, s, target):
        trained.append((cfg.num_envs, cfg.seed))
        curve = [
            {"train_wall_s": 60.0 * k, "success_rate": min(1.0, k * cfg.num_envs / 400)}
            for k in range(1, 4)
        ]
        config = {"num_envs": cfg.num_envs, "updates_per_iter": cfg.updates_per_iter}
        config["batch_size"] = cfg.agent.batch_size
        return {"seed": cfg.seed, "config": config, "curve": curve}

    monkeypatch.setattr(par, "time_to_target", fake)
    argv = ["--robots", "32", "256", "--seeds", "0", "1", "--out", str(tmp_path)]
    doc = par.run(par.build_parser().parse_args(argv))
    assert sorted(trained) == [(32, 0), (32, 1), (256, 0), (256, 1)]
    assert len(doc["runs"]) == 4 and (tmp_path / "default-n256-seed1.json").is_file()
    png = (tmp_path / "parallelism.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    trained.clear()
    doc = par.run(par.build_parser().parse_args([*argv, "--seeds", "0", "1", "2"]))
    assert sorted(trained) == [(32, 2), (256, 2)]  # the finished runs were read back
    assert len(doc["runs"]) == 6
    with pytest.raises(SystemExit, match="default-n32-seed0.json was measured with"):
        par.run(par.build_parser().parse_args([*argv, "--eval-trials", "7"]))  # other protocol
