"""Run folders across versions and a full disk.

- Old folders: a config.json written before a field existed resumes when this jaxnav's default
  for the field is the value its run used (`jaxnav.run.folder.ADDED_FIELDS`), and is refused
  naming the field and both versions when it is not (synthetic documents; nothing trains).
- A full disk, simulated with RLIMIT_FSIZE in the child process: the run stops with exit 4 and a
  message naming the folder and the bytes a checkpoint needs, the previous checkpoint stays
  usable, and `--resume` once there is room ends with the parameters of an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from test_train_cli import ROOT, rows

from jaxnav.config import PRESETS, ConfigError, RunConfig, TrainConfig, config_to_dict
from jaxnav.run import folder
from jaxnav.run.folder import AddedField, read_config

# --------------------------------------------------------------------------- old run folders

FORMAT_1_FIELDS = {
    "train.env",
    *(
        f"train.env.{name}"
        for name in (
            "radius control_dt max_substep_dt v_max w_max num_beams fov_deg max_range "
            "range_noise beam_group lidar_schedule goal_radius max_steps spawn_margin "
            "min_goal_distance knowledge_cell map_schedule map_switch_episodes reward "
            "reward_constants step_chunk exact_final_obs max_accel_v max_accel_w "
            "latency_substeps range_noise_std beam_dropout"
        ).split()
    ),
    *(
        f"train.env.reward_constants.{name}"
        for name in (
            "r_arrive r_collision r_timeout front_start front_end c_v c_omega c_obstacle "
            "obstacle_margin c_d r_cpo r_av r_lv w_turn v_low_frac extra"
        ).split()
    ),
    "train.agent",
    *(
        f"train.agent.{name}"
        for name in (
            "algo hidden actor_lr critic_lr alpha_lr batch_size gamma tau init_temperature "
            "target_entropy log_std_min log_std_max exploration_noise policy_noise noise_clip "
            "policy_delay"
        ).split()
    ),
    *(
        f"train.{name}"
        for name in (
            "maps num_envs updates_per_iter buffer_size warmup_steps total_steps "
            "total_episodes delayed_reward delayed_horizon seed"
        ).split()
    ),
    # The run section came as a whole (ADDED_FIELDS: "run"), with these fields.
    *(
        f"run.{name}"
        for name in (
            "out log_every checkpoint_every keep_checkpoints light_checkpoints eval_maps "
            "eval_every periodic_eval_trials eval_trials"
        ).split()
    ),
}
"""Every config field a run folder of format 1 records (as of the ADDED_FIELDS table)."""


def field_paths(cls: type, prefix: str) -> set[str]:
    out = set()
    for f in dataclasses.fields(cls):
        out.add(f"{prefix}.{f.name}")
        sub = folder._section_class(cls, f.name)
        if sub is not None:
            out |= field_paths(sub, f"{prefix}.{f.name}")
    return out


def test_every_field_added_since_format_1_is_in_the_table() -> None:
    """A new config field needs an ADDED_FIELDS entry saying what folders without it used."""
    now = field_paths(TrainConfig, "train") | field_paths(RunConfig, "run")
    listed = {entry.path for entry in folder.ADDED_FIELDS}
    assert now - FORMAT_1_FIELDS <= listed, (
        f"fields added since run format 1 without an ADDED_FIELDS entry: "
        f"{sorted(now - FORMAT_1_FIELDS - listed)} (add one with the value that reproduces "
        "folders written without the field, then add the field here)"
    )
    for entry in folder.ADDED_FIELDS:
        for preset in PRESETS:
            if entry.path == "run" and preset not in folder.PRESETS_BEFORE_RUN_SECTION:
                continue  # a preset added later always wrote a run section
            doc = {"preset": preset}
            assert entry.old_value(doc) == folder.current_default(entry.path, doc), (
                f"{entry.path}: this jaxnav's default changed the run of preset {preset}'s old "
                "folders; such folders are now refused"
            )


def write_doc(run: Path, *, preset: str = "smoke", drop: tuple[str, ...] = (), **extra) -> Path:
    """A run folder whose config.json is `config_document`'s content for the preset, without
    the dotted fields in `drop`, with provenance of jaxnav 0.1.0 at commit 0123456789abcdef."""
    doc = {
        "train": config_to_dict(PRESETS[preset].train),
        "run": config_to_dict(PRESETS[preset].run.replace(out=str(run))),
        "preset": preset,
        "fidelity": "default",
        "run_format": 1,
        "jaxnav_version": "0.1.0",
        "commit": "0123456789abcdef",
        **extra,
    }
    for path in drop:
        *parents, name = path.split(".")
        section = doc
        for parent in parents:
            section = section[parent]
        del section[name]
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.json").write_text(json.dumps(doc))
    return run


def test_a_complete_document_reads_back_its_configs(tmp_path: Path) -> None:
    saved = read_config(write_doc(tmp_path / "run"))
    assert saved.train == PRESETS["smoke"].train
    assert saved.run == PRESETS["smoke"].run.replace(out=str(tmp_path / "run"))
    assert saved.filled == ()


def test_a_folder_from_before_the_run_section_gets_its_presets_run_options(tmp_path: Path) -> None:
    for preset in folder.PRESETS_BEFORE_RUN_SECTION:
        run = write_doc(tmp_path / preset, preset=preset, drop=("run", "fidelity"))
        saved = read_config(run)
        assert saved.run == PRESETS[preset].run.replace(out=str(run))
        assert saved.fidelity == "default"
        assert saved.filled == ("run", "fidelity")


def test_a_missing_field_whose_default_keeps_the_run_is_filled(tmp_path, monkeypatch) -> None:
    table = (*folder.ADDED_FIELDS, AddedField("train.env.max_steps", 500, "0.1.1"))
    monkeypatch.setattr(folder, "ADDED_FIELDS", table)
    saved = read_config(write_doc(tmp_path / "run", drop=("train.env.max_steps",)))
    assert saved.train.env.max_steps == 500
    assert saved.filled == ("train.env.max_steps",)


def test_a_missing_field_whose_default_changes_the_run_is_refused(tmp_path, monkeypatch) -> None:
    table = (*folder.ADDED_FIELDS, AddedField("train.env.max_steps", 400, "0.1.1"))
    monkeypatch.setattr(folder, "ADDED_FIELDS", table)
    monkeypatch.setattr(folder, "jaxnav_version", lambda: "0.1.1")
    monkeypatch.setattr(folder, "git_commit", lambda: "fedcba9876543210")
    with pytest.raises(ConfigError) as err:
        read_config(write_doc(tmp_path / "run", drop=("train.env.max_steps",)))
    assert str(err.value) == (
        "config.json has no field train.env.max_steps (written by jaxnav 0.1.0 at commit "
        "0123456789ab, run format 1); this jaxnav (0.1.1 at commit fedcba987654) would default "
        'it to 500, which changes the run; add "max_steps": 400 to config.json\'s train.env '
        "section to keep the old behaviour"
    )


def test_a_nested_section_and_the_run_section_are_named_when_they_differ(
    tmp_path, monkeypatch
) -> None:
    before = {k: dict(v) for k, v in folder._RUN_OPTIONS_BEFORE_RUN_SECTION.items()}
    before["smoke"]["log_every"] = 10  # as if the smoke preset's chunk had been 10 back then
    monkeypatch.setattr(folder, "_RUN_OPTIONS_BEFORE_RUN_SECTION", before)
    with pytest.raises(ConfigError) as err:
        read_config(write_doc(tmp_path / "run", drop=("run",)))
    message = str(err.value)
    assert message.startswith("config.json has no field run (written by jaxnav 0.1.0")
    assert '"log_every": 50' in message and "which changes the run" in message
    assert 'add "run": {"log_every": 10, ' in message and message.endswith(
        "to config.json to keep the old behaviour"
    )


def test_a_missing_field_the_table_does_not_know_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as err:
        read_config(write_doc(tmp_path / "run", drop=("train.agent.gamma", "train.seed")))
    message = str(err.value)
    for field, default in (("train.agent.gamma", "0.99"), ("train.seed", "0")):
        assert f"config.json has no field {field} (written by jaxnav 0.1.0" in message
        assert f"would default it to {default}" in message
    assert "has no record of the value that reproduces runs without it" in message


def test_resume_of_a_folder_whose_missing_field_changes_the_run_is_refused(
    tmp_path, monkeypatch, capsys
) -> None:
    from jaxnav.cli.train import main

    table = (*folder.ADDED_FIELDS, AddedField("train.env.max_steps", 400, "0.1.1"))
    monkeypatch.setattr(folder, "ADDED_FIELDS", table)
    run = write_doc(tmp_path / "run", drop=("train.env.max_steps",))
    before = (run / "config.json").read_text()
    assert main(["--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert (
        f"train.py: error: cannot resume {run}: config.json has no field train.env.max_steps" in err
    )
    assert "(written by jaxnav 0.1.0" in err and "this jaxnav (" in err
    assert 'add "max_steps": 400' in err
    assert (run / "config.json").read_text() == before


# --------------------------------------------------------------------------- a full disk

FLAGS = ["--preset", "smoke", "--warmup-steps", "64", "--log-every", "10"]
FLAGS += ["--checkpoint-every", "20", "--total-steps", "480", "--eval-trials", "0"]
FILE_LIMIT = 64 * 1024
"""Bytes a file may reach in the "full" child: more than config.json and the logs need, less
than a checkpoint's largest data file (~130-220 kB here)."""


