"""Packaging: the sdist and the wheel carry the bundled maps, the license and the citation; the
wheel installs into a fresh virtual environment, and `jaxnav-train` run there from an empty
folder trains on the installed package's maps, not the clone's. Also the release files: LICENSE,
CITATION.cff, constraints.txt and `.ci/run`.

The fresh environment is honest about jaxnav and quick about everything else: jaxnav comes only
from the wheel (`pip --python VENV install --no-deps --no-index WHEEL`, before anything else is
visible to it), and the already-installed dependencies are reached through one `.pth` line naming
this environment's site-packages, which adds that folder to `sys.path` without running its `.pth`
files (so the clone's editable-install hook stays off). A second `.pth` installs an audit hook
that logs every map file the process opens.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tarfile
import zipfile
from pathlib import Path

import pytest
import yaml

from jaxnav.mapgen import GENERATORS, PAIR_SPECS

ROOT = Path(__file__).resolve().parent.parent
CACHE = Path(os.environ.get("JAXNAV_TEST_CACHE", ROOT / ".jax_cache"))
NOT_SOURCE = shutil.ignore_patterns(  # ignored build products, caches and environments
    *(".git", ".venv*", "runs", "build", "dist", "*.egg-info", "__pycache__", ".jax_cache"),
    *(".pytest_cache", ".ruff_cache", ".hypothesis"),
)
AUDIT = """\
import os, sys
_log = os.environ.get("JAXNAV_TEST_OPEN_LOG")
if _log:
    _out = open(_log, "a", buffering=1)
    def _hook(event, args):
        if event == "open" and isinstance(args[0], str) and "r" in str(args[1] or "r"):
            if args[0].endswith((".yaml", ".pgm", ".png")):
                _out.write(os.path.abspath(args[0]) + "\\n")
    sys.addaudithook(_hook)
"""
TRAIN = ["--preset", "smoke", "--total-steps", "200", "--warmup-steps", "200"]
TRAIN += ["--eval-trials", "2", "--out", "run"]


def run(cmd: list[str], **kwargs) -> subprocess.CompletedProcess:
    """Run `cmd`, failing the test with its output unless it exits 0."""
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kwargs)
    assert proc.returncode == 0, f"{cmd}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


def clean_env(**extra: str) -> dict[str, str]:
    """This process's environment without anything that points Python at the clone."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if p)
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(CACHE))
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[str, Path]:
    """The sdist built from a copy of the working tree, and the wheel built from that sdist."""
    top = tmp_path_factory.mktemp("build")
    src, dist = top / "src", top / "dist"
    shutil.copytree(ROOT, src, ignore=NOT_SOURCE)
    backend = "from setuptools import build_meta as b; import sys; b.build_sdist(sys.argv[1])"
    run([sys.executable, "-c", backend, str(dist)], cwd=src)
    (sdist,) = dist.glob("jaxnav-*.tar.gz")
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "wheel", "-q"]
    run([*pip, "--no-deps", "--no-build-isolation", "--no-cache-dir", str(sdist), "-w", str(dist)])
    (wheel,) = dist.glob("jaxnav-*.whl")
    return {"sdist": sdist, "wheel": wheel, "top": top}


def bundled_files() -> set[str]:
    """The map files the package must carry: every map's YAML and PGM, the pairs files, README."""
    names = {f"{s}.yaml" for s in GENERATORS} | {f"{s}.pgm" for s in GENERATORS}
    return names | {f"{s}.pairs.yaml" for s in PAIR_SPECS} | {"README.md"}


def test_sdist_carries_maps_license_and_citation(built) -> None:
    with tarfile.open(built["sdist"]) as tar:
        names = {n.split("/", 1)[1] for n in tar.getnames() if "/" in n}
    assert {f"maps/{f}" for f in bundled_files()} <= names
    assert {"LICENSE", "CITATION.cff", "setup.py", "pyproject.toml", "README.md"} <= names
    assert {"jaxnav/maps/__init__.py", "jaxnav/cli/train.py"} <= names


def test_wheel_carries_maps_license_and_scripts(built) -> None:
    with zipfile.ZipFile(built["wheel"]) as whl:
        names = set(whl.namelist())
        info = next(n for n in names if n.endswith(".dist-info/METADATA"))
        metadata = whl.read(info).decode()
        scripts = whl.read(info.replace("METADATA", "entry_points.txt")).decode()
        maps_yaml = whl.read("jaxnav/_maps/test_1.yaml")
    assert {f"jaxnav/_maps/{f}" for f in bundled_files()} <= names
    from jaxnav import policies

    shipped = {f"jaxnav/policies/{n}{ext}" for n in policies.names() for ext in (".npz", ".json")}
    assert {"jaxnav/policies/default.npz", "jaxnav/policies/transfer.npz"} <= shipped <= names
    assert maps_yaml == (ROOT / "maps" / "test_1.yaml").read_bytes()
    assert not any(n.startswith(("maps/", "tests/")) for n in names)  # only inside the package
    assert info.replace("METADATA", "licenses/LICENSE") in names
    assert "License-Expression: MIT" in metadata and "License-File: LICENSE" in metadata
    assert "jaxnav-train = jaxnav.cli.train:main" in scripts
    assert "jaxnav-eval = jaxnav.cli.eval:main" in scripts


