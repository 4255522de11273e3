"""The tutorial notebooks run without error at tiny sizes, and are committed without outputs.

Each notebook is executed with nbclient in a fresh kernel with `JAXNAV_NOTEBOOK_TINY=1` and its
runs in a temporary folder. Kernels get the same XLA settings and persistent compilation cache
as `tests/test_experiments.py`'s tiny sweep, so programs compiled there (or by an earlier
notebook) are reused.
"""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
CELL_TIMEOUT = 600
"""Seconds one cell may take (a tiny sweep cell compiles a few programs on a busy CPU)."""


def test_notebooks_exist():
    names = [p.name for p in NOTEBOOKS]
    assert names == ["01_quickstart.ipynb", "02_paper_tables.ipynb", "03_maps_and_sensors.ipynb"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_stripped(path):
    nbformat = pytest.importorskip("nbformat")
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{path.name}: a code cell has outputs"
            assert cell.execution_count is None, f"{path.name}: a code cell has an exec count"
    assert "widgets" not in nb.metadata


# 02 trains and evaluates a tiny sweep (3 min on a slow 2-core host), which test_experiments
# runs in the default suite too: it runs with -m slow.
RUNS = [
    pytest.param(p, marks=pytest.mark.slow) if p.stem == "02_paper_tables" else p for p in NOTEBOOKS
]


@pytest.mark.parametrize("path", RUNS, ids=lambda p: p.stem)
def test_notebook_runs(path, tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    from test_experiments import fast_env

    for key, value in fast_env().items():
        if key.startswith(("JAX_", "XLA_")):
            monkeypatch.setenv(key, value)
    monkeypatch.setenv("JAXNAV_NOTEBOOK_TINY", "1")
    monkeypatch.setenv("JAXNAV_NOTEBOOK_OUT", str(tmp_path / "runs"))
    monkeypatch.setenv("JAXNAV_RESULTS_DIR", str(tmp_path / "no-such-results"))
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        timeout=CELL_TIMEOUT,
        startup_timeout=300,  # a busy CPU starts kernels slowly
        kernel_name="python3",
        resources={"metadata": {"path": str(path.parent)}},
    )
    client.execute()
    errors = [
        out
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.outputs
        if out.get("output_type") == "error"
    ]
    assert not errors
