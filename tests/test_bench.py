"""Smoke test of `python -m jaxnav.bench env --quick --skip-peers`: one JSON document on stdout
with positive jaxnav numbers (no timing thresholds: the machine may be shared)."""

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def test_bench_env_quick_prints_json_with_positive_jaxnav_numbers():
    proc = subprocess.run(
        [sys.executable, "-m", "jaxnav.bench", "env", "--quick", "--skip-peers"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    doc = json.loads(proc.stdout)  # stdout holds exactly one JSON document

    assert doc["bench"] == "env"
    assert doc["sizes"] == [1, 64]
    assert set(doc["results"]) == {"jaxnav"}  # peers skipped
    for n in doc["sizes"]:
        entry = doc["results"]["jaxnav"][str(n)]
        assert entry["robot_steps_per_s"] > 0
        assert entry["num_robots"] == n
        assert entry["compiles"] == 1  # the timed calls reused the warm-up's compilation
        assert entry["checksum_finite"]
    assert doc["compile_s"] > 0
    assert doc["state_bytes_per_robot"] > 0
    fits = doc["fits_16384_on_60m_in_8GiB"]
    assert fits["num_robots"] == 16384
    assert fits["state_bytes"] > 0 and fits["map_bank_bytes"] > 0
    assert isinstance(fits["fits"], bool)
    assert doc["machine"]["jax"]


def test_sac_update_flop_count_matches_hand_count():
    """Paper networks at B = 256: 2 B (3 A + A_i' + 10 C + 2 C_i') with A = 61*512 + 2*512^2 +
    512*4, A_i' = A - 61*512, C = 63*512 + 2*512^2 + 512, C_i' = C - 63*512."""
    from jaxnav.bench import sac_update_flops

    a, c = 61 * 512 + 2 * 512**2 + 512 * 4, 63 * 512 + 2 * 512**2 + 512
    hand = 2 * 256 * (3 * a + (a - 61 * 512) + 10 * c + 2 * (c - 63 * 512))
    count = sac_update_flops(256, 61, (512, 512, 512))
    assert count["total"] == hand == 4_515_430_400
    assert sum(count["passes"].values()) == count["total"]


def test_bench_learner_quick_prints_json_with_headline_keys():
    """Tiny networks, one batch size, no torch: the last stdout line is the JSON document."""
    proc = subprocess.run(
        [sys.executable, "-m", "jaxnav.bench", "learner", "--quick", "--skip-peers"]
        + ["--batches", "1024", "--hidden", "16"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    doc = json.loads(proc.stdout.strip().splitlines()[-1])

    assert doc["bench"] == "learner"
    assert doc["batches"] == [1024]
    entry = doc["results"]["jaxnav"]["1024"]
    assert entry["updates_per_s"] > 0 and entry["gflop_per_s"] > 0
    assert entry["compiles"] == 1 and entry["checksum_finite"]
    assert entry["updates_done"] == doc["updates_per_call"]["1024"] * (1 + doc["repeats"])
    assert doc["results"]["matmul"]["1024"]["gflop_per_s"] > 0
    assert doc["fraction_of_peak_1024"] > 0
    assert doc["paired_ratios"]["fraction_of_peak_1024"] > 0
    for key in ("fraction_of_peak_256", "speedup_vs_torch_256", "speedup_vs_torch_1024"):
        assert key in doc and doc[key] is None and doc[f"{key}_reason"]  # not run: says why
    assert doc["results"]["torch"]["1024"]["updates_per_s"] is None
    assert set(doc["meets_targets"]) == {"fraction_of_peak_1024", "speedup_vs_torch_256"}