def train(*flags: str, limit: int | None = None) -> subprocess.CompletedProcess:
    """Run train.py; with `limit`, no file it writes may grow past `limit` bytes (EFBIG)."""

    def small_files() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # fail the write instead of killing
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    env = dict(os.environ)  # with conftest's compilation cache
    env.pop("JAXNAV_FAULT", None)
    return subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *flags],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
        preexec_fn=small_files if limit is not None else None,
    )


def steps(run: Path) -> list[str]:
    return sorted(p.name for p in (run / "checkpoints").iterdir())


def test_a_full_disk_stops_the_run_keeps_the_checkpoint_and_resume_is_exact(
    tmp_path: Path,
) -> None:
    whole = tmp_path / "whole"
    done = train(*FLAGS, "--out", str(whole))
    assert done.returncode == 0, done.stderr[-3000:]
    reference = json.loads((whole / "summary.json").read_text())["param_checksum"]

    # The same run stopped right after checkpoint 20 (as a kill there leaves it), then resumed
    # on a disk that is full for anything the size of a checkpoint.
    run = tmp_path / "run"
    shutil.copytree(whole, run)
    for later in ("40", "60"):
        shutil.rmtree(run / "checkpoints" / later)
    (run / "summary.json").unlink()
    full = train("--resume", str(run), limit=FILE_LIMIT)
    assert full.returncode == 4, full.stderr[-3000:]
    message = full.stderr[full.stderr.index("train.py: error: out of disk space") :]
    assert f"in {run} while writing checkpoint {run / 'checkpoints' / '40'}" in message
    assert "(File too large)" in message
    need = int(re.search(r"\(([\d,]+) bytes: replay buffer", message).group(1).replace(",", ""))
    assert need > 5_000_000  # the state: the 20 000-transition buffer and the learner
    assert f"the last finished checkpoint, {run / 'checkpoints' / '20'}, is kept" in message
    assert f"python train.py --resume {run}" in message
    assert steps(run) == ["20"]  # nothing half-written left behind

    # Room again: the resume starts from checkpoint 20 and ends as the uninterrupted run did.
    again = train("--resume", str(run))
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"resumed {run} at iteration 20" in again.stdout
    assert json.loads((run / "summary.json").read_text())["param_checksum"] == reference
    assert rows(run / "metrics.csv") == rows(whole / "metrics.csv")
    assert steps(run) == ["20", "40", "60"]


