"""`python -m jaxnav.experiments compare`: per-seed and pooled rows from evaluation documents
(no JAX work: the documents are written here)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from jaxnav import experiments as ex
from jaxnav.experiments.compare import CompareError, compare_table, load_setup


def _record(pairs_solved: int, collided_pairs: int = 0, pairs: int = 15, per_pair: int = 4):
    """A record of `pairs` pairs x `per_pair` trials where whole pairs succeed or collide, as a
    deterministic policy's pairs nearly always do."""
    n = pairs * per_pair
    k = pairs_solved * per_pair
    c = collided_pairs * per_pair
    return {
        "trials": n,
        "successes": k,
        "collisions": c,
        "timeouts": n - k - c,
        "success_rate": k / n,
        "collision_rate": c / n,
        "timeout_rate": (n - k - c) / n,
        "stuck": 0,
        "per_pair": [{"trials": per_pair} for _ in range(pairs)],
    }


def _write(folder: Path, name: str, maps: dict) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(json.dumps({"maps": maps, "provenance": {}}))
    return path


def _rows(text: str) -> dict[str, list[str]]:
    """Table rows by map name, cells stripped."""
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| ") and cells[0] not in ("map",):
            rows[cells[0]] = cells
    return rows


def test_seeds_pool_and_a_disjoint_setup_is_marked(tmp_path):
    for s, solved in enumerate((15, 14, 15)):
        _write(tmp_path / "good" / f"seed{s}", "eval_test.json", {"test_1": _record(solved)})
        _write(tmp_path / "good" / f"seed{s}", "eval_heldout.json", {"hall": _record(12, 2)})
    for s, solved in enumerate((3, 4, 2)):
        _write(tmp_path / "weak" / f"seed{s}", "eval_test.json", {"test_1": _record(solved)})
        _write(tmp_path / "weak" / f"seed{s}", "eval_heldout.json", {"hall": _record(11, 1)})
    text = compare_table([f"good={tmp_path / 'good'}", f"weak={tmp_path / 'weak'}"])
    header = text.splitlines()[0]
    assert "good seed 0" in header and "weak seed 2" in header and "weak vs good" in header
    rows = _rows(text)
    test_1 = rows["test_1"]
    assert test_1[1] == "60"  # trials per seed
    assert test_1[2].startswith("100.0 (78.2–100.0), 0.0")  # 15 of 15 pairs, over pairs
    assert test_1[5].startswith("97.8 (")  # good pooled: 44 of 45 (seed, pair) units
    assert test_1[9].startswith("20.0 (")  # weak pooled: 9 of 45
    assert test_1[10] == "lower"
    hall = rows["hall"]
    assert hall[5].endswith(", 13.3") and hall[10] == "overlap"  # 80 % against 73.3 %


def test_a_folder_without_seed_folders_is_one_seed_and_missing_maps_show_a_dash(tmp_path):
    _write(tmp_path / "one", "eval.json", {"test_1": _record(10), "test_2": _record(5)})
    _write(tmp_path / "two" / "seed3", "eval.json", {"test_1": _record(10)})
    setup = load_setup(f"one={tmp_path / 'one'}")
    assert setup.seeds == [0] and set(setup.records[0]) == {"test_1", "test_2"}
    rows = _rows(compare_table([f"one={tmp_path / 'one'}", f"two={tmp_path / 'two'}"]))
    assert rows["test_2"][4:] == ["-", "-", "-"]  # two's seed 3, pooled, vs
    assert rows["test_1"][6] == "overlap"


def test_the_runs_own_final_evaluation_fills_the_maps_no_document_covers(tmp_path):
    seed = tmp_path / "run" / "seed0"
    _write(seed, "eval_test.json", {"test_1": _record(9), "train_small": _record(15)})
    final = {"train_small": _record(6), "train_large": _record(3)}
    summary = {"param_checksum": "x", "eval": final}
    (seed / "summary.json").write_text(json.dumps(summary))
    setup = load_setup(f"run={tmp_path / 'run'}")
    maps = setup.records[0]
    assert set(maps) == {"test_1", "train_small", "train_large"}
    assert maps["train_small"][1].name == "eval_test.json"  # a document wins over the summary
    assert maps["train_large"][1].name == "summary.json"
    (seed / "summary.json").write_text(json.dumps({"param_checksum": "x"}))  # no final eval
    assert set(load_setup(f"run={tmp_path / 'run'}").records[0]) == {"test_1", "train_small"}


def test_bad_input_names_the_argument_folder_file_or_map(tmp_path, capsys):
    with pytest.raises(CompareError, match="expected LABEL=DIR"):
        compare_table([str(tmp_path)])
    with pytest.raises(CompareError, match="is not a folder"):
        compare_table([f"a={tmp_path / 'nope'}"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(CompareError, match="no eval"):
        compare_table([f"a={tmp_path / 'empty'}"])
    bad = tmp_path / "bad" / "seed0"
    bad.mkdir(parents=True)
    (bad / "eval_test.json").write_text("{not json")
    with pytest.raises(CompareError, match="eval_test.json: not an evaluation document"):
        compare_table([f"a={tmp_path / 'bad'}"])
    short = _write(tmp_path / "short", "eval.json", {"test_1": {"trials": 3}})
    with pytest.raises(CompareError, match=f"{short}: map 'test_1' lacks"):
        compare_table([f"a={tmp_path / 'short'}"])
    _write(tmp_path / "twice", "eval_a.json", {"test_1": _record(3)})
    _write(tmp_path / "twice", "eval_b.json", {"test_1": _record(4)})
    with pytest.raises(CompareError, match="'test_1' is in both"):
        compare_table([f"a={tmp_path / 'twice'}"])
    _write(tmp_path / "ok", "eval.json", {"test_1": _record(3)})
    with pytest.raises(CompareError, match="labels must differ"):
        compare_table([f"a={tmp_path / 'ok'}", f"a={tmp_path / 'ok'}"])
    assert ex.main(["compare", f"a={tmp_path / 'nope'}"]) == 2
    assert "is not a folder" in capsys.readouterr().err
    assert ex.main(["compare", f"a={tmp_path / 'ok'}"]) == 0
    assert "| test_1 | 60 | 20.0 (" in capsys.readouterr().out
