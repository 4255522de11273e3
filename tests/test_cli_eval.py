"""`python eval.py`: a run folder or an exported actor, EvalRecord JSON, determinism, bad input."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxnav.cli.eval import main
from jaxnav.config import config_to_dict, train_config_from_dict
from jaxnav.run.evaluate import markdown_table

ROOT = Path(__file__).resolve().parent.parent

RECORD_KEYS = {
    "trials",
    "successes",
    "success_rate",
    "collision_rate",
    "timeout_rate",
    "ci",
    "collision_ci",
    "timeout_ci",
    "per_pair",
    "stuck",
    "mean_steps_success",
    "mean_path_length_success",
}
"""DESIGN.md's EvalRecord fields."""
PROVENANCE_KEYS = {
    "commit",
    "jaxnav",
    "versions",
    "device",
    "date",
    "seed",
    "trials",
    "max_steps",
    "fidelity",
    "source",
    "checkpoint",
    "env",
}


def check_record(rec: dict, trials: int, pairs: int) -> None:
    """An EvalRecord as DESIGN.md describes it, with consistent counts."""
    assert RECORD_KEYS <= set(rec)
    assert rec["trials"] == trials
    assert rec["successes"] + rec["collisions"] + rec["timeouts"] == trials
    assert rec["success_rate"] == rec["successes"] / trials
    for key in ("ci", "collision_ci", "timeout_ci"):
        assert set(rec[key]) == {"0.90", "0.95", "0.99"}
        lo90, hi90 = rec[key]["0.90"]
        lo99, hi99 = rec[key]["0.99"]
        assert 0 <= lo99 <= lo90 <= hi90 <= hi99 <= 1
    lo, hi = rec["ci"]["0.95"]
    assert lo <= rec["success_rate"] <= hi
    assert len(rec["per_pair"]) == pairs
    assert sum(p["trials"] for p in rec["per_pair"]) == trials
    assert sum(p["successes"] for p in rec["per_pair"]) == rec["successes"]
    assert 0 <= rec["stuck"] <= rec["timeouts"]
    if rec["successes"]:
        assert rec["mean_steps_success"] >= 1 and rec["mean_path_length_success"] > 0
    else:
        assert rec["mean_steps_success"] is None and rec["mean_path_length_success"] is None


def slam_map(folder: Path) -> Path:
    """A SLAM-style map: 0.03 m cells, unknown (205) outside the walls, a few obstacles."""
    res, n = 0.03, 180  # 5.4 x 5.4 m
    img = np.full((n, n), 205, np.uint8)  # unknown
    img[15:-15, 15:-15] = 0  # wall ring (occupied)
    img[18:-18, 18:-18] = 254  # free interior
    img[70:80, 40:110] = 0  # a bar
    img[120:150, 120:128] = 205  # an unknown blob inside counts as occupied
    img[np.random.default_rng(0).random((n, n)) < 0.001] = 0  # speckle
    pgm = folder / "slam_room.pgm"
    pgm.write_bytes(f"P5\n{n} {n}\n255\n".encode() + img.tobytes())
    yaml = folder / "slam_room.yaml"
    yaml.write_text(
        f"image: slam_room.pgm\nmode: trinary\nresolution: {res}\n"
        "origin: [-2.7, -2.7, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.25\n"
    )
    return yaml


AGENT = dict(hidden=(32, 32), batch_size=16)
"""The untrained actor's settings (small, so everything compiles fast)."""


@pytest.fixture(scope="module")
def actor_params():
    """Fresh (untrained) SAC actor parameters."""
    import jax

    from jaxnav.agents import AgentConfig, make_agent
    from jaxnav.config import EnvConfig

    state = make_agent(AgentConfig(**AGENT)).init(jax.random.PRNGKey(3), EnvConfig().obs_dim)
    return state.actor_params


@pytest.fixture(scope="module")
def actor_npz(tmp_path_factory, actor_params) -> Path:
    """The untrained actor exported to the NumpyPolicy format."""
    from jaxnav.agents import AgentConfig
    from jaxnav.config import EnvConfig
    from jaxnav.export import export_actor

    folder = tmp_path_factory.mktemp("actor")
    return export_actor(actor_params, AgentConfig(**AGENT), EnvConfig(), folder / "actor.npz")


