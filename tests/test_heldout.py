"""The held-out suite (`jaxnav.heldout`): fixed, connected, varied, with its artefacts, loadable as
a map spec, and evaluated by `python -m jaxnav.experiments generalisation`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from jaxnav import heldout
from jaxnav.mapgen import RADII, Layout, check_connected, load_maps
from jaxnav.maps import MapError, map_from_array, square_clearance


@pytest.fixture(scope="module")
def suite():
    return heldout.suite_maps()


def test_the_suite_spans_sizes_resolutions_and_kinds_and_every_map_is_connected(suite) -> None:
    assert [m.name for m in suite] == list(heldout.NAMES)
    assert len(set(heldout.NAMES)) == len(heldout.NAMES)
    for spec, m in zip(heldout.SUITE, suite, strict=True):
        assert m.resolution == spec.resolution
        cols, rows = (round(v / spec.resolution) for v in spec.size_m)
        band = (m.shape[1] - cols) // 2  # the unknown band around the walled area
        assert band >= 1 and m.shape == (rows + 2 * band, cols + 2 * band)
        assert m.origin == (round(-band * spec.resolution, 6),) * 2
        check_connected(m)  # one free region for both robot radii
    sides = [max(s.size_m) for s in heldout.SUITE]
    assert min(sides) <= 15 and max(sides) >= 60
    assert {s.resolution for s in heldout.SUITE} == {0.03, 0.05, 0.1}
    assert {s.kind for s in heldout.SUITE} == set(heldout.LAYOUTS)


def test_a_suite_map_is_the_same_every_time(suite) -> None:
    again = heldout.suite_map(heldout.SUITE[0])
    np.testing.assert_array_equal(again.occupied, suite[0].occupied)


def test_tables_leave_thin_legs(suite) -> None:
    for spec, m in zip(heldout.SUITE, suite, strict=True):
        labels, count = ndimage.label(m.occupied)
        areas = np.bincount(labels.ravel())[1:]
        legs = int((areas * m.resolution**2 <= 0.1**2 + 1e-9).sum())  # at most 10 x 10 cm
        assert legs >= 2 * spec.tables, (spec.name, legs)


def test_broken_walls_let_the_sensor_through_but_not_the_robot() -> None:
    """A wall without doors splits a room in two: after the artefacts it has holes, some right
    through (a point passes), and it still splits the room for both robots."""
    through = 0
    for seed in range(6):
        lay = Layout(16.0, 12.0, 0.05)
        lay.vwall(8.0, 0.0, 12.0)
        occ, band = heldout.slam_artefacts(lay.occ, 0.05, np.random.default_rng(seed), 0, 0)
        assert occ[:band].all() and occ[-band:].all() and occ[:, :band].all()
        assert (lay.occ & ~occ[band:-band, band:-band]).any()  # wall cells were cut away
        through += ndimage.label(~occ)[1] == 1  # the halves meet through a hole
        clearance = square_clearance(map_from_array(occ, 0.05))
        for radius in RADII:
            assert ndimage.label(clearance > radius)[1] == 2
    assert through > 0


def test_fill_pockets_fills_what_a_robot_cannot_leave_and_nothing_else() -> None:
    occ = np.zeros((60, 60), bool)
    occ[[0, -1]] = occ[:, [0, -1]] = True
    occ[20:40, 20] = occ[20:40, 39] = occ[20, 20:40] = occ[39, 20:40] = True  # a closed box
    filled = heldout.fill_pockets(occ, 0.05)
    assert filled[30, 30]  # the inside of the box was a pocket
    check_connected(map_from_array(filled, 0.05))
    outside = ~np.pad(np.ones((20, 20), bool), 20)
    np.testing.assert_array_equal(filled[outside], occ[outside])


def test_heldout_specs_load_like_any_map_and_bad_names_are_named(suite) -> None:
    (m,) = load_maps([f"heldout:{heldout.NAMES[0]}"])
    np.testing.assert_array_equal(m.occupied, suite[0].occupied)
    assert [m.name for m in load_maps(["heldout:all"])] == list(heldout.NAMES)
    short = heldout.NAMES[1].removeprefix("heldout_")
    assert [m.name for m in load_maps([f"heldout:{short}"])] == [heldout.NAMES[1]]
    with pytest.raises(MapError, match="heldout:nowhere.*heldout_office_15m"):
        load_maps(["heldout:nowhere"])


def test_generalisation_evaluates_an_actor_on_suite_maps(tmp_path: Path, capsys) -> None:
    import jax

    from jaxnav import experiments as ex
    from jaxnav.agents import AgentConfig, make_agent
    from jaxnav.config import EnvConfig
    from jaxnav.export import export_actor

    agent = AgentConfig(hidden=(32, 32), batch_size=16)
    params = make_agent(agent).init(jax.random.PRNGKey(0), EnvConfig().obs_dim).actor_params
    actor = export_actor(params, agent, EnvConfig(), tmp_path / "actor.npz")
    name = heldout.NAMES[0]
    argv = ["generalisation", "--actor", str(actor), "--maps", name, "--trials", "2"]
    assert ex.main(argv) == 0
    out = capsys.readouterr()
    assert f"| {name} | 2 |" in out.out
    doc = json.loads((tmp_path / "eval_heldout.json").read_text())
    record = doc["maps"][name]
    assert record["trials"] == 2 and len(record["per_pair"]) == 15
    assert record["successes"] + record["collisions"] + record["timeouts"] == 2
    assert ex.main(["generalisation", "--actor", str(actor), "--maps", "nowhere"]) == 2
    assert "unknown held-out maps ['nowhere']" in capsys.readouterr().err
