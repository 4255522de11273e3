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
