"""jaxnav.deploy: the JAX-free controller, its scanner checks, the ROS 2 example and bag replay."""

from __future__ import annotations

import ast
import csv
import math
import subprocess
import sys
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxnav import deploy
from jaxnav.agents import AgentConfig, make_agent
from jaxnav.config import EnvConfig
from jaxnav.deploy import Controller, Scan, ScannerMismatchWarning
from jaxnav.export import export_actor
from jaxnav.policy_numpy import NumpyPolicy

ROOT = Path(__file__).resolve().parent.parent
ENV_CFG = EnvConfig(control_dt=0.25, goal_radius=0.4)  # not the defaults: must come from the file
FOV = math.radians(ENV_CFG.fov_deg)
TRAINED_MIN, TRAINED_INC = -FOV / 2, FOV / (ENV_CFG.num_beams - 1)
GOAL = (4.0, 2.0)


@pytest.fixture(scope="module")
def actor(tmp_path_factory) -> Path:
    """An exported SAC actor (small, weights perturbed so its outputs vary with the input)."""
    cfg = AgentConfig(algo="sac", hidden=(32, 32))
    params = make_agent(cfg, ENV_CFG).init(jax.random.PRNGKey(0), ENV_CFG.obs_dim).actor_params
    leaves, treedef = jax.tree_util.tree_flatten(params)
    keys = jax.random.split(jax.random.PRNGKey(1), len(leaves))
    leaves = [x + 0.2 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys, strict=True)]
    params = jax.tree_util.tree_unflatten(treedef, leaves)
    return export_actor(params, cfg, ENV_CFG, tmp_path_factory.mktemp("actor") / "actor.npz")


@pytest.fixture(scope="module")
def bare_actor(actor, tmp_path_factory) -> Path:
    """The same actor without the optional `control_dt` and `goal_radius` metadata."""
    with np.load(actor, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files if k not in ("control_dt", "goal_radius")}
    path = tmp_path_factory.mktemp("bare") / "actor.npz"
    np.savez(path, **arrays)
    return path


def trained_scan(ranges=None, range_max: float = 30.0, range_min: float = 0.05) -> Scan:
    """A scan with exactly the trained beam layout (684 beams over 270 deg)."""
    if ranges is None:
        ranges = np.full(ENV_CFG.num_beams, np.inf)
    return Scan(np.asarray(ranges, np.float32), TRAINED_MIN, TRAINED_INC, range_min, range_max)


def random_inputs(rng: np.random.Generator):
    """(scan ranges [684], pose, velocity, goal) drawn at random."""
    ranges = rng.uniform(0.3, 25.0, ENV_CFG.num_beams)
    ranges[rng.random(ENV_CFG.num_beams) < 0.1] = np.inf
    pose = (rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi))
    velocity = (rng.uniform(0, 0.5), rng.uniform(-1, 1))
    goal = (rng.uniform(-8, 8), rng.uniform(-8, 8))
    return ranges, pose, velocity, goal


# ---------------------------------------------------------------------------- the controller


def test_import_is_jax_free_and_help_documents_every_flag() -> None:
    code = "import sys, jaxnav.deploy, jaxnav.planning; assert 'jax' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
    out = subprocess.run(
        [sys.executable, "-m", "jaxnav.deploy", "--help"],
        check=True,
        capture_output=True,
        text=True,
        cwd=ROOT,
    ).stdout
    for flag in ("replay", "BAG", "--actor", "--goal X Y", "--scan-topic", "--odom-topic", "--out"):
        assert flag in out


def test_period_and_goal_radius_come_from_the_metadata(actor, bare_actor) -> None:
    c = Controller.load(actor)
    assert (c.period_s, c.period_from_metadata, c.goal_radius_m) == (0.25, True, 0.4)
    assert (c.v_max, c.w_max, c.max_range_m, c.num_beams) == (0.5, 1.0, 20.0, 684)
    assert c.fov_deg == pytest.approx(270.0)
    bare = Controller.load(bare_actor)
    assert (bare.period_s, bare.period_from_metadata, bare.goal_radius_m) == (0.5, False, 0.5)
    assert Controller.load(bare_actor, goal_radius_m=0.1).goal_radius_m == 0.1
    assert deploy.DEFAULT_PERIOD_S == EnvConfig().control_dt


