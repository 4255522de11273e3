"""`python eval.py`: a run folder or an exported actor, EvalRecord JSON, determinism, bad input."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxnav.cli_eval import main, markdown_table, train_config_from_dict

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
    from jaxnav.cli_train import config_to_dict
    from jaxnav.training import TrainConfig, make_train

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
    import jaxnav.cli_eval

    monkeypatch.setattr(jaxnav.cli_eval, "GIF_FRAMES", 8)  # a short animation is enough here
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
    from jaxnav.cli_eval import Args, plan
    from jaxnav.export import actor_layers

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


def fake_run(folder: Path) -> Path:
    """A run folder with a valid config.json (smoke-sized) and an empty checkpoints/."""
    from jaxnav.cli_train import config_to_dict
    from jaxnav.training import TrainConfig

    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"train": config_to_dict(TrainConfig())}))
    (folder / "checkpoints").mkdir()
    return folder


def test_train_config_round_trips_through_config_json() -> None:
    from jaxnav.agents import AgentConfig
    from jaxnav.cli_train import config_to_dict
    from jaxnav.config import EnvConfig, fidelity_config, reward_constants
    from jaxnav.training import TrainConfig

    env = fidelity_config(
        "realistic", EnvConfig(reward="hu", reward_constants=reward_constants(c_d=2))
    )
    cfg = TrainConfig(env=env, agent=AgentConfig(algo="td3", hidden=(8, 8)), maps=("a.yaml",))
    doc = json.loads(json.dumps(config_to_dict(cfg)))
    assert train_config_from_dict(doc) == cfg
    from jaxnav.cli_train import UsageError

    with pytest.raises(UsageError, match="unknown fields"):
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
    assert table[2] == "| m | 4 | 0.0 [0.0, 60.0] | 25.0 | 75.0 | 2 | – | – |"


# --------------------------------------------------------------------------- a real run folder


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory) -> Path:
    """`python train.py --preset smoke` with the smallest budget (2 iterations, 2 checkpoints)."""
    from jaxnav.cli_train import main as train_main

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
    from jaxnav.cli_eval import Args, plan
    from jaxnav.cli_train import main as train_main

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
