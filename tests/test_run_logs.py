"""What a run tells people as it goes: TensorBoard event files with the numbers of metrics.csv and
eval.csv (read back from the TFRecord file with tensorboardX's own protobuf classes), the lines
around the compile and the final evaluation, the compile time in summary.json, and the line
saying TensorBoard logging is off when tensorboardX is missing."""

from __future__ import annotations

import json
import math
import re
import struct
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from test_train_cli import rows, train

MAPS = "procedural:boxes:size=8:count=2"  # two small maps: boxes_s0, boxes_s1
FLAGS = ["--preset", "smoke", "--warmup-steps", "64", "--log-every", "10"]
FLAGS += ["--checkpoint-every", "20", "--total-steps", "240", "--maps", MAPS]
FLAGS += ["--eval-maps", MAPS, "--eval-every", "10", "--periodic-eval-trials", "3"]
FLAGS += ["--eval-trials", "3"]


def read_events(folder: Path) -> list:
    """Every Event of the TFRecord files in `folder`, CRCs checked."""
    pytest.importorskip("tensorboardX")
    from tensorboardX.proto.event_pb2 import Event
    from tensorboardX.record_writer import masked_crc32c

    events = []
    for path in sorted(folder.glob("events.out.tfevents.*")):
        data, i = path.read_bytes(), 0
        while i < len(data):
            header = data[i : i + 8]
            (length,) = struct.unpack("<Q", header)
            assert struct.unpack("<I", data[i + 8 : i + 12])[0] == masked_crc32c(header)
            body = data[i + 12 : i + 12 + length]
            assert struct.unpack("<I", data[i + 12 + length : i + 16 + length])[0] == (
                masked_crc32c(body)
            )
            events.append(Event.FromString(body))
            i += 16 + length
    return events


def scalars(events: list) -> dict[str, list[tuple[int, float]]]:
    """{tag: [(step, value), ...]} of the scalar summaries, in the order written."""
    out = defaultdict(list)
    for event in events:
        for value in event.summary.value:
            if value.HasField("simple_value"):
                out[value.tag].append((event.step, value.simple_value))
    return dict(out)


@pytest.fixture(scope="module")
def logged_run(tmp_path_factory) -> tuple[Path, str]:
    """A short smoke run on two maps with periodic and final evaluations: (folder, stdout)."""
    run = tmp_path_factory.mktemp("logs") / "run"
    proc = train(*FLAGS, "--out", str(run))
    return run, proc.stdout


def test_the_event_file_holds_the_numbers_of_metrics_csv(logged_run) -> None:
    run, _ = logged_run
    got = scalars(read_events(run / "tb"))
    header, *body = rows(run / "metrics.csv")
    assert len(body) == 3  # 240 transitions of 8 robots, a row every 10 iterations
    want = defaultdict(list)
    for row in body:
        step = int(row[header.index("env_steps")])
        for column, cell in zip(header, row, strict=True):
            if column != "next_map" and math.isfinite(float(cell)):  # next_map: a map's name
                want[column].append((step, float(np.float32(float(cell)))))
    assert {t: v for t, v in got.items() if not t.startswith("eval/")} == dict(want)
    assert set(want) == set(header) - {"next_map"}  # every number, env_steps included
    assert [s for s, _ in got["iteration"]] == [80, 160, 240]

    head, *evals = rows(run / "eval.csv")
    want_eval = defaultdict(list)
    for row in evals:
        for rate in ("success_rate", "collision_rate", "timeout_rate"):
            tag = f"eval/{row[head.index('map')]}/{rate}"
            value = float(np.float32(float(row[head.index(rate)])))
            want_eval[tag].append((int(row[head.index("env_steps")]), value))
    assert {t: v for t, v in got.items() if t.startswith("eval/")} == dict(want_eval)
    assert sorted(want_eval) == [
        f"eval/boxes_s{i}/{rate}"
        for i in (0, 1)
        for rate in ("collision_rate", "success_rate", "timeout_rate")
    ]


def test_progress_lines_for_the_compile_and_the_final_evaluation(logged_run) -> None:
    run, out = logged_run
    lines = out.splitlines()
    assert "TensorBoard logging is off" not in out  # tensorboardX is installed (the tb extra)
    start = lines.index("train.py: compiling the training program (10 iterations per chunk)...")
    compiled = re.fullmatch(r"train\.py: compiled in (\d+\.\d) s", lines[start + 1])
    assert compiled, lines[start : start + 2]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["compile_s"] > 0
    assert abs(summary["compile_s"] - float(compiled.group(1))) <= 0.051
    assert sum("compiling the training program" in line for line in lines) == 1  # once

    evaluation = [line for line in lines if line.startswith("final evaluation: ")]
    assert evaluation[0::2] == [
        "final evaluation: boxes_s0 (1/2), 3 trials...",
        "final evaluation: boxes_s1 (2/2), 3 trials...",
    ]
    for line, stem in zip(evaluation[1::2], ("boxes_s0", "boxes_s1"), strict=True):
        assert re.fullmatch(rf"final evaluation: {stem} done in \d+\.\d s", line), line
    results = next(i for i, line in enumerate(lines) if line.startswith("boxes_s0: success"))
    assert lines.index(evaluation[-1]) < results  # the per-map results follow
    assert sorted(summary["eval"]) == ["boxes_s0", "boxes_s1"]


def test_without_tensorboardx_the_run_says_how_to_turn_it_on(tmp_path, monkeypatch) -> None:
    from jaxnav.run.logs import TensorBoardLog

    monkeypatch.setitem(sys.modules, "tensorboardX", None)  # `import tensorboardX` fails
    said = []
    assert TensorBoardLog.open(tmp_path, say=said.append) is None
    assert said == [
        "train.py: TensorBoard logging is off: tensorboardX is not installed (pip install "
        "'jaxnav[tb]' turns it on; metrics.csv has the same numbers)"
    ]
    assert not (tmp_path / "tb").exists()


def test_a_resumed_logs_wall_clock_carries_on_from_the_kept_rows(tmp_path) -> None:
    """timing.csv counts the seconds of every sitting: after a resume that keeps 2 rows, the
    new rows add their own seconds to the second row's, and the dropped row is gone."""
    from jaxnav.run.logs import MetricsLog

    first = MetricsLog(tmp_path, ["iteration"])
    for it, wall in ((10, 5.0), (20, 9.5), (30, 14.0)):
        first.append({"iteration": it}, wall)
    resumed = MetricsLog(tmp_path, ["iteration"], keep_rows=2)
    resumed.append({"iteration": 30}, 1.25)
    timing = (tmp_path / "timing.csv").read_text().split()
    assert timing == ["iteration,wall_s", "10,5.000", "20,9.500", "30,10.750"]
    assert MetricsLog(tmp_path / "new", ["iteration"]).wall_offset_s == 0.0