@pytest.fixture(scope="module")
def small_run(tmp_path_factory, actor_params) -> Path:
    """A run folder in train.py's layout (config.json, checkpoints 1 and 2) holding the untrained
    actor, written without training: the rest of the runner is zeros."""
    import jax
    import jax.numpy as jnp

    from jaxnav.agents import AgentConfig
    from jaxnav.checkpoint import Checkpointer
    from jaxnav.config import TrainConfig
    from jaxnav.training import make_train

    cfg = TrainConfig(agent=AgentConfig(**AGENT), num_envs=2, buffer_size=32)
    run = tmp_path_factory.mktemp("runs") / "small"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"train": config_to_dict(cfg)}))
    trainer = make_train(cfg, maps=[ROOT / m for m in cfg.maps])
    like = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    runner = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), like)
    runner = runner.replace(agent=runner.agent.replace(actor_params=actor_params))
    with Checkpointer(run / "checkpoints") as ck:
        for step in (1, 2):
            ck.save(step, runner, {"iteration": step})
    return run


def run_eval(argv: list[str], capsys) -> tuple[int, str, str]:
    status = main([str(a) for a in argv])
    out = capsys.readouterr()
    return status, out.out, out.err


def test_actor_and_run_on_a_slam_map_realistic_with_render_agree_and_repeat(
    tmp_path: Path, actor_npz: Path, small_run: Path, capsys, monkeypatch
) -> None:
    monkeypatch.setattr("jaxnav.run.evaluate.GIF_FRAMES", 8)  # a short animation is enough here
    yaml = slam_map(tmp_path)
    flags = ["--map", yaml, "--trials", 8, "--max-steps", 60, "--fidelity", "realistic"]
    flags += ["--seed", 5, "--render", "--render-trials", 4]
    docs = {}
    for name, source in (
        ("a", ["--actor", actor_npz]),
        ("b", ["--actor", actor_npz]),
        ("run", ["--run", small_run, "--checkpoint", 1]),
    ):
        status, out, err = run_eval([*source, *flags, "--out", tmp_path / f"{name}.json"], capsys)
        assert status == 0, err
        docs[name] = json.loads((tmp_path / f"{name}.json").read_text())
        assert out.splitlines()[0].startswith("| map | trials | success % [95% CI]")
        assert "| slam_room | 8 |" in out
    # Same seed, same records; the run's checkpoint and its exported actor agree exactly.
    assert docs["a"]["maps"] == docs["b"]["maps"] == docs["run"]["maps"]
    rec = docs["a"]["maps"]["slam_room"]
    check_record(rec, trials=8, pairs=15)  # no pairs file: 15 drawn pairs
    prov = docs["a"]["provenance"]
    assert PROVENANCE_KEYS <= set(prov)
    assert prov["fidelity"] == "realistic" and prov["env"]["radius"] == 0.26
    assert prov["env"]["max_accel_v"] == 0.5 and prov["env"]["max_steps"] == 60
    assert prov["source"]["kind"] == "actor" and prov["source"]["hidden"] == [32, 32]
    assert prov["checkpoint"] is None and prov["seed"] == 5
    run_prov = docs["run"]["provenance"]
    assert run_prov["checkpoint"] == 1 and run_prov["source"]["kind"] == "run"
    assert run_prov["source"]["param_checksum"] == prov["source"]["param_checksum"]
    for name in ("a", "run"):
        for suffix in (".png", ".gif"):
            assert (tmp_path / f"{name}_slam_room{suffix}").stat().st_size > 1000
    assert not list(tmp_path.glob(".*.tmp"))  # the atomic writes left nothing behind


