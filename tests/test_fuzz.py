"""Hostile inputs, fuzzed (issue 6.3): pairs files, actor.npz files and the flags of train.py and
eval.py. Each may only succeed or raise our own error type (MapError, PolicyFileError, a clean
exit 2 with a message); none may hang, unpickle anything or leave files behind.

Examples per test come from the hypothesis profile (tests/conftest.py): `ci` by default, and
`--hypothesis-profile=long` (1000 cases each) by hand; README "Reliability" has the command.
The map loader's own fuzz test is in test_maps.py.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import pickle
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from jaxnav.maps import MapError, load_pairs
from jaxnav.policy_numpy import NumpyPolicy, PolicyFileError

ROOT = Path(__file__).resolve().parent.parent
MARKER_ENV = "JAXNAV_FUZZ_UNPICKLED"


# --------------------------------------------------------------------------- pairs files

NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**40), 10**40),
    st.text(max_size=4),
    st.none(),
    st.booleans(),
)
POINTS = st.one_of(
    st.lists(NUMBERS, min_size=0, max_size=4),
    NUMBERS,
    st.dictionaries(st.sampled_from(["x", "y"]), NUMBERS, max_size=2),
)


@st.composite
def pairs_text(draw) -> str:
    """A pairs YAML document: valid, with fields removed or replaced, or random text."""
    choice = draw(st.integers(0, 5))
    if choice == 0:
        return draw(st.text(max_size=120))
    entries = []
    for _ in range(draw(st.integers(0, 4))):
        entry: object = {"start": draw(POINTS), "goal": draw(POINTS)}
        if draw(st.integers(0, 2)) == 0:
            entry = {
                "start": [draw(st.floats(-50, 50)), draw(st.floats(-50, 50))],
                "goal": [draw(st.floats(-50, 50)), draw(st.floats(-50, 50))],
            }
        if draw(st.integers(0, 6)) == 0:
            entry = draw(NUMBERS)
        entries.append(entry)
    doc: object = {"pairs": entries}
    if choice == 1:
        doc = {draw(st.sampled_from(["pair", "Pairs", "pairs"])): draw(NUMBERS)}
    elif choice == 2:
        doc = entries
    text = yaml.safe_dump(doc)
    if draw(st.booleans()):
        pos = draw(st.integers(0, len(text)))
        junk = draw(st.sampled_from(["[", "{", ": :", "\t", "!!python/object:os.system", "*x"]))
        text = text[:pos] + junk + text[pos:]
    return text


@given(text=pairs_text())
def test_fuzz_pairs_file_gives_pairs_or_map_error(text: str) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "m.pairs.yaml"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        try:
            pairs = load_pairs(path)
        except MapError as err:
            assert err.path == str(path) and f"field '{err.field}'" in str(err)
        else:
            assert pairs.dtype == np.float64 and pairs.ndim == 3 and pairs.shape[1:] == (2, 2)
            assert len(pairs) >= 1 and np.isfinite(pairs).all()


# --------------------------------------------------------------------------- actor.npz


def _unpickled(path: str) -> None:
    """Called only if some loader unpickles our booby-trapped object array."""
    Path(path).write_text("unpickled")


class Trap:
    """An object whose unpickling writes the marker file named by $JAXNAV_FUZZ_UNPICKLED."""

    def __reduce__(self):
        return (_unpickled, (os.environ.get(MARKER_ENV, os.devnull),))


@pytest.fixture(scope="module")
def valid_actor(tmp_path_factory) -> dict[str, np.ndarray]:
    """The arrays of a real exported actor.npz (tiny SAC actor)."""
    import jax

    from jaxnav.agents import AgentConfig, make_agent
    from jaxnav.config import EnvConfig
    from jaxnav.export import export_actor

    cfg = AgentConfig(algo="sac", hidden=(8, 8))
    params = make_agent(cfg).init(jax.random.PRNGKey(0), EnvConfig().obs_dim).actor_params
    path = export_actor(params, cfg, EnvConfig(), tmp_path_factory.mktemp("actor") / "actor.npz")
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    NumpyPolicy.load(path)  # the starting point is valid
    return arrays


HOSTILE_ARRAYS = st.one_of(
    st.sampled_from(
        [
            np.zeros(0),
            np.zeros((3, 0, 2), np.float32),
            np.array(np.nan),
            np.array([np.inf, 1.0]),
            np.array("sac"),
            np.array(b"\xff" * 64),
            np.array([1 + 2j]),
            np.array(7, np.uint8),
            np.array(-1),
            np.array(2**62),
            np.ones((61, 8), np.float64),
            np.ones((8, 61), np.float32),
            np.zeros(3, dtype=[("a", "f4"), ("b", "i4")]),
            np.array(True),
        ]
    ),
    st.builds(
        lambda shape, dtype: np.zeros(shape, dtype),
        st.lists(st.integers(0, 5), max_size=3).map(tuple),
        st.sampled_from(["f4", "f8", "i4", "i8", "u1", "bool", "U4", "S4", "f2"]),
    ),
    st.just("object"),
)


SORTED_KEYS = [
    "algo", "obs_dim", "hidden", "v_max", "w_max", "obs_max_range", "obs_head_divisors",
    "action_low", "action_high", "num_beams", "beam_group", "fov_deg", "beam_angles_rad",
    "param_checksum", "weights_checksum", "format_version", "l0_kernel", "l0_bias", "l1_kernel",
    "l2_bias",
]  # fmt: skip
REPLACED_KEYS = [*SORTED_KEYS, "extra", "l9_kernel"]


@st.composite
def actor_edits(draw):
    """(keys to drop, {key: replacement or 'object'}, byte edits of the file, truncation)."""
    return (
        draw(st.lists(st.sampled_from(SORTED_KEYS), max_size=3)),
        draw(st.dictionaries(st.sampled_from(REPLACED_KEYS), HOSTILE_ARRAYS, max_size=3)),
        draw(st.lists(st.tuples(st.integers(0, 10**7), st.integers(0, 255)), max_size=3)),
        draw(st.one_of(st.none(), st.floats(0, 1))),
    )


def _write_hostile(path: Path, arrays: dict[str, np.ndarray], edits) -> None:
    drop, replace, flips, cut = edits
    arrays = {k: v for k, v in arrays.items() if k not in drop}
    for key, value in replace.items():
        arrays[key] = np.array([Trap(), 1], dtype=object) if isinstance(value, str) else value
    np.savez(path, **arrays)  # pickles object arrays: the hostile file
    data = bytearray(path.read_bytes())
    for pos, value in flips:
        data[pos % len(data)] = value
    if cut is not None:
        data = data[: int(len(data) * cut)]
    path.write_bytes(bytes(data))


@given(edits=actor_edits())
def test_fuzz_actor_npz_is_refused_without_unpickling(valid_actor, edits) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path, marker = Path(folder) / "actor.npz", Path(folder) / "unpickled"
        os.environ[MARKER_ENV] = str(marker)
        try:
            _write_hostile(path, valid_actor, edits)
            try:
                policy = NumpyPolicy.load(path)
            except PolicyFileError as err:
                assert str(path) in str(err)
            else:  # survived the edits (e.g. flips in zip padding): it must still work
                action = policy(np.zeros(policy.obs_dim))
                assert action.shape == (2,) and np.isfinite(action).all()
                assert 0.0 <= action[0] <= policy.v_max and abs(action[1]) <= policy.w_max
            assert not marker.exists(), "an object array was unpickled"
        finally:
            os.environ.pop(MARKER_ENV, None)


def test_object_array_trap_fires_when_unpickled(tmp_path: Path) -> None:
    """The trap above is live: loading it with pickling allowed writes the marker."""
    marker = tmp_path / "unpickled"
    os.environ[MARKER_ENV] = str(marker)
    try:
        np.savez(tmp_path / "a.npz", x=np.array([Trap()], dtype=object))
        with np.load(tmp_path / "a.npz", allow_pickle=True) as data:
            data["x"]
        assert marker.exists()
        marker.unlink()
        with pytest.raises(PolicyFileError, match="object"):
            NumpyPolicy.load(tmp_path / "a.npz")
        assert not marker.exists()
    finally:
        os.environ.pop(MARKER_ENV, None)
    assert pickle.loads(pickle.dumps(1)) == 1 and zipfile.is_zipfile(tmp_path / "a.npz")


# --------------------------------------------------------------------------- CLI flags

MAP_VALUES = [
    "maps/train_small.yaml",
    "maps/missing.yaml",
    "README.md",  # a file that is not a map
    "maps/train_small.pgm",
    "procedural:rooms:seed=2",
    "procedural:caves",
    "procedural:boxes:count=0",
    "procedural:boxes:size=x",
    "procedural",
    "",
]
INT_VALUES = ["0", "-1", "1", "3", "17", "256", "2147483648", "10**9", "1e3", "nan", "", "x"]
FLOAT_LIKE = ["0.5", "-0.0", "inf", "nan", "1,5"]
TRAIN_FLAGS = {
    "--preset": ["default", "smoke", "paper", "fast", ""],
    "--algo": ["sac", "td3", "ppo", "SAC"],
    "--reward": ["ours", "cimurs", "cimurs_code", "hu", "grando", "none", "OURS", ""],
    "--maps": MAP_VALUES,
    "--map-schedule": ["per-robot", "global", "random"],
    "--fidelity": ["default", "realistic", "real"],
    "--num-envs": INT_VALUES,
    "--total-steps": INT_VALUES,
    "--total-episodes": INT_VALUES,
    "--updates-per-iter": INT_VALUES,
    "--batch-size": INT_VALUES,
    "--buffer-size": INT_VALUES,
    "--warmup-steps": INT_VALUES,
    "--hidden": ["256 256", "0", "-4 8", "8", "x", ""],
    "--delayed-reward": ["True", "False", "maybe"],
    "--delayed-horizon": INT_VALUES,
    "--seed": INT_VALUES,
    "--log-every": INT_VALUES,
    "--checkpoint-every": INT_VALUES,
    "--keep-checkpoints": INT_VALUES,
    "--eval-maps": MAP_VALUES,
    "--eval-every": INT_VALUES,
    "--periodic-eval-trials": INT_VALUES,
    "--eval-trials": INT_VALUES,
    "--num-processes": ["0", "-2", "x"],
    "--process-id": ["-1", "5"],
    "--light-checkpoints": [None],
    "--env.max-range": ["10", "0", "-1", "nan", "x"],
    "--env.goal-radius": ["0.3", "0", "inf"],
    "--agent.critic-lr": ["1e-4", "0", "-1", "nan"],
    "--agent.gamma": ["0.99", "1.5", "nan"],
    "--agent.tau": ["0.005", "2"],
    "--env.reward-constants.r-arrive": ["120", "nan", "x"],
    "--env.reward-constants.c-d": ["3"],
    "--resume": ["no_such_run"],
    "--bogus-flag": ["1", None],
    "-x": [None],
}
EVAL_FLAGS = {
    "--run": ["runs/none", "", "maps"],
    "--checkpoint": INT_VALUES,
    "--actor": ["actor.npz", "maps/train_small.yaml", "", "README.md"],
    "--map": MAP_VALUES,
    "--pairs": ["maps/test_1.pairs.yaml", "maps/missing.pairs.yaml", "README.md", ""],
    "--trials": INT_VALUES,
    "--seed": [*INT_VALUES, "4294967296"],
    "--max-steps": INT_VALUES,
    "--fidelity": ["default", "realistic", "real"],
    "--render-trials": INT_VALUES,
    "--render": [None],
    "--frobnicate": [None, "2"],
    **{f"--{k}": FLOAT_LIKE for k in ("trials", "seed")},
}


@st.composite
def argv_for(draw, flags: dict[str, list]) -> list[str]:
    argv: list[str] = []
    for flag in draw(st.lists(st.sampled_from(sorted(flags)), max_size=6)):
        value = draw(st.sampled_from(flags[flag]))
        argv.append(flag)
        if value is not None:
            argv.extend(value.split(" ") if " " in value else [value])
    return argv


def _run_cli(main, argv: list[str]) -> int:
    """main(argv) with stdout/stderr captured: its status, tyro's SystemExit code included."""
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        try:
            return main(argv)
        except SystemExit as exit_:
            return exit_.code if isinstance(exit_.code, int) else 2