def test_matching_scanner_equals_numpy_policy(actor) -> None:
    policy, c = NumpyPolicy.load(actor), Controller.load(actor)
    rng = np.random.default_rng(0)
    outs = []
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a scanner with the trained layout and >= 20 m: silent
        for _ in range(40):
            ranges, pose, velocity, goal = random_inputs(rng)
            scan = trained_scan(ranges)
            goal_robot = deploy.goal_in_robot_frame(pose, goal)
            obs = policy.observation_from_scan(
                scan.ranges, TRAINED_MIN, TRAINED_INC, goal_robot, velocity, scan.range_max
            )
            np.testing.assert_array_equal(c.observation(scan, pose, velocity, goal), obs)
            v, w = c.command(scan, pose, velocity, goal)
            if not c.arrived(pose, goal):
                assert (v, w) == tuple(policy(obs))
            assert 0.0 <= v <= c.v_max and -c.w_max <= w <= c.w_max
            outs.append((v, w))
    outs = np.array(outs)
    assert np.ptp(outs[:, 0]) > 0.01 and np.ptp(outs[:, 1]) > 0.01  # it does drive


def test_goal_is_taken_into_the_robot_frame(actor) -> None:
    c = Controller.load(actor)
    obs = c.observation(trained_scan(), (1.0, 0.0, math.pi / 2), (0.0, 0.0), (1.0, 3.0))
    assert obs[0] == pytest.approx(3.0 / 20.0) and obs[1] == pytest.approx(0.0, abs=1e-7)
    obs = c.observation(trained_scan(), (0.0, 0.0, math.pi / 2), (0.0, 0.0), (2.0, 0.0))
    assert obs[1] == pytest.approx(-0.5)  # goal on the right: bearing -pi/2
    for yaw in (-3.0, -1.0, 0.0, 0.5, 2.9):
        q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
        assert deploy.yaw_from_quaternion(*q) == pytest.approx(yaw)


def test_velocity_none_feeds_the_last_command(actor) -> None:
    c = Controller.load(actor)
    first = c.command(trained_scan(), (0.0, 0.0, 0.0), None, GOAL)
    assert c.last_command == first
    obs = c.observation(trained_scan(), (0.0, 0.0, 0.0), None, GOAL)
    np.testing.assert_allclose(obs[2:4], [first[0] / 0.5, first[1] / 1.0], rtol=1e-6)


def test_360_beam_360_degree_scanner_is_resampled(actor) -> None:
    c = Controller.load(actor)
    f = lambda a: 2.0 + np.cos(3.0 * a)  # metres, smooth in the angle
    inc = 2 * math.pi / 360
    trained = np.linspace(TRAINED_MIN, -TRAINED_MIN, 684)
    want = f(trained).reshape(57, 12).min(axis=1) / 20.0
    obs = {}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # full coverage, 25 m: no warning
        for start in (-math.pi, 0.0):  # -pi..pi and 0..2pi scanners
            angles = start + inc * np.arange(360)
            scan = Scan(f(angles), start, inc, 0.05, 25.0)
            obs[start] = c.observation(scan, (0.0, 0.0, 0.0), (0.0, 0.0), GOAL)
            c.command(scan, (0.0, 0.0, 0.0), (0.0, 0.0), GOAL)
    # nearest of 1-degree beams: off by <= 0.5 deg, |f'| <= 3 m/rad -> <= 0.026 m = 0.0013
    np.testing.assert_allclose(obs[-math.pi][4:], want, atol=0.0014)
    np.testing.assert_allclose(obs[0.0], obs[-math.pi], atol=1e-6)


def test_180_degree_scanner_fills_and_warns_once(actor) -> None:
    c = Controller.load(actor)
    inc = math.pi / 359
    scan = Scan(np.ones(360), -math.pi / 2, inc, 0.05, 30.0)
    with pytest.warns(ScannerMismatchWarning) as record:
        for _ in range(3):
            c.command(scan, (0.0, 0.0, 0.0), (0.1, 0.0), GOAL)
    obs = c.observation(scan, (0.0, 0.0, 0.0), (0.1, 0.0), GOAL)
    trained = np.linspace(TRAINED_MIN, -TRAINED_MIN, 684)
    covered = np.abs(trained) <= math.pi / 2 + inc / 2
    # covered beams read 1 m; the others the scanner's maximum min(30, 20) = 20 m (normalised 1)
    want = np.where(covered, 1.0, 20.0).reshape(57, 12).min(axis=1) / 20.0
    np.testing.assert_allclose(obs[4:], want, rtol=1e-6)
    assert np.flatnonzero(covered)[[0, -1]].tolist() == [114, 569]
    assert len(record) == 1
    text = str(record[0].message)
    for part in (
        "180.0 deg (-90.0 to 90.0 deg)",
        "270.0 deg (-135.0 to 135.0 deg)",
        "trained beams 0-113 and 570-683 (228 of 684)",
        "maximum range 20 m (= 1 normalised, as a beam with no return)",
        "beams 114-569 take the nearest scan beam",
        "groups 0-8 and 48-56 (18 of 57) are blind and 9 and 47 partly blind",
    ):
        assert part in text, (part, text)