def test_run_defaults_to_its_training_maps_newest_checkpoint_and_run_eval_json(
    small_run: Path, actor_params, capsys
) -> None:
    from jaxnav.config import EvalConfig as Args
    from jaxnav.export import actor_layers
    from jaxnav.run.evaluate import plan

    p = plan(Args(run=str(small_run)))
    assert [m.name for m in p.maps] == ["train_small"] and p.out == small_run / "eval.json"
    assert p.env_cfg.max_steps == 1500 and p.env_cfg.radius == 0.175 and p.pairs == [None]
    layers, v_max, w_max = p.load_layers()  # restores the newest checkpoint
    assert p.source["checkpoint"] == 2 and (v_max, w_max) == (0.5, 1.0)
    for (k, b), (k0, b0) in zip(layers, actor_layers(actor_params, "sac"), strict=True):
        np.testing.assert_array_equal(k, k0)
        np.testing.assert_array_equal(b, b0)
    status, _, err = run_eval(["--run", small_run, "--checkpoint", 7], capsys)
    assert status == 2 and "--checkpoint 7: not in" in err and "[1, 2]" in err
    assert not (small_run / "eval.json").exists()


def _stored_arrays(step_dir: Path) -> list[str]:
    """Keys of the arrays in a checkpoint step's `state` item (orbax's OCDBT database)."""
    import tensorstore as ts

    kv = ts.KvStore.open({"driver": "ocdbt", "base": f"file://{step_dir}/state/"}).result()
    return sorted({k.decode().split("/")[0] for k in kv.list().result()})


def _drop_replay(step_dir: Path) -> None:
    """Delete every array of the replay buffer from a checkpoint step's `state` item."""
    import tensorstore as ts

    kv = ts.KvStore.open({"driver": "ocdbt", "base": f"file://{step_dir}/state/"}).result()
    kv.delete_range(ts.KvStore.KeyRange("replay.", "replay/")).result()


def _resign_manifest(step_dir: Path, edit) -> None:
    """Apply `edit(manifest)` to a step's manifest and keep its own digest valid."""
    from jaxnav.checkpoint import _json_digest

    path = step_dir / "manifest" / "metadata"
    manifest = json.loads(path.read_text())
    edit(manifest)
    manifest.pop("manifest_sha256")
    manifest["manifest_sha256"] = _json_digest(manifest)
    path.write_text(json.dumps(manifest))


def test_actor_template_is_the_training_programs_actor() -> None:
    """`actor_template` (the agent's init shapes) has the runner's actor_params structure, for
    both algorithms, so the restore needs no training program."""
    import jax

    from jaxnav.agents import AgentConfig
    from jaxnav.config import TrainConfig
    from jaxnav.run.evaluate import actor_template
    from jaxnav.training import make_train

    for algo in ("sac", "td3"):
        cfg = TrainConfig(agent=AgentConfig(algo=algo, **AGENT), num_envs=2, buffer_size=32)
        trainer = make_train(cfg, maps=[ROOT / m for m in cfg.maps])
        want = jax.eval_shape(trainer.init, jax.random.PRNGKey(0)).agent.actor_params
        got = actor_template(cfg)
        assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
        leaves = zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want), strict=True)
        for g, w in leaves:
            assert (g.shape, g.dtype) == (w.shape, w.dtype)