def _files_under(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def cli_sandbox(tmp_path_factory, valid_actor):
    """A scratch working directory with maps/, README.md and a valid actor.npz, so relative
    paths resolve there and any output lands there; jax.distributed is never really started."""
    import jax

    folder = tmp_path_factory.mktemp("cli")
    (folder / "maps").symlink_to(ROOT / "maps")
    (folder / "README.md").symlink_to(ROOT / "README.md")
    np.savez(folder / "actor.npz", **valid_actor)
    collectives = jax.config.jax_cpu_collectives_implementation
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(folder)
        mp.setattr(jax.distributed, "initialize", lambda *a, **k: None)
        yield folder
    jax.config.update("jax_cpu_collectives_implementation", collectives)


@given(argv=argv_for(TRAIN_FLAGS))
def test_fuzz_train_flags_fail_cleanly_before_compiling(cli_sandbox, argv: list[str]) -> None:
    import jaxnav.cli.train as cli_train
    import jaxnav.run.loop as run_loop

    folder = cli_sandbox
    before = set(_files_under(folder))
    reached = []

    def fake_train(cfg, args, run_dir, **kwargs):
        # Everything checked before compiling has passed: the config is consistent.
        assert cfg.num_envs >= 1 and cfg.agent.batch_size <= cfg.buffer_size
        assert all(m.occupied.ndim == 2 for m in kwargs["maps"])
        reached.append(run_dir)
        return 0

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(run_loop, "train", fake_train)
        status = _run_cli(cli_train.main, argv)
    assert status in (0, 2), (argv, status)
    assert bool(reached) == (status == 0 and "--help" not in argv), (argv, status)
    assert set(_files_under(folder)) == before, f"{argv} left files before training started"


@given(argv=argv_for(EVAL_FLAGS))
def test_fuzz_eval_flags_fail_cleanly_before_compiling(cli_sandbox, argv: list[str]) -> None:
    import jaxnav.cli.eval as cli_eval
    import jaxnav.run.evaluate as run_evaluate

    folder = cli_sandbox
    before = set(_files_under(folder))
    reached = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(run_evaluate, "evaluate", lambda p: reached.append(p) or {"maps": {}})
        status = _run_cli(cli_eval.main, argv)
    assert status in (0, 2), (argv, status)
    assert bool(reached) == (status == 0), (argv, status)
    assert set(_files_under(folder)) == before, f"{argv} left files behind"
    for p in reached:
        assert p.cfg.trials >= 1 and p.maps and math.isfinite(p.env_cfg.max_range)


# --------------------------------------------------------------------------- config.json

JSON_LEAVES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**12), 10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6),
    st.lists(st.integers(-3, 600), max_size=3),
)