def test_short_range_scanner_warns_once_with_what_the_policy_sees(actor) -> None:
    c = Controller.load(actor)
    scan = trained_scan(range_max=3.5)  # an open room: every beam without a return
    with pytest.warns(ScannerMismatchWarning) as record:
        for _ in range(3):
            c.command(scan, (0.0, 0.0, 0.0), (0.0, 0.0), GOAL)
    assert len(record) == 1
    text = str(record[0].message)
    for part in ("range_max 3.5 m", "the 20 m", "3.5/20 = 0.175", "simulator reads 1.0"):
        assert part in text, (part, text)
    obs = c.observation(scan, (0.0, 0.0, 0.0), (0.0, 0.0), GOAL)
    np.testing.assert_allclose(obs[4:], 0.175, rtol=1e-6)


def test_both_problems_warn_once_each(actor) -> None:
    c = Controller.load(actor)
    scan = Scan(np.full(360, np.inf), -math.pi / 2, math.pi / 359, 0.05, 3.5)
    with pytest.warns(ScannerMismatchWarning) as record:
        for _ in range(3):
            c.command(scan, (0.0, 0.0, 0.0), (0.0, 0.0), GOAL)
    texts = sorted(str(r.message) for r in record)
    assert len(texts) == 2 and "range_max 3.5 m" in texts[1] and "180.0 deg" in texts[0]
    assert "scanner's maximum range 3.5 m (= 0.175 normalised" in texts[0]
    assert "like a wall 3.5 m away" in texts[1] and "--env.max-range 3.5" in texts[1]
    assert set(c.scanner_problems(scan)) == {"range", "fov"}
    assert c.scanner_problems(trained_scan(range_max=20.0)) == {}


def test_invalid_readings(actor) -> None:
    ranges = np.full(684, 10.0)
    ranges[0], ranges[12], ranges[24], ranges[36] = 0.01, np.nan, -np.inf, np.inf
    scan = trained_scan(ranges, range_max=30.0, range_min=0.05)
    obs = Controller.load(actor).observation(scan, (0, 0, 0), (0, 0), GOAL)
    np.testing.assert_allclose(obs[4:8], [0.0, 0.0, 0.0, 0.5], atol=1e-7)  # below min -> 0
    dropped = Controller.load(actor, nan_range=1e3).observation(scan, (0, 0, 0), (0, 0), GOAL)
    np.testing.assert_allclose(dropped[4:8], [0.5, 0.5, 0.0, 0.5], atol=1e-7)  # invalid -> M


def test_stops_within_the_trained_goal_radius(actor, bare_actor) -> None:
    c, scan = Controller.load(actor), trained_scan()
    assert c.command(scan, (GOAL[0] - 0.39, GOAL[1], 1.0), (0.3, 0.2), GOAL) == (0.0, 0.0)
    assert c.last_command == (0.0, 0.0)
    v, _ = c.command(scan, (GOAL[0] - 0.41, GOAL[1], 1.0), (0.3, 0.2), GOAL)
    assert v > 0.0  # v = v_max sigmoid(z) > 0 whenever the policy acts
    bare = Controller.load(bare_actor)  # no metadata: EnvConfig's 0.5 m
    assert bare.command(scan, (GOAL[0], GOAL[1] - 0.45, 0.0), (0, 0), GOAL) == (0.0, 0.0)


def test_ros2_example_parses_and_uses_existing_names(actor) -> None:
    tree = ast.parse((ROOT / "examples" / "ros2_nav_node.py").read_text())
    imported = [
        a.name
        for n in ast.walk(tree)
        if isinstance(n, ast.ImportFrom) and n.module == "jaxnav.deploy"
        for a in n.names
    ]
    assert {"Controller", "pose_from_odometry", "velocity_from_odometry"} <= set(imported)
    assert all(hasattr(deploy, name) for name in imported)
    controller = Controller.load(actor)
    used = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.Attribute):
            owner = n.value
            if isinstance(owner, ast.Attribute) and owner.attr == "controller":
                used.add(n.attr)  # self.controller.X
            elif isinstance(owner, ast.Name) and owner.id == "Controller":
                used.add(n.attr)  # Controller.X
    assert {"load", "command", "period_s"} <= used
    assert all(hasattr(controller, name) for name in used), used


