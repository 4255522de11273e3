"""Crash safety of `python train.py`: SIGKILL at any moment (before the first checkpoint, right
after one, in the middle of writing one) or SIGINT/SIGTERM, then `--resume`, gives the same
parameters and metrics rows as an uninterrupted run, redoing at most one checkpoint interval.
Also: corrupt checkpoints, incompatible run folders, unwritable folders, too little memory.

The kills are made deterministic with the fault hook of `jaxnav.checkpoint` (`JAXNAV_FAULT`):
the process pauses at a named point, creates a marker file, and the test signals it there.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_train_cli import ROOT, rows

# 60 iterations of 8 robots in chunks of 10, a checkpoint every 20: three checkpoint intervals,
# learning from iteration 8 on (so the parameters really depend on an exact resume).
INTERVAL = 20
FLAGS = ["--preset", "smoke", "--warmup-steps", "64", "--log-every", "10"]
FLAGS += ["--checkpoint-every", str(INTERVAL), "--total-steps", "480", "--eval-trials", "0"]
ITERATIONS = [str(i) for i in range(10, 61, 10)]


def launch(
    run: Path, *flags: str, fault: str | None = None, log: str = "log", bare: bool = False
) -> subprocess.Popen:
    """Start train.py with FLAGS (only `flags` if `bare`) writing `run`; stdout/stderr go to
    files beside the run."""
    env = dict(os.environ)  # with conftest's compilation cache
    env.pop("JAXNAV_FAULT", None)
    if fault:
        env["JAXNAV_FAULT"] = fault
        env["JAXNAV_FAULT_MARKER"] = str(run.parent / f"{log}.paused")
    cmd = [sys.executable, str(ROOT / "train.py"), *([] if bare else FLAGS), *flags]
    if "--resume" not in flags:
        cmd += ["--out", str(run)]
    out = (run.parent / f"{log}.out").open("w")
    err = (run.parent / f"{log}.err").open("w")
    return subprocess.Popen(cmd, cwd=ROOT, stdout=out, stderr=err, env=env)


def output(run: Path, log: str = "log") -> tuple[str, str]:
    return (run.parent / f"{log}.out").read_text(), (run.parent / f"{log}.err").read_text()


def wait_paused(proc: subprocess.Popen, run: Path, log: str = "log", timeout: float = 300):
    """Block until the fault hook's marker file appears (the process is paused there)."""
    marker = run.parent / f"{log}.paused"
    deadline = time.monotonic() + timeout
    while not marker.exists():
        if proc.poll() is not None:
            pytest.fail(f"train.py exited with {proc.returncode}: {output(run, log)[1][-3000:]}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail("train.py never reached the fault point")
        time.sleep(0.1)


def kill(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=60) == -signal.SIGKILL


def finish(proc: subprocess.Popen, run: Path, log: str) -> tuple[str, str]:
    rc = proc.wait(timeout=600)
    out, err = output(run, log)
    assert rc == 0, err[-3000:]
    return out, err


def steps(run: Path) -> list[int]:
    """Finished checkpoint steps in the run folder (names only: nothing is opened)."""
    folder = run / "checkpoints"
    return (
        sorted(int(p.name) for p in folder.iterdir() if p.name.isdigit()) if folder.exists() else []
    )


def resumed_at(out: str, run: Path) -> int:
    """Iteration a resumed train.py started from (0 when it found no checkpoint)."""
    if f"{run} has no checkpoint" in out:
        return 0
    match = re.search(rf"resumed {re.escape(str(run))} at iteration (\d+)", out)
    assert match, out[-2000:]
    return int(match.group(1))


def assert_same_as_reference(run: Path, reference: dict) -> None:
    summary = json.loads((run / "summary.json").read_text())
    assert summary["param_checksum"] == reference["checksum"]
    metrics = rows(run / "metrics.csv")
    assert [r[0] for r in metrics[1:]] == ITERATIONS  # no row missing or repeated
    assert metrics == reference["metrics"]
    assert [r[0] for r in rows(run / "timing.csv")[1:]] == ITERATIONS


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict:
    """One uninterrupted run with FLAGS: its checksum, metrics rows and folder."""
    run = tmp_path_factory.mktemp("reference") / "run"
    out, _ = finish(launch(run), run, "log")
    assert "resumed" not in out
    assert [r[0] for r in rows(run / "metrics.csv")[1:]] == ITERATIONS
    assert steps(run) == [20, 40, 60]
    return {
        "checksum": json.loads((run / "summary.json").read_text())["param_checksum"],
        "metrics": rows(run / "metrics.csv"),
        "run": run,
    }


def test_sigkill_while_a_checkpoint_is_written(reference, tmp_path: Path) -> None:
    run = tmp_path / "run"
    proc = launch(run, fault="pause-in-checkpoint-write:40")
    wait_paused(proc, run)
    # Paused inside orbax's write: every item of step 40 is in its tmp folder, none renamed.
    (unfinished,) = (run / "checkpoints").glob("40.orbax-checkpoint-tmp*")
    assert (unfinished / "state").exists() or any(unfinished.glob("state*"))
    assert steps(run) == [20]
    kill(proc)

    out, err = finish(launch(run, "--resume", str(run), log="resume"), run, "resume")
    assert "unfinished checkpoint write" in err and str(unfinished) in err
    assert not unfinished.exists()
    assert 40 - resumed_at(out, run) <= INTERVAL
    assert_same_as_reference(run, reference)
    assert steps(run) == [20, 40, 60]


@pytest.mark.parametrize(
    "sig",
    [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.slow)],
    ids=lambda s: signal.Signals(s).name,
)
def test_signal_checkpoints_exits_and_resumes_exactly(reference, tmp_path: Path, sig) -> None:
    run = tmp_path / "run"
    proc = launch(run, fault="pause-after-chunk:30")  # 30: between two scheduled checkpoints
    wait_paused(proc, run)
    proc.send_signal(sig)
    assert proc.wait(timeout=120) == 128 + sig
    _, err = output(run)
    name = signal.Signals(sig).name
    assert f"stopped by {name} at iteration 30" in err
    assert str(run / "checkpoints" / "30") in err
    assert steps(run) == [20, 30]
    assert [r[0] for r in rows(run / "metrics.csv")[1:]] == ITERATIONS[:3]

    # The printed command resumes the run.
    command = shlex.split(err.split("Resume with:")[1].strip().splitlines()[0])
    assert command[:2] == ["python", "train.py"] and command[-2:] == ["--resume", str(run)]
    resume = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *command[2:]],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env=dict(os.environ),
    )
    assert resume.returncode == 0, resume.stderr[-3000:]
    assert resumed_at(resume.stdout, run) == 30  # nothing redone
    assert_same_as_reference(run, reference)