def test_a_full_disk_while_writing_the_logs_stops_the_run(tmp_path, monkeypatch, capsys) -> None:
    from jaxnav.cli.train import main
    from jaxnav.run.logs import MetricsLog

    append = MetricsLog.append

    def full_at_iteration_30(self, row: dict, wall_s: float) -> None:
        if row["iteration"] == 30:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        append(self, row, wall_s)

    monkeypatch.setattr(MetricsLog, "append", full_at_iteration_30)
    run = tmp_path / "run"
    flags = [*FLAGS[:-4], "--total-steps", "320", "--eval-trials", "0", "--out", str(run)]
    assert main(flags) == 4
    err = capsys.readouterr().err
    assert f"out of disk space in {run} while writing {run / 'metrics.csv'}" in err
    assert "(No space left on device)" in err and " bytes: replay buffer" in err
    assert f"the last finished checkpoint, {run / 'checkpoints' / '20'}, is kept" in err
    assert [r[0] for r in rows(run / "metrics.csv")[1:]] == ["10", "20"]


@pytest.mark.parametrize(
    "error, reason",
    [
        (OSError(errno.ENOSPC, "No space left on device"), "No space left on device"),
        (OSError(errno.EDQUOT, "Disk quota exceeded"), os.strerror(errno.EDQUOT)),
        (
            ValueError(
                "OUT_OF_RANGE: Failed to write 1 bytes to file 16: File too large "
                "[os_error_code='27']"
            ),
            "File too large",
        ),
        (OSError(errno.EACCES, "Permission denied"), None),
        (ValueError("something else"), None),
    ],
    ids=["ENOSPC", "EDQUOT", "tensorstore-EFBIG", "EACCES", "other"],
)
def test_disk_full_reason_recognises_a_write_that_ran_out_of_room(error, reason) -> None:
    from jaxnav.checkpoint import disk_full_reason

    assert disk_full_reason(error) == reason
    try:
        try:
            raise error
        except Exception as inner:
            raise RuntimeError("orbax wrapper") from inner
    except RuntimeError as outer:
        assert disk_full_reason(outer) == reason  # found through the exception chain
