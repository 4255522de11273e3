"""Checkpoints: exact round trip, exact resume, keep-k, corruption fallback (truncation, bit flips
in data, manifest and metadata), unfinished writes, the fault hook, shape checks, light, and the
actor-only restore of evaluations."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.agents import AgentConfig, make_agent
from jaxnav.checkpoint import FORMAT, Checkpointer, CheckpointError, _json_digest, restore_actor
from jaxnav.config import EnvConfig
from jaxnav.export import param_checksum
from jaxnav.mapgen import room_with_boxes
from jaxnav.training import TrainConfig, make_train

# After a failed read (a corrupt checkpoint), tensorstore futures still in flight finish on
# orbax's already closed event loop; harmless, but pytest reports it as an unraisable exception.
pytestmark = pytest.mark.filterwarnings(
    r"ignore:(?s).*Event loop is closed:pytest.PytestUnraisableExceptionWarning"
)

CFG = TrainConfig(
    env=EnvConfig(max_steps=50),
    agent=AgentConfig(hidden=(32, 32), batch_size=32),
    num_envs=8,
    buffer_size=2048,
    warmup_steps=64,
)


@pytest.fixture(scope="module")
def room():
    return room_with_boxes(6.0, 6.0, n_boxes=2, seed=3)


@pytest.fixture(scope="module")
def trained(room):
    """(trainer, runner after 10 iterations): past warm-up, so buffer and optimisers are live."""
    trainer = make_train(CFG, maps=[room])
    runner, _ = trainer.run(trainer.init(jax.random.PRNGKey(0)), 10)
    return trainer, runner


def copy(tree):
    """Fresh buffers for every leaf (`run` donates its input)."""
    return jax.tree_util.tree_map(jnp.copy, tree)


def assert_same(a, b) -> None:
    """Same structure, and every leaf equal in dtype, shape and value."""
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for x, y in zip(la, lb, strict=True):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and np.array_equal(x, y)


def meta(step: int) -> dict:
    return {"iteration": step, "env_steps": step * CFG.num_envs, "version": "test"}


def _rewrite_manifest(step_dir: Path, edit) -> None:
    """Apply `edit(manifest)` to a step's manifest and re-sign it, so only the edit is wrong."""
    manifest_file = step_dir / "manifest" / "metadata"
    manifest = json.loads(manifest_file.read_text())
    edit(manifest)
    del manifest["manifest_sha256"]
    manifest["manifest_sha256"] = _json_digest(manifest)
    manifest_file.write_text(json.dumps(manifest))


def test_save_restore_round_trip(trained, tmp_path: Path) -> None:
    trainer, runner = trained
    assert int(runner.replay.size) == 10 and np.asarray(runner.replay.obs).any()
    with Checkpointer(tmp_path / "ck") as ck:
        ck.save(10, runner, meta(10))
        assert ck.all_steps() == [10] and ck.latest_step() == 10
        template = trainer.init(jax.random.PRNGKey(99))
        restored, metadata = ck.restore(like=template)
    assert metadata == meta(10)
    assert_same(restored, runner)
    assert restored.key.dtype == jnp.uint32


def test_resume_is_exact(trained, room, tmp_path: Path) -> None:
    trainer, runner = trained
    with Checkpointer(tmp_path / "ck") as ck:
        ck.save(10, runner, meta(10))
    uninterrupted, _ = trainer.run(copy(runner), 10)

    fresh = make_train(CFG, maps=[room])  # as a new process would build it
    with Checkpointer(tmp_path / "ck") as ck:
        resumed, metadata = ck.restore(like=fresh.init(jax.random.PRNGKey(5)))
    assert metadata["iteration"] == 10
    resumed, _ = fresh.run(resumed, 10)
    assert int(resumed.iteration) == 20
    assert param_checksum(resumed.agent.actor_params) == param_checksum(
        uninterrupted.agent.actor_params
    )
    assert_same(resumed, uninterrupted)