def _config_document() -> dict:
    """A real config.json document (the smoke preset's), as `train.py` writes it."""
    import json

    from jaxnav.config import PRESETS, config_to_dict

    smoke = PRESETS["smoke"]
    return json.loads(
        json.dumps(
            {
                "train": config_to_dict(smoke.train),
                "run": config_to_dict(smoke.run),
                "preset": "smoke",
                "fidelity": "default",
                "run_format": 1,
            }
        )
    )


def _paths(doc: object, prefix: tuple = ()) -> list[tuple]:
    """Every key path of a nested dict document."""
    if not isinstance(doc, dict):
        return []
    out = []
    for key, value in doc.items():
        out.append((*prefix, key))
        out += _paths(value, (*prefix, key))
    return out


@st.composite
def config_edits(draw) -> object:
    """A config.json document with fields replaced, removed or added, or not JSON at all."""
    doc = _config_document()
    if draw(st.integers(0, 9)) == 0:
        return draw(st.one_of(st.text(max_size=60), st.binary(max_size=60)))
    paths = _paths(doc)
    for _ in range(draw(st.integers(1, 4))):
        path = draw(st.sampled_from(paths))
        parent = doc
        for key in path[:-1]:
            parent = parent.get(key) if isinstance(parent, dict) else None
        if not isinstance(parent, dict):
            continue
        action = draw(st.integers(0, 3))
        if action == 0:
            parent.pop(path[-1], None)
        elif action == 1:
            parent[draw(st.text(max_size=8))] = draw(JSON_LEAVES)
        else:
            parent[path[-1]] = draw(JSON_LEAVES)
    return doc


@given(doc=config_edits())
def test_fuzz_config_json_gives_configs_or_config_error(doc: object) -> None:
    """A damaged run folder's config.json reads as valid configs or raises ConfigError naming
    config.json (its callers name the folder: `cannot resume RUN: ...`, `--run: ...`); never
    another exception."""
    import json

    from jaxnav.config import ConfigError, RunConfig, TrainConfig
    from jaxnav.run.folder import read_config

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "config.json"
        if isinstance(doc, bytes):
            path.write_bytes(doc)
        else:
            path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
        try:
            saved = read_config(Path(tmp))
        except ConfigError as err:
            assert "config.json" in str(err), err
            return
    assert isinstance(saved.train, TrainConfig) and isinstance(saved.run, RunConfig)
