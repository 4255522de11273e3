"""When a process of a multi-process run fails (`jaxnav.distributed.FailureGuard`), on CPU.

Two train.py processes on localhost (one CPU device each, gloo collectives), stopped with the
fault hook of `jaxnav.checkpoint` right after the first checkpoint (iteration 25): a process
killed with SIGKILL, or stopped with SIGSTOP (a collective that hangs), ends the other one within
90 s with exit status 5 and one line naming the lost process, the last good checkpoint and the
commands that resume every process (the native runtime's messages go to RUN/process-I.log, not
the terminal); running those commands ends with the parameters of an uninterrupted run.
Each test starts two or four processes, so all are marked slow.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_distributed import RUN, free_port, jax_env, python

from jaxnav.distributed import LOST_PROCESS
from jaxnav.run.loop import EXIT_CODES

pytestmark = pytest.mark.slow

CKPT = ["--checkpoint-every", "25"]
NATIVE_NOISE = ("Check failure stack trace", "    @     0x", "Traceback", "coordination_service")
"""What the terminal of a process that lost its peer must not show (it goes to the log)."""


def start_pair(tmp_path: Path, name: str, victim: int, *flags: str) -> list[subprocess.Popen]:
    """Processes 0 and 1 of train.py (RUN, a checkpoint every 25 iterations, `--out
    tmp_path/NAME-pI`); `victim` pauses at the fault point after iteration 25 and creates
    tmp_path/NAME.paused. stdout/stderr go to tmp_path/NAME-I.out / .err."""
    port = free_port()
    procs = []
    for i in range(2):
        env = jax_env(None)
        env.pop("JAXNAV_FAULT", None)
        if i == victim:
            env["JAXNAV_FAULT"] = "pause-after-chunk:25"
            env["JAXNAV_FAULT_MARKER"] = str(tmp_path / f"{name}.paused")
        cmd = [sys.executable, "train.py", *RUN, *CKPT, "--out", str(tmp_path / f"{name}-p{i}")]
        cmd += ["--coordinator", f"127.0.0.1:{port}", "--num-processes", "2"]
        cmd += ["--process-id", str(i), *flags]
        out = (tmp_path / f"{name}-{i}.out").open("w")
        err = (tmp_path / f"{name}-{i}.err").open("w")
        procs.append(
            subprocess.Popen(cmd, env=env, cwd=Path(__file__).parent.parent, stdout=out, stderr=err)
        )
    return procs


def wait_marker(tmp_path: Path, name: str, procs: list[subprocess.Popen]) -> None:
    marker = tmp_path / f"{name}.paused"
    deadline = time.monotonic() + 400
    while not marker.exists():
        if any(p.poll() is not None for p in procs) or time.monotonic() > deadline:
            for p in procs:
                p.kill()
            errs = [(tmp_path / f"{name}-{i}.err").read_text()[-3000:] for i in range(2)]
            pytest.fail(
                f"no pause at iteration 25: {[p.poll() for p in procs]}\n" + "\n".join(errs)
            )
        time.sleep(0.1)


def survivor_ends(proc: subprocess.Popen, others: list[subprocess.Popen]) -> float:
    """Seconds until `proc` exits (at most 90); kills `others` afterwards."""
    start = time.monotonic()
    try:
        proc.wait(timeout=90)
    finally:
        for p in [proc, *others]:
            if p.poll() is None:
                p.kill()
                p.wait()
    return time.monotonic() - start


def the_line(err: str) -> str:
    """The one failure line of a survivor's stderr (asserted to be alone and clean)."""
    lines = [ln for ln in err.splitlines() if "train.py: error:" in ln]
    assert len(lines) == 1, err[-4000:]
    for noise in NATIVE_NOISE:
        assert noise not in err, err[-4000:]
    return lines[0]


def resume_commands(line: str) -> list[list[str]]:
    """The per-process commands of the line, as argument lists."""
    parts = re.split(r"; \(process \d+\) |: \(process 0\) ", line.split("processes again")[1])
    return [shlex.split(p) for p in parts[1:]]