@pytest.mark.slow
def test_sigkill_before_the_first_checkpoint(reference, tmp_path: Path) -> None:
    run = tmp_path / "run"
    proc = launch(run, fault="pause-after-chunk:10")
    wait_paused(proc, run)
    assert steps(run) == [] and len(rows(run / "metrics.csv")) == 2  # a row, no checkpoint
    kill(proc)

    out, _ = finish(launch(run, "--resume", str(run), log="resume"), run, "resume")
    assert resumed_at(out, run) == 0
    assert_same_as_reference(run, reference)


def test_sigkill_right_after_a_checkpoint_resumes_from_the_folder_alone(
    reference, tmp_path: Path
) -> None:
    """A run trained with non-default flags carries them in its config.json: `--resume RUN`
    alone finishes it exactly."""
    run = tmp_path / "run"
    proc = launch(run, fault="pause-after-chunk:20")  # paused just after checkpoint 20 is done
    wait_paused(proc, run)
    assert steps(run) == [20] and not list((run / "checkpoints").glob("*tmp*"))
    kill(proc)

    out, _ = finish(launch(run, "--resume", str(run), log="resume", bare=True), run, "resume")
    assert resumed_at(out, run) == 20
    assert_same_as_reference(run, reference)


# In-process checks (main() returns before training): corrupt or incompatible run folders,
# folders that cannot be written, runs too big for the machine.


def copy_of(reference: dict, tmp_path: Path) -> Path:
    run = tmp_path / "copy"
    shutil.copytree(reference["run"], run)
    return run