def test_run_eval_reads_the_actor_alone_not_the_buffer_nor_the_training_program(
    tmp_path: Path, small_run: Path, actor_params, capsys, monkeypatch
) -> None:
    """`eval.py --run` restores the actor without building the training program and without
    reading the replay buffer: with the buffer's arrays deleted from the checkpoint and
    `make_train` raising, it gives the same records and param_checksum as the intact run."""
    from jaxnav.export import param_checksum

    flags = ["--map", ROOT / "maps" / "train_small.yaml", "--trials", 4, "--max-steps", 40]
    status, _, err = run_eval(["--run", small_run, *flags, "--out", tmp_path / "a.json"], capsys)
    assert status == 0, err
    intact = json.loads((tmp_path / "a.json").read_text())

    run = tmp_path / "run"
    shutil.copytree(small_run, run)
    step2 = run / "checkpoints" / "2"
    assert "replay.obs" in _stored_arrays(step2)
    _drop_replay(step2)
    stored = _stored_arrays(step2)
    assert not [k for k in stored if k.startswith("replay")]
    assert "agent.actor_params.params.torso.hidden_0.kernel" in stored

    def no_training_program(*args, **kwargs):
        raise AssertionError("eval.py --run must not build the training program")

    monkeypatch.setattr("jaxnav.training.make_train", no_training_program)
    status, _, err = run_eval(["--run", run, *flags, "--out", tmp_path / "b.json"], capsys)
    assert status == 0, err
    damaged = json.loads((tmp_path / "b.json").read_text())
    assert damaged["maps"] == intact["maps"]
    source = damaged["provenance"]["source"]
    assert source["checkpoint"] == 2 and source["skipped_checkpoints"] == []
    assert source["checkpoint_metadata"] == {"iteration": 2}
    assert source["param_checksum"] == intact["provenance"]["source"]["param_checksum"]
    assert source["param_checksum"] == param_checksum(actor_params)


def test_run_eval_checkpoint_errors_name_the_step(
    tmp_path: Path, small_run: Path, actor_params, capsys
) -> None:
    """A corrupt actor in the newest step falls back to the one before (named in the
    provenance); asked for by --checkpoint, or with no usable step left, or for another
    network, it exits 2 naming the step folder and the field."""
    from jaxnav.config import EvalConfig as Args
    from jaxnav.export import actor_layers
    from jaxnav.run.evaluate import plan

    run = tmp_path / "run"
    shutil.copytree(small_run, run)
    step2 = run / "checkpoints" / "2"
    manifest = json.loads((step2 / "manifest" / "metadata").read_text())
    field = next(n for n in manifest["fields"] if n.startswith("agent.actor_params."))
    _resign_manifest(step2, lambda m: m["fields"][field].update(sha256="0" * 64))

    p = plan(Args(run=str(run)))
    layers, _, _ = p.load_layers()
    assert p.source["checkpoint"] == 1 and len(p.source["skipped_checkpoints"]) == 1
    assert p.source["skipped_checkpoints"][0].startswith(str(step2.absolute()))
    assert field in p.source["skipped_checkpoints"][0]
    for (k, b), (k0, b0) in zip(layers, actor_layers(actor_params, "sac"), strict=True):
        np.testing.assert_array_equal(k, k0)
        np.testing.assert_array_equal(b, b0)

    status, out, err = run_eval(["--run", run, "--checkpoint", 2], capsys)
    assert status == 2 and out == "" and err.startswith("eval.py: error: --run: ")
    assert "no usable checkpoint" in err and str(step2.absolute()) in err and field in err

    step1 = run / "checkpoints" / "1"
    _resign_manifest(step1, lambda m: m["fields"][field].update(sha256="0" * 64))
    status, _, err = run_eval(["--run", run], capsys)
    assert status == 2 and "no usable checkpoint" in err
    assert str(step1.absolute()) in err and str(step2.absolute()) in err

    doc = json.loads((small_run / "config.json").read_text())
    doc["train"]["agent"]["hidden"] = [64, 64]
    other = tmp_path / "other"
    shutil.copytree(small_run, other)
    (other / "config.json").write_text(json.dumps(doc))
    status, _, err = run_eval(["--run", other], capsys)
    assert status == 2 and "does not fit the run (different config?)" in err
    assert "agent.actor_params.params.torso.hidden_0.kernel" in err
    assert not (run / "eval.json").exists() and not (other / "eval.json").exists()


def fake_run(folder: Path) -> Path:
    """A run folder with a valid config.json (smoke-sized) and an empty checkpoints/."""
    from jaxnav.config import TrainConfig

    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"train": config_to_dict(TrainConfig())}))
    (folder / "checkpoints").mkdir()
    return folder