def test_lost_process_ends_the_other_with_one_line_and_the_run_resumes_exactly(
    tmp_path: Path,
) -> None:
    procs = start_pair(tmp_path, "kill", victim=1)
    wait_marker(tmp_path, "kill", procs)
    procs[1].send_signal(signal.SIGKILL)
    took = survivor_ends(procs[0], procs[1:])
    err = (tmp_path / "kill-0.err").read_text()
    sys.stderr.write(
        f"process 0's stderr (exit {procs[0].returncode} {took:.1f} s after the kill):\n{err}\n"
    )
    assert procs[0].returncode == LOST_PROCESS and LOST_PROCESS in EXIT_CODES, err[-4000:]
    assert took < 90
    line = the_line(err)
    assert "lost process 1" in line
    assert f"last good checkpoint: {tmp_path / 'kill-p0' / 'checkpoints' / '25'}" in line
    assert (tmp_path / "kill-p0" / "process-0.log").exists()  # the native messages went here
    commands = resume_commands(line)
    assert [c[c.index("--process-id") + 1] for c in commands] == ["0", "1"]
    assert [c[c.index("--resume") + 1] for c in commands] == [
        str(tmp_path / f"kill-p{i}") for i in range(2)
    ]

    # Every process started again with its printed command finishes the run ...
    resumed = [
        subprocess.Popen(
            [sys.executable, *c[1:]],
            cwd=Path(__file__).parent.parent,
            env=jax_env(None),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for c in commands
    ]
    texts = [p.communicate(timeout=600)[0] for p in resumed]
    assert [p.returncode for p in resumed] == [0, 0], "\n".join(t[-3000:] for t in texts)
    assert "resumed" in texts[0] and "at iteration 25" in texts[0], texts[0][-3000:]
    # ... with the parameters of the uninterrupted run (one process on two devices: the same
    # global run, bit-identical as tests/test_distributed.py shows).
    python(["train.py", *RUN, "--out", str(tmp_path / "whole")], devices=2)
    whole = json.loads((tmp_path / "whole" / "summary.json").read_text())
    for i in range(2):
        summary = json.loads((tmp_path / f"kill-p{i}" / "summary.json").read_text())
        assert summary["iterations"] == 50 and summary["processes"] == 2
        assert summary["param_checksum"] == whole["param_checksum"]


def test_lost_coordinator_ends_the_other_process_with_one_line(tmp_path: Path) -> None:
    """Process 1 pauses outside any collective, so it learns of process 0's death from the
    coordination service (whose abort FailureGuard turns into the line), not from a collective."""
    procs = start_pair(tmp_path, "coord", victim=1)
    wait_marker(tmp_path, "coord", procs)
    procs[0].send_signal(signal.SIGKILL)
    took = survivor_ends(procs[1], procs[:1])
    err = (tmp_path / "coord-1.err").read_text()
    assert procs[1].returncode == LOST_PROCESS, err[-4000:]
    assert took < 90
    line = the_line(err)
    assert "lost process 0" in line
    assert f"last good checkpoint: {tmp_path / 'coord-p0' / 'checkpoints' / '25'}" in line
    assert len(resume_commands(line)) == 2


def test_hung_collective_ends_the_other_process_after_the_timeout(tmp_path: Path) -> None:
    procs = start_pair(tmp_path, "stop", 1, "--collective-timeout-s", "5")
    wait_marker(tmp_path, "stop", procs)
    procs[1].send_signal(signal.SIGSTOP)  # alive (its connections open) but never answering
    took = survivor_ends(procs[0], procs[1:])  # then SIGKILL for the stopped one
    err = (tmp_path / "stop-0.err").read_text()
    assert procs[0].returncode == LOST_PROCESS, err[-4000:]
    assert took < 60  # the 5 s timeout, long before the coordination service's heartbeats
    line = the_line(err)
    assert "collective timeout of 5 s" in line and "a peer process" in line
    assert "--collective-timeout-s 5" in line  # repeated in the resume commands
    assert os.path.exists(tmp_path / "stop-p0" / "checkpoints" / "25")