# ---------------------------------------------------------------------------- bag replay

T0 = 1_700_000_000 * 10**9  # bag time of the first scan, ns
SCAN_NS, ODOM_NS, N_SCANS = 100_000_000, 50_000_000, 30
SCAN_INC = float(np.float32(2 * math.pi / 360))  # float32-exact, as stored in the message
SCAN_MIN, RANGE_MIN, RANGE_MAX = float(np.float32(-math.pi)), float(np.float32(0.05)), 25.0


def _odom_times() -> list[int]:
    """Odometry from 20 ms after the first scan every 50 ms, plus one at a scan's exact time."""
    return sorted([T0 + 20_000_000 + j * ODOM_NS for j in range(60)] + [T0 + 10 * SCAN_NS])


def _header(T: dict, ros: str, t_ns: int, frame: str):
    """A std_msgs/Header stamped t_ns (ROS 1 headers also carry a sequence number)."""
    stamp = T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
    seq = {"seq": 0} if ros == "ros1" else {}
    return T["std_msgs/msg/Header"](**seq, stamp=stamp, frame_id=frame)


def _scan_msg(T: dict, ros: str, t_ns: int, ranges: np.ndarray):
    """A 360-beam, 360-degree sensor_msgs/LaserScan of 25 m range."""
    return T["sensor_msgs/msg/LaserScan"](
        header=_header(T, ros, t_ns, "laser"),
        angle_min=SCAN_MIN,
        angle_max=SCAN_MIN + 359 * SCAN_INC,
        angle_increment=SCAN_INC,
        time_increment=0.0,
        scan_time=0.1,
        range_min=RANGE_MIN,
        range_max=RANGE_MAX,
        ranges=ranges,
        intensities=np.zeros(0, np.float32),
    )


def _odom_msg(T: dict, ros: str, t_ns: int):
    """nav_msgs/Odometry of a robot driving from the origin to GOAL in 3 s, turning."""
    s = (t_ns - T0) / 3e9
    yaw = 0.4 + 0.3 * s
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=GOAL[0] * s, y=GOAL[1] * s, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
        ),
    )
    vec = T["geometry_msgs/msg/Vector3"]
    twist = T["geometry_msgs/msg/Twist"](
        linear=vec(x=0.3 + 0.1 * s, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.5 - s)
    )
    return T["nav_msgs/msg/Odometry"](
        header=_header(T, ros, t_ns, "odom"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
    )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """ROS 2 and ROS 1 bags of 30 LaserScans (10 Hz) and 61 Odometry messages (20 Hz, the
    first 20 ms after the first scan), and those messages as (t_ns, msg) lists by bag."""
    pytest.importorskip("rosbags")
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys import Stores, get_typestore

    out, rng, bags, messages = tmp_path_factory.mktemp("bags"), np.random.default_rng(5), {}, {}
    scans = [rng.uniform(0.5, 12.0, 360).astype(np.float32) for _ in range(N_SCANS)]
    for s in scans:
        s[rng.random(360) < 0.1] = np.inf
    for ros, store in (("ros2", Stores.ROS2_HUMBLE), ("ros1", Stores.ROS1_NOETIC)):
        ts = get_typestore(store)
        scan_msgs = [
            (T0 + k * SCAN_NS, _scan_msg(ts.types, ros, T0 + k * SCAN_NS, r))
            for k, r in enumerate(scans)
        ]
        odom_msgs = [(t, _odom_msg(ts.types, ros, t)) for t in _odom_times()]
        path = out / ("b.bag" if ros == "ros1" else "b2")
        writer = Writer1(path) if ros == "ros1" else Writer2(path, version=9)
        serialize = ts.serialize_ros1 if ros == "ros1" else ts.serialize_cdr
        with writer as w:
            conns = {
                "/scan": w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts),
                "/odom": w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts),
            }
            stream = [("/scan", *m) for m in scan_msgs] + [("/odom", *m) for m in odom_msgs]
            for topic, t_ns, msg in sorted(stream, key=lambda x: x[1]):
                w.write(conns[topic], t_ns, serialize(msg, msg.__msgtype__))
        bags[ros], messages[ros] = path, (scan_msgs, odom_msgs)
    return bags, messages


def read_csv(path: Path) -> list[list[str]]:
    """The CSV's rows, header included."""
    with open(path, newline="") as f:
        return list(csv.reader(f))