def test_train_config_round_trips_through_config_json() -> None:
    from jaxnav.agents import AgentConfig
    from jaxnav.config import (
        ConfigError,
        EnvConfig,
        TrainConfig,
        fidelity_config,
        reward_constants,
    )

    env = fidelity_config(
        "realistic", EnvConfig(reward="hu", reward_constants=reward_constants(c_d=2))
    )
    cfg = TrainConfig(env=env, agent=AgentConfig(algo="td3", hidden=(8, 8)), maps=("a.yaml",))
    doc = json.loads(json.dumps(config_to_dict(cfg)))
    assert train_config_from_dict(doc) == cfg
    with pytest.raises(ConfigError, match="unknown fields"):
        train_config_from_dict({**doc, "bogus": 1})


@pytest.mark.parametrize(
    "case, message",
    [
        ("neither", "exactly one of --run RUN_DIR or --actor"),
        ("both", "exactly one of --run RUN_DIR or --actor"),
        ("missing_run", "run folder"),
        ("no_checkpoint", "no checkpoint in"),
        ("missing_map", "nowhere/missing.yaml: field 'file': expected an existing map YAML"),
        ("trials", "--trials must be >= 1"),
        ("trial_chunk", "--trial-chunk must be -1 (automatic), 0 (all at once) or > 0, got -2"),
        ("fidelity", "--fidelity 'sim2real': expected one of ('default', 'realistic')"),
        ("missing_actor", "no such file"),
        ("actor_without_map", "--actor needs at least one --map"),
        ("pairs_count", "--pairs given 2 times for 1 --map"),
        ("missing_pairs", "pairs file 'nowhere.pairs.yaml' does not exist"),
        ("checkpoint_without_run", "--checkpoint needs --run"),
    ],
)
def test_bad_input_exits_2_with_a_message_and_no_output(
    tmp_path: Path, actor_npz: Path, capsys, case: str, message: str
) -> None:
    out = tmp_path / "out.json"
    run = fake_run(tmp_path / "run")
    good_map = ROOT / "maps" / "train_small.yaml"
    argv = {
        "neither": ["--map", good_map],
        "both": ["--run", run, "--actor", actor_npz],
        "missing_run": ["--run", tmp_path / "no_such_run"],
        "no_checkpoint": ["--run", run],
        "missing_map": ["--actor", actor_npz, "--map", "nowhere/missing.yaml"],
        "trials": ["--actor", actor_npz, "--map", good_map, "--trials", 0],
        "trial_chunk": ["--actor", actor_npz, "--map", good_map, "--trial-chunk", -2],
        "fidelity": ["--actor", actor_npz, "--map", good_map, "--fidelity", "sim2real"],
        "missing_actor": ["--actor", tmp_path / "none.npz", "--map", good_map],
        "actor_without_map": ["--actor", actor_npz],
        "pairs_count": ["--actor", actor_npz, "--map", good_map, "--pairs", "a", "--pairs", "b"],
        "missing_pairs": ["--actor", actor_npz, "--map", good_map, "--pairs", "nowhere.pairs.yaml"],
        "checkpoint_without_run": ["--actor", actor_npz, "--map", good_map, "--checkpoint", 3],
    }[case]
    status, stdout, err = run_eval([*argv, "--out", out], capsys)
    assert status == 2
    assert message in err and err.startswith("eval.py: error: ")
    assert stdout == "" and not out.exists()
    assert not (run / "eval.json").exists()
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == []


def test_markdown_table_formats_missing_means() -> None:
    rec = {
        "trials": 4,
        "success_rate": 0.0,
        "collision_rate": 0.25,
        "timeout_rate": 0.75,
        "ci": {"0.95": [0.0, 0.6]},
        "stuck": 2,
        "mean_steps_success": None,
        "mean_path_length_success": None,
    }
    table = markdown_table({"m": rec}).splitlines()
    assert table[2] == "| m | 4 | 0.0 [0.0, 60.0] | – | 25.0 | 75.0 | 2 | – | – |"  # no pair_ci
    rec["pair_ci"] = {"0.95": [0.0, 0.7]}
    table = markdown_table({"m": rec}).splitlines()
    assert table[2] == "| m | 4 | 0.0 [0.0, 60.0] | [0.0, 70.0] | 25.0 | 75.0 | 2 | – | – |"


