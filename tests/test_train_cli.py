"""`python train.py`: a smoke run writes the run folder; resume is exact; bad flags fail fast."""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from jaxnav.policy_numpy import NumpyPolicy

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ["--preset", "smoke", "--log-every", "50", "--checkpoint-every", "50"]
FINAL_EVAL = ["--eval-trials", "15"]
NO_FINAL_EVAL = ["--eval-trials", "0"]  # for tests about training, not the final evaluation
PERIODIC = ["--eval-maps", "maps/train_small.yaml", "--eval-every", "100"]
PERIODIC += ["--periodic-eval-trials", "5"]


def train(*flags: str, check: bool = True) -> subprocess.CompletedProcess:
    env = dict(os.environ)  # with conftest's compilation cache
    proc = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *flags],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
        env=env,
    )
    if check:
        assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def rows(path: Path) -> list[list[str]]:
    with path.open() as f:
        return list(csv.reader(f))


def test_smoke_run_writes_the_run_folder_and_resume_and_rerun_are_exact(tmp_path: Path) -> None:
    whole, part = tmp_path / "whole", tmp_path / "part"
    train(*SMOKE, *FINAL_EVAL, *PERIODIC, "--total-steps", "1600", "--out", str(whole))
    for name in (
        "config.json",
        "metrics.csv",
        "timing.csv",
        "actor.npz",
        "summary.json",
        "learning_curve.png",
    ):
        assert (whole / name).is_file(), name
    summary = json.loads((whole / "summary.json").read_text())
    record = summary["eval"]["train_small"]
    assert record["trials"] == 15
    assert (
        record["successes"]
        + round(record["collision_rate"] * 15)
        + round(record["timeout_rate"] * 15)
        == 15
    )
    assert summary["devices"] >= 1 and summary["processes"] == 1
    # Episodes per map: summed from metrics.csv's per-chunk columns, equal to the run's count.
    assert summary["episodes_per_map"] == {"train_small": summary["episodes"]}
    header, *body = rows(whole / "metrics.csv")
    per_chunk = [int(r[header.index("episodes_train_small")]) for r in body]
    assert per_chunk == [int(r[header.index("chunk_episodes")]) for r in body]
    config = json.loads((whole / "config.json").read_text())
    assert config["seed"] == 0 and config["train"]["num_envs"] == 8 and config["devices"]
    policy = NumpyPolicy.load(whole / "actor.npz")
    assert policy([0.5] * 61).shape == (2,)

    # Half the budget, then resume with the full budget: same parameters, same metrics rows.
    train(*SMOKE, *FINAL_EVAL, *PERIODIC, "--total-steps", "800", "--out", str(part))
    assert len(rows(part / "metrics.csv")) == 1 + 2
    train(*SMOKE, *FINAL_EVAL, *PERIODIC, "--total-steps", "1600", "--resume", str(part))
    resumed = json.loads((part / "summary.json").read_text())
    assert resumed["param_checksum"] == summary["param_checksum"]
    assert rows(part / "metrics.csv") == rows(whole / "metrics.csv")
    assert len(rows(whole / "metrics.csv")) == 1 + 4
    assert rows(part / "eval.csv") == rows(whole / "eval.csv")
    assert [r[0] for r in rows(whole / "eval.csv")[1:]] == ["100", "200"]
    # Reproducibility (CPU): the same seed, run in two processes (one of them stopped halfway and
    # resumed), writes a byte-identical metrics.csv and ends with the same parameters (above).
    assert (part / "metrics.csv").read_bytes() == (whole / "metrics.csv").read_bytes()


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--reward", "nope"], "--env.reward 'nope'"),
        (["--env.reward-constants.c-d", "3"], "reward 'ours' has no constant 'c_d'"),
        (["--preset", "nope"], "--preset 'nope'"),
        (["--batch-size", "5000", "--buffer-size", "1000"], "batch_size"),
        (["--num-envs", "0"], "num_envs"),
        (["--maps", "maps/missing.yaml"], "maps/missing.yaml: field 'file'"),
        (["--maps", "procedural:nope"], "procedural:nope"),
        (["--fidelity", "nope"], "--fidelity 'nope'"),
        (["--total-steps", "0", "--total-episodes", "0"], "--total-steps or --total-episodes"),
        (["--delayed-horizon", "0"], "delayed_horizon must be an int >= 1"),
    ],
)
def test_bad_flags_fail_before_compiling(tmp_path: Path, flags, message: str) -> None:
    proc = train("--preset", "smoke", *flags, "--out", str(tmp_path / "r"), check=False)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    "flags, horizon",
    [
        ([], 3),  # the default preset's choice (README "Training results")
        (["--delayed-horizon", "10"], 10),
        (["--preset", "paper"], 10),  # §7
        (["--preset", "smoke", "--delayed-horizon", "3"], 3),
    ],
)
def test_delayed_horizon_comes_from_the_flag_or_the_preset(flags, horizon: int) -> None:
    from jaxnav.cli.train import parse

    assert parse(flags).train.delayed_horizon == horizon


