"""The shipped policies (`jaxnav.policies`): each shipped actor matches its card, loads by name
wherever an actor file is read, and drives; `experiments ship` writes a card that checks its
sources."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from jaxnav import policies
from jaxnav.experiments.ship import ShipError, card_table, ship
from jaxnav.mapgen import load_maps
from jaxnav.policy_numpy import NumpyPolicy, PolicyFileError

ROOT = Path(__file__).resolve().parent.parent
TEST_MAPS = ("test_1", "test_2", "test_3")


@pytest.mark.parametrize("name", ["default", "transfer"])
def test_each_shipped_actor_matches_its_card(name: str) -> None:
    from jaxnav.config import PRESETS

    assert name in policies.names()
    card = policies.card(name)
    path = policies.actor_path(name)
    assert card["name"] == name and card["actor_file"] == path.name
    assert card["actor_sha256"] == policies.file_sha256(path)
    policy = NumpyPolicy.load(name)  # a shipped name where a path is expected
    assert policy.path == path and policy.param_checksum == card["param_checksum"]
    assert card["preset"] == name and card["preset"] in PRESETS and card["algo"] == policy.algo
    assert card["hidden"] == [int(k.shape[1]) for k, _ in policy.layers[:-1]]
    maps = {r["map"]: r for r in card["results"] if not r.get("guide_lookahead_m")}
    trained_on = [m.name for m in load_maps(card["training_maps"])]  # procedural specs expand
    for map_name in (*trained_on, *TEST_MAPS):  # the card covers these maps
        rec = maps[map_name]
        assert rec["successes"] + rec["collisions"] + rec["timeouts"] == rec["trials"] >= 100
        lo, hi = rec["success_ci95"]
        assert lo <= rec["success_rate"] == rec["successes"] / rec["trials"] <= hi
        p_lo, p_hi = rec["success_pair_ci95"]  # 15 pairs: wider than over 200-500 trials
        assert p_lo <= lo <= rec["success_rate"] <= hi <= p_hi
    action = policy(np.full(policy.obs_dim, 0.5))
    assert 0.0 <= action[0] <= policy.v_max and abs(action[1]) <= policy.w_max
    assert card_table(card).count("\n") == len(card["results"]) + 1


def test_a_local_file_wins_over_a_shipped_name_and_unknown_names_are_listed(
    tmp_path: Path, monkeypatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert policies.resolve("default") == policies.actor_path("default")
    Path("default").write_bytes(b"not an npz")
    assert policies.resolve("default") == Path("default")
    with pytest.raises(PolicyFileError, match=r"^default: expected an \.npz archive written by"):
        NumpyPolicy.load("default")  # the local file is read, and refused
    unknown = rf"shipped policy name {re.escape(str(policies.names()))}, got no such file"
    with pytest.raises(PolicyFileError, match=unknown):
        NumpyPolicy.load("defualt")
    with pytest.raises(KeyError, match="defualt.*shipped"):
        policies.card("defualt")


def test_eval_py_takes_the_shipped_name_for_an_actor_file() -> None:
    from jaxnav.config import EvalConfig
    from jaxnav.run.evaluate import plan

    p = plan(EvalConfig(actor="default", map=(str(ROOT / "maps" / "train_small.yaml"),)))
    assert p.source["actor"] == str(policies.actor_path("default"))
    assert p.source["param_checksum"] == policies.card("default")["param_checksum"]


def test_the_shipped_default_drives_robots_to_goals_without_jax() -> None:
    """The NumPy policy in the NumPy reference simulator (what a robot runs, no JAX): most of
    twelve robots reach their goals on train_small (the card: over 90 %); a policy that does
    not drive reaches none."""
    from jaxnav.config import EnvConfig
    from jaxnav.maps import load_map
    from jaxnav.reference import RefVecEnv

    policy = NumpyPolicy.load("default")
    env = RefVecEnv(load_map(ROOT / "maps" / "train_small.yaml"), EnvConfig(), 12, seed=1)
    stacks = [policy.new_stack() for _ in range(12)]  # the actor's memory, if it has one
    obs, done = env.reset(), np.zeros(12, bool)
    outcome = np.full(12, "", dtype=object)
    for _ in range(300):
        for k in np.flatnonzero(done):  # a new episode starts without a past
            stacks[k].reset()
        inputs = np.stack([stack.push(o) for stack, o in zip(stacks, obs, strict=True)])
        obs, _, done, info = env.step(policy(inputs))
        for k in np.flatnonzero(done & (outcome == "")):
            ends = [e for e in ("success", "collision", "timeout") if info[e][k]]
            outcome[k] = ends[0]
        if (outcome != "").all():
            break
    assert (outcome == "success").sum() >= 9, outcome
    assert (outcome == "collision").sum() <= 1, outcome


def _fake_run(tmp_path: Path) -> tuple[Path, dict]:
    """A run folder holding the shipped actor, with a summary and config as train.py writes."""
    run = tmp_path / "run"
    run.mkdir()
    shutil.copyfile(policies.actor_path("default"), run / "actor.npz")
    checksum = NumpyPolicy.load(run / "actor.npz").param_checksum
    record = {
        "trials": 20,
        "successes": 15,
        "collisions": 1,
        "timeouts": 4,
        "stuck": 2,
        "success_rate": 0.75,
        "collision_rate": 0.05,
        "ci": {"0.95": [0.51, 0.91]},
    }
    summary = {"param_checksum": checksum, "eval": {"train_small": record}, "env_steps": 64}
    (run / "summary.json").write_text(json.dumps(summary))
    config = {"preset": "default", "seed": 3, "commit": "abc", "fidelity": "default"}
    config["train"] = {"maps": ["train_small"], "env": {"reward": "ours"}}
    (run / "config.json").write_text(json.dumps(config))
    doc = {"maps": {"test_1": record}, "provenance": {"fidelity": "realistic", "commit": "d" * 40}}
    doc["provenance"]["source"] = {"param_checksum": checksum}
    return run, doc


def test_ship_writes_the_actor_and_a_card_of_its_own_evaluations(tmp_path: Path) -> None:
    run, doc = _fake_run(tmp_path)
    (tmp_path / "e.json").write_text(json.dumps(doc))
    card_path = ship(run, "mine", [tmp_path / "e.json"], tmp_path / "out")
    card = json.loads(card_path.read_text())
    assert (tmp_path / "out" / "mine.npz").read_bytes() == (run / "actor.npz").read_bytes()
    assert card["seed"] == 3 and card["reward"] == "ours"
    assert card["training_maps"] == ["train_small"]
    rows = {(r["map"], r["fidelity"]): r for r in card["results"]}
    assert rows["train_small", "default"]["source"] == "train.py final evaluation"
    assert rows["test_1", "realistic"]["success_ci95"] == [0.51, 0.91]
    assert rows["test_1", "realistic"]["stuck"] == 2
    assert "guide_lookahead_m" not in rows["test_1", "realistic"]

    guided = json.loads(json.dumps(doc))  # under the global planner: its own rows, labelled
    guided["maps"]["test_1"]["guide_lookahead_m"] = 2.0
    (tmp_path / "g.json").write_text(json.dumps(guided))
    both = [tmp_path / "e.json", tmp_path / "g.json"]
    card = json.loads(ship(run, "mine", both, tmp_path / "out").read_text())
    test_1 = [r for r in card["results"] if r["map"] == "test_1"]
    assert [r.get("guide_lookahead_m") for r in test_1] == [None, 2.0]
    assert "| test_1 | realistic, planner 2 m |" in card_table(card)

    doc["provenance"]["source"]["param_checksum"] = "0" * 64  # another policy's evaluation
    (tmp_path / "other.json").write_text(json.dumps(doc))
    with pytest.raises(ShipError, match="other.json: evaluates a policy with param_checksum 0+"):
        ship(run, "mine", [tmp_path / "other.json"], tmp_path / "out")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ShipError, match="bad.json: not valid JSON"):
        ship(run, "mine", [tmp_path / "bad.json"], tmp_path / "out")
    with pytest.raises(ShipError, match="--name"):
        ship(run, "../escape", [], tmp_path / "out")
    del doc["maps"]["test_1"]["collision_rate"]
    doc["provenance"]["source"]["param_checksum"] = summary_checksum(run)
    (tmp_path / "short.json").write_text(json.dumps(doc))
    with pytest.raises(ShipError, match="short.json: map 'test_1': expected an EvalRecord"):
        ship(run, "mine", [tmp_path / "short.json"], tmp_path / "out")


def summary_checksum(run: Path) -> str:
    return json.loads((run / "summary.json").read_text())["param_checksum"]


def test_ship_command_exits_2_naming_the_fault(tmp_path: Path, capsys) -> None:
    from jaxnav.experiments.cli import main

    run, _ = _fake_run(tmp_path)
    (run / "summary.json").write_text("{")
    assert main(["ship", "--run", str(run), "--name", "x", "--out", str(tmp_path / "o")]) == 2
    assert "summary.json: not valid JSON" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # nothing written