def test_installed_wheel_trains_from_an_empty_folder_on_its_own_maps(built) -> None:
    top = built["top"]
    venv = top / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    python = venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--python", str(python)]
    run([*pip, "install", "-q", "--no-deps", "--no-index", str(built["wheel"])])
    where = "import sysconfig; print(sysconfig.get_paths()['purelib'])"
    site = Path(run([str(python), "-c", where]).stdout.strip())
    ours = dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib"))
    (site / "_jaxnav_test_deps.pth").write_text("".join(f"{p}\n" for p in ours))
    (site / "_jaxnav_test_audit.py").write_text(AUDIT)
    (site / "_jaxnav_test_audit.pth").write_text("import _jaxnav_test_audit\n")

    empty = top / "empty"
    empty.mkdir()
    log = top / "opened.txt"
    env = clean_env(JAXNAV_TEST_OPEN_LOG=str(log))
    probe = (
        "import json, jaxnav, jaxnav.mapgen as g, jaxnav.evaluation as e, jaxnav.policies as p\n"
        "m = g.load_maps(['test_1'])[0]\n"
        "print(json.dumps([jaxnav.__file__, str(g.MAPS_DIR), m.source, str(e.pairs_path(m)),"
        " str(jaxnav.NumpyPolicy.load('default').path), p.card('default')['name']]))"
    )
    probed = run([str(python), "-c", probe], cwd=empty, env=env).stdout
    package, maps_dir, test_1, pairs, shipped, card_name = json.loads(probed)
    installed = site / "jaxnav"
    assert Path(package) == installed / "__init__.py"
    assert Path(shipped) == installed / "policies" / "default.npz" and card_name == "default"
    assert Path(maps_dir) == installed / "_maps"
    assert Path(test_1) == installed / "_maps" / "test_1.yaml"  # `eval.py --map test_1`
    assert Path(pairs).is_file() and Path(pairs).parent == installed / "_maps"

    script = venv / ("Scripts/jaxnav-train.exe" if os.name == "nt" else "bin/jaxnav-train")
    run([str(script), *TRAIN], cwd=empty, env=env)
    folder = empty / "run"
    for name in ("config.json", "metrics.csv", "actor.npz", "summary.json"):
        assert (folder / name).is_file(), name
    doc = json.loads((folder / "config.json").read_text())
    assert doc["train"]["maps"] == ["train_small"] and doc["preset"] == "smoke"
    assert json.loads((folder / "summary.json").read_text())["eval"]["train_small"]["trials"] == 2
    opened = {Path(p) for p in log.read_text().split()}
    map_files = {p for p in opened if p.suffix == ".pgm" or p.name.startswith("train_small")}
    assert installed / "_maps" / "train_small.pgm" in map_files
    assert all(p.is_relative_to(installed / "_maps") for p in map_files), map_files
    ours = Path(sys.prefix).resolve()  # this environment (perhaps inside the clone) is shared
    clone = [p for p in opened if p.is_relative_to(ROOT) and not p.is_relative_to(ours)]
    assert not clone, clone  # nothing read from the clone
    assert sorted(p.name for p in empty.iterdir()) == ["run"]  # nothing else written here
    for name, flag in (("jaxnav-train", "--env.max-range"), ("jaxnav-eval", "--map")):
        exe = venv / ("Scripts" if os.name == "nt" else "bin") / name
        shown = run([str(exe), "--help"], cwd=empty, env=env).stdout
        assert shown.startswith("usage:") and flag in shown, (name, shown[:400])


# --------------------------------------------------------------------------- release files


def test_license_is_mit_as_pyproject_says() -> None:
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "Copyright (c) 2026 the jaxnav authors" in text
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert 'license = "MIT"' in pyproject and 'license-files = ["LICENSE"]' in pyproject


def test_citation_cites_the_software_and_the_paper() -> None:
    doc = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert doc["cff-version"] == "1.2.0" and doc["type"] == "software"
    assert doc["license"] == "MIT" and doc["title"] and doc["message"] and doc["authors"]
    paper = doc["preferred-citation"]
    assert paper["title"] == (
        "Generalization in Deep Reinforcement Learning for Robotic Navigation by Reward Shaping"
    )
    names = [a["family-names"] for a in paper["authors"]]
    assert names == ["Miranda", "Neto", "Freitas", "Mozelli"]
    assert paper["journal"] == "IEEE Transactions on Industrial Electronics"
    assert paper["year"] == 2024 and paper["volume"] == 71


def test_constraints_pin_the_dependencies_and_ci_uses_them() -> None:
    lines = [ln for ln in (ROOT / "constraints.txt").read_text().splitlines() if ln.strip()]
    pins = [ln for ln in lines if not ln.startswith("#")]
    assert all(re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*==[^\s=]+", p) for p in pins), pins
    names = {p.split("==")[0].lower().replace("_", "-") for p in pins}
    assert "jaxnav" not in names and len(names) == len(pins)
    assert {"jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "numpy", "pytest"} <= names
    assert {"ruff", "stable-baselines3", "rosbags", "tensorboardx", "gymnasium"} <= names
    ci = (ROOT / ".ci" / "run").read_text()
    assert "pip install --quiet -c constraints.txt -e '.[dev,sb3,deploy,tb]'" in ci
    assert "ruff check ." in ci and "python -m pytest -q" in ci