def test_every_setting_is_a_flag_that_reaches_config_json(tmp_path: Path) -> None:
    """Nested env / agent / reward flags land in the run folder's config.json."""
    run = tmp_path / "run"
    train(
        "--preset",
        "smoke",
        "--env.max-range",
        "10",
        "--agent.critic-lr",
        "1e-4",
        "--agent.gamma",
        "0.95",
        "--env.reward-constants.r-arrive",
        "120",
        "--total-steps",
        "80",
        "--warmup-steps",
        "80",
        *NO_FINAL_EVAL,
        "--out",
        str(run),
    )
    config = json.loads((run / "config.json").read_text())
    env, agent = config["train"]["env"], config["train"]["agent"]
    assert env["max_range"] == 10.0 and agent["critic_lr"] == 1e-4 and agent["gamma"] == 0.95
    assert env["reward_constants"]["r_arrive"] == 120.0
    assert config["preset"] == "smoke" and config["run"]["eval_trials"] == 0


def test_help_shows_the_chosen_presets_values_and_no_measurements() -> None:
    from jaxnav.cli.train import parse

    for preset, num_envs in (("smoke", 8), ("default", 32), ("paper", 64)):
        proc = train("--preset", preset, "--help")
        text = " ".join(proc.stdout.replace("│", " ").split())  # without tyro's box lines
        assert f"--num-envs INT Robots stepping in lockstep. (default: {num_envs})" in text
        for flag in (
            "--env.max-range",
            "--agent.critic-lr",
            "--agent.gamma",
            "--agent.tau",
            "--env.reward-constants.r-arrive",
            "--agent.exploration-noise",
            "--env.radius",
            "--resume",
            "--out",
        ):
            assert flag in text, flag
        assert "SPEC" not in text and not re.search(r"\d %|\d%", text), "a measurement in help"
    assert parse(["--preset", "paper"]).train.agent.hidden == (512, 512, 512)


def test_a_broken_map_file_is_named_and_leaves_no_run_folder(tmp_path: Path) -> None:
    broken = tmp_path / "broken.yaml"
    broken.write_text("- just\n- a list\n")
    proc = train(
        "--preset", "smoke", "--maps", str(broken), "--out", str(tmp_path / "r"), check=False
    )
    assert proc.returncode == 2
    assert "broken.yaml" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "r").exists()


def test_non_finite_loss_stops_training_and_keeps_the_last_good_checkpoint(
    tmp_path: Path, capsys
) -> None:
    import jax.numpy as jnp

    from jaxnav import rewards
    from jaxnav.checkpoint import Checkpointer
    from jaxnav.cli.train import main

    rewards.register_reward(
        "nan_for_test",
        lambda inputs, c: jnp.full_like(inputs.distance, jnp.nan),
        timeout_is_terminal=True,
        overwrite=True,
    )
    try:
        run = tmp_path / "nan"
        # Iterations 1-50 are warm-up (no updates, finite) and end in a checkpoint; the first
        # updates then read NaN rewards.
        status = main(
            [*SMOKE, "--reward", "nan_for_test", "--total-steps", "1600", "--out", str(run)]
        )
    finally:
        rewards._REGISTRY.pop("nan_for_test", None)
    assert status == 3
    assert "non-finite" in capsys.readouterr().err
    assert not (run / "summary.json").exists() and not (run / "actor.npz").exists()
    assert Checkpointer(run / "checkpoints").all_steps() == [50]


# three smoke trainings (6 min on a slow 2-core host); test_training's seed-batch test keeps the
# library's contract in the default run
@pytest.mark.slow
def test_num_seeds_trains_a_folder_per_seed_and_resumes_the_batch_exactly(tmp_path: Path) -> None:
    """`--num-seeds 2`: one program, RUN/seed<S>/ complete run folders (config with that seed,
    metrics with a seed column, checkpoints, actor), RUN/summary.json with both; stopping at
    half the budget and resuming the batch gives the uninterrupted run's parameters."""
    whole, part = tmp_path / "whole", tmp_path / "part"
    seeds = [*SMOKE, *NO_FINAL_EVAL, "--seed", "3", "--num-seeds", "2"]
    train(*seeds, "--total-steps", "800", "--out", str(whole))
    summary = json.loads((whole / "summary.json").read_text())
    assert set(summary["seeds"]) == {"3", "4"}
    assert summary["seeds"]["3"]["param_checksum"] != summary["seeds"]["4"]["param_checksum"]
    for seed in (3, 4):
        folder = whole / f"seed{seed}"
        config = json.loads((folder / "config.json").read_text())
        assert config["train"]["seed"] == seed and config["run"]["num_seeds"] == 1
        assert (folder / "actor.npz").is_file() and any((folder / "checkpoints").iterdir())
        header, *body = rows(folder / "metrics.csv")
        assert len(body) == 2 and {r[header.index("seed")] for r in body} == {str(seed)}
    batch = json.loads((whole / "config.json").read_text())
    assert batch["run"]["num_seeds"] == 2 and batch["train"]["seed"] == 3

    train(*seeds, "--total-steps", "400", "--out", str(part))
    train("--resume", str(part), "--total-steps", "800")
    resumed = json.loads((part / "summary.json").read_text())
    for seed in ("3", "4"):
        assert resumed["seeds"][seed]["param_checksum"] == summary["seeds"][seed]["param_checksum"]
    assert rows(part / "seed4" / "metrics.csv") == rows(whole / "seed4" / "metrics.csv")