def test_corrupt_newest_checkpoint_is_named_and_the_previous_one_used(
    reference, tmp_path: Path, capsys
) -> None:
    from jaxnav.cli.train import main

    run = copy_of(reference, tmp_path)
    (run / "summary.json").unlink()
    data = [p for p in (run / "checkpoints" / "60" / "state").rglob("*") if p.is_file()]
    victim = max(data, key=lambda p: p.stat().st_size)
    flipped = bytearray(victim.read_bytes())
    flipped[len(flipped) // 2] ^= 0x04  # one bit
    victim.write_bytes(bytes(flipped))

    # In a subprocess, as the reference ran (the tests' subprocesses share XLA flags).
    out, err = finish(launch(run, "--resume", str(run), log="resume"), run, "resume")
    assert f"skipped unusable checkpoint {run / 'checkpoints' / '60'}" in err
    assert resumed_at(out, run) == 40
    assert_same_as_reference(run, reference)

    # Every checkpoint damaged: refused, naming them.
    for step in steps(run):
        (run / "checkpoints" / str(step) / "manifest" / "metadata").write_text("{")
    assert main([*FLAGS, "--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert "no usable checkpoint" in err and str(run / "checkpoints" / "20") in err


@pytest.mark.parametrize(
    "edit, flags, message",
    [
        (lambda c: c.update(jaxnav_version="0.0.1"), [], "jaxnav_version (run 0.0.1, now"),
        (lambda c: c.update(run_format=99), [], "run_format (run 99, now 1)"),
        (None, ["--hidden", "16", "16"], "agent.hidden (run [32, 32], now [16, 16])"),
        (None, ["--algo", "td3"], "agent.algo (run sac, now td3)"),
        (None, ["--seed", "3"], "seed (run 0, now 3)"),
        (None, ["--env.max-steps", "7"], "env.max_steps (run 500, now 7)"),
        (None, ["--agent.critic-lr", "1e-4"], "agent.critic_lr (run 0.0003, now 0.0001)"),
        (None, ["--log-every", "20"], "run.log_every (run 10, now 20)"),
        (None, ["--total-steps", "240"], "total_steps (run 480, now 240: the budget may only"),
    ],
    ids=["version", "format", "hidden", "algo", "seed", "env", "agent", "run", "budget"],
)
def test_resume_refuses_an_incompatible_run_folder(
    reference, tmp_path: Path, capsys, edit, flags, message
) -> None:
    from jaxnav.cli.train import main

    run = copy_of(reference, tmp_path)
    config = json.loads((run / "config.json").read_text())
    if edit is not None:
        edit(config)
        (run / "config.json").write_text(json.dumps(config))
    before = (run / "config.json").read_text()
    assert main([*FLAGS, *flags, "--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert "cannot resume" in err and message in err, err
    assert (run / "config.json").read_text() == before  # the folder is left as it was


def test_unreadable_config_refuses_resume(reference, tmp_path: Path, capsys) -> None:
    from jaxnav.cli.train import main

    run = copy_of(reference, tmp_path)
    (run / "config.json").write_text('{"train": ')
    assert main([*FLAGS, "--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert "cannot resume" in err and "config.json is unreadable" in err, err


def test_resume_takes_the_settings_of_the_folder_and_a_larger_budget(
    reference, tmp_path: Path
) -> None:
    """Only --total-steps / --total-episodes may be given beside --resume; the rest comes from
    config.json, as it was trained (non-default flags included)."""
    from jaxnav.cli.train import parse

    args = parse(["--resume", str(reference["run"]), "--total-steps", "960"])
    assert args.preset == "smoke" and args.resume == str(reference["run"])
    assert args.train.total_steps == 960 and args.train.warmup_steps == 64
    assert args.run.log_every == 10 and args.run.checkpoint_every == INTERVAL


@pytest.mark.parametrize("where", ["file-in-the-way", "file-as-parent", "read-only-folder"])
def test_unwritable_run_folder_fails_before_compiling(tmp_path: Path, capsys, where) -> None:
    from jaxnav.cli.train import main

    blocker = tmp_path / "blocker"
    if where == "read-only-folder":
        if os.geteuid() == 0:  # a 0o500 folder is still writable for root; /proc is not
            blocker = Path("/proc")
        else:
            blocker.mkdir(mode=0o500)
        run = blocker / "jaxnav-test-run"
    else:
        blocker.write_text("not a folder")
        run = blocker if where == "file-in-the-way" else blocker / "run"
    try:
        assert main(["--preset", "smoke", "--out", str(run)]) == 2
    finally:
        if blocker.is_dir() and blocker != Path("/proc"):
            blocker.chmod(0o700)
    err = capsys.readouterr().err
    assert f"run folder {run} is not writable" in err


@pytest.mark.parametrize(
    "flags, hint",
    [
        (["--num-envs", "64", "--buffer-size", str(10**11)], "smaller --buffer-size"),
        (["--num-envs", str(10**9), "--buffer-size", str(10**9)], "--num-envs"),
    ],
    ids=["buffer", "robots"],
)
def test_a_run_too_big_for_memory_is_refused_before_allocating(
    tmp_path: Path, capsys, flags, hint
) -> None:
    from jaxnav.cli.train import main

    run = tmp_path / "run"
    assert main(["--preset", "smoke", *flags, "--out", str(run)]) == 2
    err = capsys.readouterr().err
    assert "not enough memory" in err and hint in err and "B" in err, err
    assert not (run / "config.json").exists()


def test_a_buffer_beyond_the_index_range_is_a_usage_error(tmp_path: Path, capsys) -> None:
    from jaxnav.cli.train import main

    assert main(["--preset", "smoke", "--buffer-size", str(10**13)]) == 2
    assert "int32 index range" in capsys.readouterr().err


def test_out_and_resume_must_agree(tmp_path: Path, capsys) -> None:
    from jaxnav.cli.train import main

    flags = ["--preset", "smoke", "--out", str(tmp_path / "a"), "--resume", str(tmp_path / "b")]
    assert main(flags) == 2
    assert "name different folders" in capsys.readouterr().err