def test_keep_last_k(trained, tmp_path: Path) -> None:
    _, runner = trained
    with Checkpointer(tmp_path, keep=2) as ck:
        for step in (1, 2, 3):
            ck.save(step, runner, meta(step))
        assert ck.all_steps() == [2, 3] and ck.latest_step() == 3
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_dir()) == ["2", "3"]


def test_saving_an_existing_step_replaces_it_and_later_ones(trained, tmp_path: Path) -> None:
    _, runner = trained
    with Checkpointer(tmp_path) as ck:
        for step in (1, 2, 3):
            ck.save(step, runner, meta(step))
        ck.save(2, runner.replace(episodes=runner.episodes + 7), {"rewritten": True})
        assert ck.all_steps() == [1, 2]
        restored, metadata = ck.restore(like=runner)
    assert metadata == {"rewritten": True} and int(restored.episodes) == int(runner.episodes) + 7


def _biggest_data_file(step_dir: Path) -> Path:
    files = [p for p in (step_dir / "state").rglob("*") if p.is_file() and "d" in p.parts]
    return max(files, key=lambda p: p.stat().st_size)


def _flip_bit(path: Path, at: int, bit: int = 0x01) -> None:
    data = bytearray(path.read_bytes())
    data[at] ^= bit
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    "damage",
    ["truncate", "overwrite", "checksum", "bitflip", "bitflip-manifest", "bitflip-metadata"],
)
def test_corrupt_newest_falls_back(trained, tmp_path: Path, caplog, damage: str) -> None:
    _, runner = trained
    with Checkpointer(tmp_path) as ck:
        ck.save(1, runner, meta(1))
        ck.save(2, runner.replace(iteration=runner.iteration + 1), meta(2))
    victim = _biggest_data_file(tmp_path / "2")
    data = victim.read_bytes()
    manifest_file = tmp_path / "2" / "manifest" / "metadata"
    if damage == "checksum":  # data that still decodes but is not what was written
        manifest = json.loads(manifest_file.read_text())
        manifest["fields"]["replay.reward"]["sha256"] = "0" * 64
        manifest_file.write_text(json.dumps(manifest))
    elif damage == "truncate":
        victim.write_bytes(data[: len(data) // 2])
    elif damage == "overwrite":
        middle = len(data) // 2
        victim.write_bytes(data[:middle] + bytes(255 - b for b in data[middle:]))
    elif damage == "bitflip":  # one bit in the middle of the largest array file
        _flip_bit(victim, len(data) // 2)
    elif damage == "bitflip-manifest":  # still valid JSON: a recorded shape 32 reads 22
        text = manifest_file.read_bytes()
        _flip_bit(manifest_file, text.index(b'"shape": [32') + len(b'"shape": ['))
    else:  # bitflip-metadata: still valid JSON, iteration 2 reads 3
        metadata_file = tmp_path / "2" / "metadata" / "metadata"
        _flip_bit(metadata_file, metadata_file.read_bytes().index(b'"iteration": 2') + 13)
        assert json.loads(metadata_file.read_text())["iteration"] == 3
    with Checkpointer(tmp_path) as ck, caplog.at_level(logging.WARNING, "jaxnav.checkpoint"):
        restored, metadata = ck.restore(like=runner)
        assert metadata == meta(1)
        assert_same(restored, runner)
        assert any(str(tmp_path / "2") in r.getMessage() for r in caplog.records)
        assert len(ck.skipped) == 1 and ck.skipped[0].startswith(str(tmp_path / "2"))
        with pytest.raises(CheckpointError, match=str(tmp_path / "2")):
            ck.restore(2, like=runner)  # an explicit step never falls back
    _biggest_data_file(tmp_path / "1").write_bytes(b"")
    with Checkpointer(tmp_path) as ck, pytest.raises(CheckpointError, match="no usable"):
        ck.restore(like=runner)


@pytest.mark.parametrize("name", ["2.orbax-checkpoint-tmp", "2.orbax-checkpoint-tmp-1234567890"])
def test_unfinished_write_is_ignored_and_removed(trained, tmp_path: Path, caplog, name) -> None:
    _, runner = trained
    with Checkpointer(tmp_path) as ck:
        ck.save(1, runner, meta(1))
    crashed = tmp_path / name  # what a crash mid-write leaves (orbax >= 0.11 / older names)
    (crashed / "state").mkdir(parents=True)
    (crashed / "state" / "_METADATA").write_text("{")
    with caplog.at_level(logging.WARNING, "jaxnav.checkpoint"), Checkpointer(tmp_path) as ck:
        assert not crashed.exists()
        assert any(str(crashed) in r.getMessage() for r in caplog.records)
        assert ck.all_steps() == [1]
        _, metadata = ck.restore(like=runner)
        ck.save(2, runner, meta(2))  # the same step can be written again
        assert ck.all_steps() == [1, 2]
    assert metadata == meta(1)


def test_fault_hook_pauses_inside_the_write(trained, tmp_path: Path, monkeypatch) -> None:
    _, runner = trained
    marker = tmp_path / "paused"
    monkeypatch.setenv("JAXNAV_FAULT", "pause-after-chunk:1, pause-in-checkpoint-write:2")
    monkeypatch.setenv("JAXNAV_FAULT_MARKER", str(marker))
    monkeypatch.setenv("JAXNAV_FAULT_PAUSE_S", "0")
    with Checkpointer(tmp_path / "ck") as ck:
        ck.save(1, runner, meta(1))
        assert not marker.exists()  # armed for another step only
        ck.save(2, runner, meta(2))
        assert marker.read_text().startswith("pause-in-checkpoint-write:2 ")
        assert ck.all_steps() == [1, 2]  # after the pause the write completes normally
        _, metadata = ck.restore(like=runner)
    assert metadata == meta(2)


def test_a_newer_manifest_format_is_refused(trained, tmp_path: Path) -> None:
    _, runner = trained
    with Checkpointer(tmp_path) as ck:
        ck.save(1, runner, meta(1))
    _rewrite_manifest(tmp_path / "1", lambda manifest: manifest.update(format=FORMAT + 1))
    with Checkpointer(tmp_path) as ck, pytest.raises(CheckpointError, match="newer"):
        ck.restore(like=runner)


def test_template_mismatch_names_the_field(trained, room, tmp_path: Path) -> None:
    _, runner = trained
    with Checkpointer(tmp_path) as ck:
        ck.save(1, runner, meta(1))
        ck.save(2, runner, meta(2))
        small = make_train(CFG.replace(num_envs=4), maps=[room])
        like = jax.eval_shape(small.init, jax.random.PRNGKey(0))
        with pytest.raises(CheckpointError, match=r"2 does not fit.*field 'obs'"):
            ck.restore(like=like)
        wrong_dtype = runner.replace(iteration=jax.ShapeDtypeStruct((), jnp.float32))
        with pytest.raises(CheckpointError, match="field 'iteration'.*int32.*float32"):
            ck.restore(like=wrong_dtype)


def test_light_checkpoint_restores_an_empty_buffer(trained, tmp_path: Path, caplog) -> None:
    trainer, runner = trained
    with Checkpointer(tmp_path) as ck, caplog.at_level(logging.WARNING, "jaxnav.checkpoint"):
        ck.save(10, runner, meta(10), light=True)
        restored, metadata = ck.restore(like=jax.eval_shape(trainer.init, jax.random.PRNGKey(1)))
    assert metadata == meta(10)
    assert any("not match" in r.getMessage() for r in caplog.records)
    assert int(restored.replay.size) == 0 and int(restored.replay.ptr) == 0
    for got, want in zip(
        jax.tree_util.tree_leaves(restored.replay),
        jax.tree_util.tree_leaves(runner.replay),
        strict=True,
    ):
        assert got.shape == want.shape and got.dtype == want.dtype and not np.asarray(got).any()
    assert_same(restored.replace(replay=runner.replay), runner)
    stored = sum(p.stat().st_size for p in (tmp_path / "10").rglob("*") if p.is_file())
    assert stored < runner.replay.obs.nbytes  # the buffer really was left out


def _forge_field_digest(step_dir: Path, field: str) -> None:
    """Record a wrong SHA-256 for one field, with the manifest's own digest kept valid."""
    _rewrite_manifest(step_dir, lambda manifest: manifest["fields"][field].update(sha256="0" * 64))


def test_prefix_restore_reads_and_verifies_only_that_part(trained, tmp_path: Path) -> None:
    """eval.py's actor-only restore: the actor comes back exact, a bad replay buffer does not
    matter to it (so it is not read), a bad actor field falls back to the step before."""
    _, runner = trained
    actor = runner.agent.actor_params
    like = jax.eval_shape(lambda: actor)
    with Checkpointer(tmp_path) as ck:
        ck.save(1, runner, meta(1))
        ck.save(2, runner, meta(2))
        with pytest.raises(ValueError, match="read-only"):
            ck.restore(like=like, prefix="agent.actor_params")
    _forge_field_digest(tmp_path / "2", "replay.reward")
    with Checkpointer(tmp_path, read_only=True) as ck:
        got, metadata = ck.restore(like=like, prefix="agent.actor_params")
        assert metadata == meta(2) and ck.skipped == []
        assert_same(got, actor)
        _, metadata = ck.restore(like=runner)  # the whole runner does check the buffer
        assert metadata == meta(1) and len(ck.skipped) == 1
    actor_field = next(
        n
        for n in json.loads((tmp_path / "2" / "manifest" / "metadata").read_text())["fields"]
        if n.startswith("agent.actor_params.")
    )
    _forge_field_digest(tmp_path / "2", actor_field)
    with Checkpointer(tmp_path, read_only=True) as ck:
        got, metadata = ck.restore(like=like, prefix="agent.actor_params")
        assert metadata == meta(1) and len(ck.skipped) == 1 and actor_field in ck.skipped[0]
        assert_same(got, actor)


def _drop_replay(step_dir: Path) -> None:
    """Delete every array of the replay buffer from a step's `state` item (an OCDBT database)."""
    import tensorstore as ts

    kv = ts.KvStore.open({"driver": "ocdbt", "base": f"file://{step_dir}/state/"}).result()
    kv.delete_range(ts.KvStore.KeyRange("replay.", "replay/")).result()


def test_restore_actor_reads_the_actor_alone(trained, tmp_path: Path) -> None:
    """`restore_actor` (eval.py's restore): the actor comes back exact on a template of the
    agent's init shapes from a step whose replay buffer was deleted (so it is not read), and
    names the step it read; missing folders and steps are errors naming them."""
    _, runner = trained
    actor = runner.agent.actor_params
    agent = make_agent(CFG.agent, CFG.env)
    key = jax.ShapeDtypeStruct((2,), jnp.uint32)
    like = jax.eval_shape(lambda k: agent.init(k, CFG.env.obs_dim), key).actor_params
    with Checkpointer(tmp_path) as ck:
        ck.save(1, runner, meta(1))
        ck.save(2, runner, meta(2))
    _drop_replay(tmp_path / "2")
    with Checkpointer(tmp_path, read_only=True) as ck:  # the whole runner needs the buffer
        with pytest.raises(CheckpointError, match=r"/2: data unreadable.*replay\."):
            ck.restore(2, like=runner)
    for step in (None, 2):
        got = restore_actor(tmp_path, step, like)
        assert (got.step, got.metadata, got.skipped) == (2, meta(2), [])
        assert_same(got.params, actor)
        assert param_checksum(got.params) == param_checksum(actor)
    with pytest.raises(CheckpointError, match=r"7: no such checkpoint \(have \[1, 2\]\)"):
        restore_actor(tmp_path, 7, like)
    with pytest.raises(CheckpointError, match="nowhere: no such checkpoint folder"):
        restore_actor(tmp_path / "nowhere", None, like)