# --------------------------------------------------------------------------- a real run folder


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory) -> Path:
    """`python train.py --preset smoke` with the smallest budget (2 iterations, 2 checkpoints)."""
    from jaxnav.cli.train import main as train_main

    run = tmp_path_factory.mktemp("runs") / "smoke"
    flags = ["--preset", "smoke", "--total-steps", "16", "--log-every", "1"]
    flags += ["--checkpoint-every", "1", "--eval-trials", "5", "--out", str(run)]
    assert train_main(flags) == 0
    return run


@pytest.mark.slow
def test_run_folder_eval_matches_its_summary_and_its_exported_actor(
    smoke_run: Path, capsys
) -> None:
    from jaxnav.checkpoint import Checkpointer

    with Checkpointer(smoke_run / "checkpoints", read_only=True) as ck:
        steps = ck.all_steps()
    assert steps == [1, 2]
    status, out, err = run_eval(["--run", smoke_run, "--trials", 5], capsys)
    assert status == 0, err
    doc = json.loads((smoke_run / "eval.json").read_text())
    rec = doc["maps"]["train_small"]
    check_record(rec, trials=5, pairs=15)
    assert doc["provenance"]["checkpoint"] == 2 and doc["provenance"]["source"]["kind"] == "run"
    # The same protocol as train.py's final evaluation (which uses the agent's own policy).
    summary = json.loads((smoke_run / "summary.json").read_text())["eval"]["train_small"]
    assert rec == summary
    assert (
        doc["provenance"]["source"]["param_checksum"]
        == json.loads((smoke_run / "summary.json").read_text())["param_checksum"]
    )
    # The exported actor.npz through the same forward pass gives the same records.
    flags = ["--actor", smoke_run / "actor.npz", "--map", ROOT / "maps" / "train_small.yaml"]
    status, _, err = run_eval([*flags, "--trials", 5, "--out", smoke_run / "a.json"], capsys)
    assert status == 0, err
    assert json.loads((smoke_run / "a.json").read_text())["maps"] == doc["maps"]


@pytest.mark.slow
def test_eval_py_script_help_and_subprocess_exit_code(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "eval.py"), "--help"], capture_output=True, text=True
    )
    assert proc.returncode == 0 and "--fidelity" in proc.stdout and "--render" in proc.stdout
    proc = subprocess.run(
        [sys.executable, str(ROOT / "eval.py"), "--run", str(tmp_path / "nope")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "does not exist" in proc.stderr
    shutil.rmtree(tmp_path, ignore_errors=True)


def test_a_run_on_procedural_maps_at_realistic_fidelity_evaluates_the_same_way(
    tmp_path: Path,
) -> None:
    """train.py's --maps takes procedural specs and --fidelity picks the training simulator;
    eval.py --run rebuilds the procedural maps from config.json."""
    from jaxnav.cli.train import main as train_main
    from jaxnav.config import EvalConfig as Args
    from jaxnav.run.evaluate import plan

    run = tmp_path / "run"
    flags = ["--preset", "smoke", "--total-steps", "16", "--eval-trials", "2", "--out", str(run)]
    flags += ["--maps", "procedural:boxes:size=8:count=2", "--fidelity", "realistic"]
    assert train_main(flags) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert sorted(summary["eval"]) == ["boxes_s0", "boxes_s1"]
    p = plan(Args(run=str(run)))
    assert [m.name for m in p.maps] == ["boxes_s0", "boxes_s1"]
    assert p.maps[0].size_m == pytest.approx((8.0, 8.0))
    trained_env = json.loads((run / "config.json").read_text())["train"]["env"]
    assert trained_env["range_noise_std"] > 0 and trained_env["latency_substeps"] > 0
    # eval.py's own --fidelity picks the evaluation simulator (default: the paper's).
    assert p.env_cfg.range_noise_std == 0 and p.env_cfg.latency_substeps == 0
    realistic = plan(Args(run=str(run), fidelity="realistic")).env_cfg
    assert realistic.range_noise_std == trained_env["range_noise_std"]