@pytest.mark.parametrize("ros", ["ros2", "ros1"])
def test_replay_writes_the_controllers_commands(recorded, actor, tmp_path, ros, capsys) -> None:
    bags, messages = recorded
    out = tmp_path / "commands.csv"
    argv = ["replay", str(bags[ros]), "--actor", str(actor), "--goal", *map(str, GOAL)]
    assert deploy.main([*argv, "--out", str(out)]) == 0
    assert "wrote 30 rows" in capsys.readouterr().err
    rows = read_csv(out)
    assert rows[0] == ["t", "v", "w"] and len(rows) == 1 + N_SCANS
    scan_msgs, odom_msgs = messages[ros]
    odom_t = [t for t, _ in odom_msgs]
    c = Controller.load(actor)
    arrived = 0
    for row, (t_ns, scan) in zip(rows[1:], scan_msgs, strict=True):
        assert row[0] == f"{t_ns // 10**9}.{t_ns % 10**9:09d}"
        before = [i for i, t in enumerate(odom_t) if t <= t_ns]
        if not before:  # the first scan comes before any odometry
            assert t_ns == T0 and (float(row[1]), float(row[2])) == (0.0, 0.0)
            continue
        odom = odom_msgs[before[-1]][1]
        pose = deploy.pose_from_odometry(odom)
        want = c.command(scan, pose, deploy.velocity_from_odometry(odom), GOAL)
        assert (float(row[1]), float(row[2])) == want
        arrived += want == (0.0, 0.0)
    assert t_ns - odom_t[before[-1]] == 30_000_000  # paired with the latest odometry before it
    assert arrived == 2  # the last two scans are within the 0.4 m goal radius
    odom_at_scan_10 = [i for i, t in enumerate(odom_t) if t <= T0 + 10 * SCAN_NS][-1]
    assert odom_t[odom_at_scan_10] == T0 + 10 * SCAN_NS  # "at or before": the equal one counts


def test_replay_errors(recorded, actor, tmp_path, capsys, monkeypatch) -> None:
    bag = str(recorded[0]["ros2"])
    base = ["--actor", str(actor), "--goal", "1", "2", "--out", str(tmp_path / "c.csv")]

    def fails(*args: str) -> str:
        assert deploy.main(["replay", *args, *base]) == 2
        return capsys.readouterr().err

    err = fails(str(tmp_path / "nope"))
    assert "nope: no such file or folder" in err
    err = fails(bag, "--scan-topic", "/laser")
    assert "no topic '/laser'" in err and "/odom (nav_msgs/msg/Odometry)" in err
    assert "/scan (sensor_msgs/msg/LaserScan)" in err
    err = fails(bag, "--scan-topic", "/odom")
    assert "'/odom' carries nav_msgs/msg/Odometry, expected sensor_msgs/msg/LaserScan" in err
    err = fails(bag, "--odom-topic", "/scan")
    assert "'/scan' carries sensor_msgs/msg/LaserScan, expected nav_msgs/msg/Odometry" in err
    err = fails(str(tmp_path))  # a folder that is no bag
    assert f"bag {tmp_path}: cannot read it" in err
    assert not (tmp_path / "c.csv").exists()
    no_actor = ["--actor", str(tmp_path / "a.npz"), *base[2:]]
    assert deploy.main(["replay", bag, *no_actor]) == 2
    assert "a.npz: expected an existing actor.npz file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        deploy.main(["replay", bag, "--actor", str(actor), "--out", "c.csv"])  # no --goal
    assert exc.value.code == 2 and "--goal" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)  # as if not installed
    assert "pip install 'jaxnav[deploy]'" in fails(bag)


def test_waypoint_on_path_walks_the_lookahead_past_the_nearest_point() -> None:
    from jaxnav.deploy import waypoint_on_path

    path = [(0.0, 0.0), (4.0, 0.0), (4.0, 3.0)]  # an L: 4 m east, then 3 m north
    assert waypoint_on_path(path, (1.0, 0.5), 2.0) == pytest.approx((3.0, 0.0))
    assert waypoint_on_path(path, (3.5, -0.2), 1.5) == pytest.approx((4.0, 1.0))  # round it
    assert waypoint_on_path(path, (4.2, 2.5), 2.0) == (4.0, 3.0)  # the end comes first
    assert waypoint_on_path(path, (9.0, 9.0), 0.0) == (4.0, 3.0)  # nearest is the end
    assert waypoint_on_path([(1.0, 2.0)], (0.0, 0.0), 1.0) == (1.0, 2.0)
    with pytest.raises(ValueError, match="no points"):
        waypoint_on_path([], (0.0, 0.0), 1.0)
    with pytest.raises(ValueError, match="lookahead_m"):
        waypoint_on_path(path, (0.0, 0.0), -1.0)
