"""`python -m jaxnav.experiments paper`: the tiny sweep end to end, skipping and resuming.

The sweep runs once per module (SAC x {ours, hu} at the `tiny` scale) in a subprocess, with
`experiments.runner.FAST_COMPILE_FLAGS` (compiling dominates a tiny run; XLA_FLAGS must be set
before JAX starts) and the tests' persistent compilation cache, which later subprocesses with the
same settings (and the notebooks' test) reuse.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxnav import experiments as ex
from jaxnav.experiments import protocol, runner, tables

ROOT = Path(__file__).resolve().parent.parent
SWEEP = [
    "paper", "--scale", "tiny", "--algos", "sac", "--rewards", "ours", "hu",
    "--seeds", "1", "--variants", "paper",
]  # fmt: skip
COMBOS = ("sac-ours-seed0", "sac-hu-seed0")


def fast_env() -> dict[str, str]:
    """Environment of a tiny subprocess: low XLA optimisation (and, from conftest, the tests'
    compilation cache)."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = runner.with_fast_compile_flags(env.get("XLA_FLAGS", ""))
    return env


def run_cli(out: Path, *extra: str) -> dict:
    """`python -m jaxnav.experiments paper ...` in a subprocess; returns results.json."""
    cmd = [sys.executable, "-m", "jaxnav.experiments", *SWEEP, "--out", str(out), "--quiet"]
    proc = subprocess.run(
        [*cmd, *extra], cwd=ROOT, env=fast_env(), capture_output=True, text=True, timeout=900
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads((out / "results.json").read_text())


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("paper") / "tiny"
    return out, run_cli(out)


def test_tiny_sweep_writes_tables_results_and_figure(sweep):
    out, doc = sweep
    for name in COMBOS:
        run = out / name
        assert (run / "summary.json").is_file() and (run / "metrics.csv").is_file()
        test = json.loads((run / "eval_test.json").read_text())
        sim = json.loads((run / "eval_sim2sim.json").read_text())
        assert set(test["maps"]) == set(ex.TEST_MAPS)
        assert set(sim["maps"]) == set(ex.SIM2SIM_MAPS)
        assert all(r["trials"] == ex.SCALES["tiny"].test_trials for r in test["maps"].values())
        assert test["provenance"]["fidelity"] == "default"
        assert sim["provenance"]["fidelity"] == "realistic"
        assert doc["log"][name] == {
            "train": "trained",
            "test_eval": "evaluated",
            "sim2sim_eval": "evaluated",
            "train_s": doc["log"][name]["train_s"],
            "eval_s": doc["log"][name]["eval_s"],
            "errors": [],
        }
    assert doc["scale"] == "tiny" and doc["budget"]["preset"] == "smoke"
    assert [t["number"] for t in doc["tables"]] == [4, "5"]  # SAC only: no TD3 table
    sac = doc["tables"][0]
    assert sac["columns"] == ["sac-hu", "sac-ours"]
    assert [r["map"] for r in sac["rows"]] == list(ex.TEST_MAPS)
    for row in sac["rows"]:
        for cell in row["cells"].values():
            lo, hi = cell["ci"]["0.95"]
            assert 0.0 <= lo <= cell["success_rate"] <= hi <= 1.0
            assert cell["trials"] == ex.SCALES["tiny"].test_trials
        sig = row["significance"]
        assert sig["next_best"] == "sac-hu" and isinstance(sig["overlap"], bool)
        assert row["paper"]["sac-ours"] == protocol.PAPER["sac"][row["map"]]["ours"]
    assert set(doc["significance"]["table4"]) == set(ex.TEST_MAPS)
    assert set(doc["significance"]["table5"]) == set(ex.SIM2SIM_MAPS)
    md = (out / "tables.md").read_text()
    assert "## Table 4: SAC" in md and "## Table 5: sim-to-sim" in md
    assert "| Map 1 (test_1) |" in md and "SAC-Ours" in md and "[" in md
    assert "Table 5b" not in md  # the same columns as Table 5 here
    header, *records = (out / "records.csv").read_text().splitlines()
    assert header.split(",") == list(tables.RECORD_COLUMNS)
    assert len(records) == len(COMBOS) * (len(ex.TEST_MAPS) + len(ex.SIM2SIM_MAPS))
    first = dict(zip(tables.RECORD_COLUMNS, records[0].split(","), strict=True))
    assert first["variant"] == "paper" and first["algo"] == "sac" and first["seed"] == "0"
    assert int(first["successes"]) + int(first["collisions"]) + int(first["timeouts"]) == int(
        first["trials"]
    )
    assert len(first["commit"]) in (0, 7)  # the short hash, empty outside a git checkout
    png = (out / "reward_curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_second_run_skips_every_combination(sweep, monkeypatch):
    out, _ = sweep

    def refuse(*args):
        raise AssertionError(f"nothing should run again, got {args}")

    monkeypatch.setattr(runner, "train_combo", refuse)
    monkeypatch.setattr(runner, "evaluate_combo", refuse)
    before = {n: (out / n / "eval_test.json").stat().st_mtime_ns for n in COMBOS}
    assert ex.main([*SWEEP, "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "results.json").read_text())
    for name in COMBOS:
        assert doc["log"][name]["train"] == "skipped"
        assert doc["log"][name]["test_eval"] == doc["log"][name]["sim2sim_eval"] == "skipped"
        assert (out / name / "eval_test.json").stat().st_mtime_ns == before[name]


def test_combination_interrupted_after_training_is_only_evaluated(sweep):
    out, first = sweep
    (out / "sac-hu-seed0" / "eval_test.json").unlink()  # stopped before its test-map eval
    sim_mtime = (out / "sac-hu-seed0" / "eval_sim2sim.json").stat().st_mtime_ns
    train_mtime = (out / "sac-hu-seed0" / "summary.json").stat().st_mtime_ns
    doc = run_cli(out)
    ours, hu = doc["log"]["sac-ours-seed0"], doc["log"]["sac-hu-seed0"]
    assert (ours["train"], ours["test_eval"], ours["sim2sim_eval"]) == ("skipped",) * 3
    assert (hu["train"], hu["test_eval"], hu["sim2sim_eval"]) == ("skipped", "evaluated", "skipped")
    assert (out / "sac-hu-seed0" / "eval_sim2sim.json").stat().st_mtime_ns == sim_mtime
    assert (out / "sac-hu-seed0" / "summary.json").stat().st_mtime_ns == train_mtime
    # the same checkpoint evaluated again gives the same records
    assert (
        doc["combinations"]["sac-hu-seed0"]["test"] == first["combinations"]["sac-hu-seed0"]["test"]
    )


def test_run_folder_with_checkpoint_but_no_summary_is_resumed(sweep, monkeypatch):
    out, _ = sweep
    import jaxnav.run.loop

    run = out / "sac-ours-seed0"
    summary = (run / "summary.json").read_text()
    calls = []

    def fake_start(cfg, run_cfg, **kwargs):  # stands in for the resumed run (redoes the summary)
        calls.append((cfg, run_cfg, kwargs))
        (run / "summary.json").write_text(summary)
        return 0

    def refuse(*args):
        raise AssertionError(f"the evaluations are done, got {args}")

    monkeypatch.setattr(jaxnav.run.loop, "start", fake_start)
    monkeypatch.setattr(runner, "evaluate_combo", refuse)
    (run / "summary.json").unlink()
    assert ex.main([*SWEEP, "--out", str(out), "--quiet"]) == 0
    assert len(calls) == 1 and calls[0][2]["resume"] == run
    # The resumed run continues with the configs its config.json recorded.
    trained, _ = ex.train_configs(ex.Combo("sac", "ours", 0, run), ex.SCALES["tiny"])
    assert calls[0][0] == trained and calls[0][1].out is None
    log = json.loads((out / "results.json").read_text())["log"]
    assert log["sac-ours-seed0"]["train"] == "resumed"
    assert log["sac-hu-seed0"]["train"] == "skipped"


# --------------------------------------------------------------------------- no JAX work


def _rec(k: int, n: int) -> dict:
    from jaxnav.evaluation import rate_record

    r = rate_record(k, n)
    return {"trials": n, "successes": k, "collisions": n - k, "timeouts": 0, "stuck": 0, **r}


def test_pooled_and_compare_mark_disjoint_intervals():
    a = tables.pooled(
        [{**_rec(90, 100), "success_rate": 0.9}, {**_rec(95, 100), "success_rate": 0.95}]
    )
    assert a["trials"] == 200 and a["successes"] == 185 and a["per_seed"] == [0.9, 0.95]
    lo, hi = a["ci"]["0.95"]
    assert lo < 185 / 200 < hi
    b = tables.pooled([{**_rec(100, 200), "success_rate": 0.5}])
    c = tables.pooled([{**_rec(20, 200), "success_rate": 0.1}])
    s = tables.compare({"sac-hu": b, "sac-grando": c, "sac-ours": a}, "sac-ours")
    assert s["next_best"] == "sac-hu" and not s["overlap"] and s["significant"] and s["ours_better"]
    close = tables.pooled([{**_rec(180, 200), "success_rate": 0.9}])
    assert tables.compare({"sac-hu": close, "sac-ours": a}, "sac-ours")["overlap"]
    assert tables.compare({"sac-hu": b}, "sac-ours") is None
    assert tables.compare({"sac-ours": a, "sac-hu": None}, "sac-ours") is None
    assert a["pair_ci"] is None and s["overlap_pairs"] is None  # records without per_pair


def test_pooled_intervals_over_pairs_are_wider_and_can_overturn_a_mark():
    """Three seeds of 500 trials over 15 pairs: 78 % against 70 % is disjoint over the 1 500
    trials per column but not over the 45 (seed, pair) units."""
    pairs = [{"trials": 33 + (i < 5)} for i in range(15)]
    rec = lambda k: {**_rec(k, 500), "success_rate": k / 500, "per_pair": pairs}
    ours = tables.pooled([rec(k) for k in (400, 380, 390)])
    other = tables.pooled([rec(350)] * 3)
    assert ours["pair_units"] == 45
    lo, hi = ours["ci"]["0.95"]
    plo, phi = ours["pair_ci"]["0.95"]
    assert plo < lo < ours["success_rate"] < hi < phi
    s = tables.compare({"sac-hu": other, "sac-ours": ours}, "sac-ours")
    assert s["significant"] and s["overlap_pairs"] and not s["significant_over_pairs"]
    assert s["levels"]["0.95"] == {"trials": True, "pairs": False}
    assert tables._sig_text(s) == (
        f"ours above SAC-Hu: significant at {99 if s['levels']['0.99']['trials'] else 95} % "
        "over trials, not significant over pairs"
    )


def test_significance_is_marked_at_the_strictest_level_whose_intervals_part():
    """65 % against 50 % of 200 trials: the 95 % intervals are disjoint, the 99 % ones are
    not; 70 % against 50 %: disjoint at both."""
    other = tables.pooled([{**_rec(100, 200), "success_rate": 0.5}])
    for k, text in ((130, "significant at 95 %"), (140, "significant at 99 %")):
        ours = tables.pooled([{**_rec(k, 200), "success_rate": k / 200}])
        s = tables.compare({"sac-hu": other, "sac-ours": ours}, "sac-ours")
        assert tables._sig_text(s) == f"ours above SAC-Hu: {text} over trials"
    near = tables.pooled([{**_rec(110, 200), "success_rate": 0.55}])
    s = tables.compare({"sac-hu": near, "sac-ours": other}, "sac-ours")
    assert tables._sig_text(s) == "ours below SAC-Hu: not significant over trials"


def test_a_cell_shows_the_seeds_range_and_the_papers_number():
    cell = tables.pooled([{**_rec(k, 500), "success_rate": k / 500} for k in (300, 400, 450)])
    assert tables._cell(cell, False, 86.4) == "76.7 % [74.4, 78.8]; seeds 60.0–90.0; paper 86.4"
    assert tables._cell(None, False, 57.2) == "–; paper 57.2"


def test_train_state_and_eval_done(tmp_path):
    c = ex.Combo("td3", "grando", 1, tmp_path / "td3-grando-seed1")
    assert c.name == "td3-grando-seed1" and runner.train_state(c) == "new"
    (c.run_dir / "checkpoints" / "tmp").mkdir(parents=True)
    assert runner.train_state(c) == "new"  # no finished checkpoint step
    (c.run_dir / "checkpoints" / "24").mkdir()
    assert runner.train_state(c) == "resume"
    (c.run_dir / "summary.json").write_text("{}")
    assert runner.train_state(c) == "done"
    maps = {s: {"trials": 3} for s in ex.TEST_MAPS}
    c.test_json.write_text(json.dumps({"maps": maps}))
    assert runner.eval_done(c.test_json, ex.TEST_MAPS, 3)
    assert not runner.eval_done(c.test_json, ex.TEST_MAPS, 5)  # another scale's trial count
    assert not runner.eval_done(c.sim2sim_json, ex.SIM2SIM_MAPS, 3)
    full, run = ex.train_configs(c, ex.SCALES["full"])
    assert (full.agent.algo, full.env.reward, full.seed) == ("td3", "grando", 1)
    assert full.env.map_schedule == "global" and full.agent.hidden == (512, 512, 512)
    assert run.out == str(c.run_dir) and run.eval_trials == ex.SCALES["full"].train_eval_trials
    assert [Path(m).stem for m in full.maps] == list(ex.TRAIN_MAPS)
    tiny, tiny_run = ex.train_configs(c, ex.SCALES["tiny"])
    assert (tiny.num_envs, tiny.total_steps, tiny.agent.hidden) == (4, 96, (16, 16))
    assert (tiny_run.log_every, tiny_run.checkpoint_every) == (8, 24)


def test_return_curve_weighs_rows_by_episodes(tmp_path):
    csv = tmp_path / "metrics.csv"
    csv.write_text(
        "iteration,episodes,chunk_episodes,episode_return\n"
        "1,0,0,\n"  # no episode yet: skipped
        "2,1,1,10.0\n"
        "3,4,3,0.0\n"
        "4,14,10,1.0\n"
    )
    x, y = tables.return_curve(csv, window=5)
    assert x.tolist() == [1, 4, 14]
    assert y.tolist() == pytest.approx([10.0, 10.0 / 4, 1.0])  # rows within 5 episodes


def test_seed_band_is_the_mean_and_range_over_the_common_episodes():
    from jaxnav.viz import seed_band

    x = np.array([0.0, 10.0, 20.0])
    curves = [(x, np.full(3, 1.0)), (x + 5.0, np.full(3, 3.0)), (x, np.array([2.0, 4.0, 6.0]))]
    grid, mean, low, high = seed_band(curves, points=5)
    assert grid.tolist() == [5.0, 8.75, 12.5, 16.25, 20.0]  # where all three have data
    third = np.interp(grid, x, [2.0, 4.0, 6.0])
    np.testing.assert_allclose(mean, (1.0 + 3.0 + third) / 3)
    np.testing.assert_allclose(low, 1.0)
    np.testing.assert_allclose(high, np.maximum(third, 3.0))
    assert seed_band(curves[:1]) is None  # one seed: drawn as a line
    assert seed_band([(x, x), (x + 30.0, x)]) is None  # no common range


def test_bad_arguments_exit_2(capsys):
    assert ex.main(["paper", "--scale", "tiny", "--rewards", "nope"]) == 2
    assert ex.main(["paper", "--scale", "tiny", "--seeds", "0"]) == 2
    with pytest.raises(SystemExit):
        ex.main(["paper", "--scale", "huge"])
    capsys.readouterr()


def test_scales_table():
    assert set(ex.SCALES) == {"tiny", "quick", "full"}
    q, f = ex.SCALES["quick"], ex.SCALES["full"]
    assert (q.test_trials, q.sim2sim_trials, q.map_schedule) == (500, 200, "global")  # the paper's
    assert (f.preset, f.test_trials, f.sim2sim_trials, f.map_schedule) == (
        "paper",
        500,
        200,
        "global",
    )


def test_the_sweep_trains_in_the_papers_simulator_whatever_its_presets_env(tmp_path, monkeypatch):
    """A `default` preset with stacked observations and a radius range must not change the
    quick sweep: its combinations take the `paper` preset's env (with the scale's schedule)."""
    import dataclasses

    from jaxnav.config import PRESETS

    default = PRESETS["default"]
    changed = default.train.env.replace(obs_history=3, radius_range=(0.15, 0.3))
    monkeypatch.setitem(
        PRESETS, "default", dataclasses.replace(default, train=default.train.replace(env=changed))
    )
    for name, scale in ex.SCALES.items():
        cfg, _ = protocol.train_configs(protocol.Combo("sac", "hu", 0, tmp_path), scale)
        paper = PRESETS["paper"].train.env
        assert cfg.env == paper.replace(reward="hu", map_schedule=scale.map_schedule), name


def test_the_paper_variant_delays_td3_only_and_sac_delayed_is_labelled(tmp_path):
    """The paper's protocol: TD3 trains with the delayed terminal reward over 10 steps and SAC
    without; the extra `sac_delayed` variant is SAC with it, in folders and columns of its own."""
    todo = protocol.combos(tmp_path, ex.ALGOS, ["ours", "hu"], [0, 1, 2])
    names = {c.name for c in todo}
    assert len(todo) == 3 * (2 * 2 + 2)  # seeds x (paper: 2 algos x 2 rewards + sac_delayed)
    assert {"td3-ours-seed2", "sac-hu-seed0", "sac_delayed-ours-seed1"} <= names
    for c in todo:
        cfg, _ = protocol.train_configs(c, ex.SCALES["quick"])
        assert cfg.delayed_reward == (c.algo == "td3" or c.variant == "sac_delayed"), c.name
        assert cfg.delayed_horizon == protocol.DELAYED_HORIZON == 10
        assert cfg.agent.algo == c.algo and cfg.seed == c.seed
        assert cfg.env.map_schedule == "global"
    assert not [
        c for c in protocol.combos(tmp_path, ["td3"], ["ours"], [0]) if c.variant != "paper"
    ]
    with pytest.raises(ValueError, match="unknown variants"):
        protocol.combos(tmp_path, ex.ALGOS, ["ours"], [0], variants=["nope"])
    rec = {"trials": 10, "successes": 6, "collisions": 3, "timeouts": 1}
    combo = {
        "algo": "sac",
        "reward": "ours",
        "variant": "sac_delayed",
        "seed": 1,
        "commit": "abc1234",
    }
    rows = tables.record_rows({"x": {**combo, "test": {"test_1": rec}, "sim2sim": {}}})
    assert rows == [{**combo, "map": "test_1", **rec}]
    cells = {"sac_delayed-ours": {"test_1": None}, "sac-ours": {"test_1": None}}
    numbers = [t["number"] for t in tables.tables(cells, ["sac"], ["ours"])]
    assert numbers[:2] == [4, "4b"]
