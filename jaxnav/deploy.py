"""Drive a robot with an exported actor (`actor.npz`): a JAX-free controller and a bag replay.

`Controller` turns a LaserScan-like scan, the robot's odometry pose and velocity and a goal into a
velocity command (v m/s, omega rad/s) for one control period. It imports nothing but NumPy, the
standard library, `jaxnav.config` and `jaxnav.policy_numpy` (no JAX), so it runs on the robot:
copy `jaxnav/__init__.py`, `jaxnav/config.py`, `jaxnav/policy_numpy.py` and this file (and
`jaxnav/policies/` to load the shipped actor by name, e.g. "default").
`examples/ros2_nav_node.py` wraps it in a ROS 2 node.

`python -m jaxnav.deploy replay BAG --actor actor.npz --goal X Y --out commands.csv` replays a
recorded ROS 1 or ROS 2 bag offline (with the `rosbags` package: `pip install 'jaxnav[deploy]'`)
and writes the command the policy would have sent for every scan.

Choices (see `Controller`):
- control period: the actor's `control_dt` metadata, else `EnvConfig`'s default (0.5 s); the
  policy was trained to hold each command for that long, so call it once per period.
- beams of the trained layout outside the scanner's field of view read the scanner's effective
  maximum M = min(range_max, R) (R = the trained LiDAR range, 20 m by default): free space, as
  the simulator reads a beam without a hit. Reading 0 (an obstacle at contact) instead would show
  the policy a state it only ever met as a collision; for a robot that never reverses, the beams
  that matter for the next step are the forward ones, which a forward-facing scanner covers.
- no-return readings (+inf, or anything beyond range_max) read M, never more: the scanner saw
  free space up to range_max and nothing about what lies further. -inf (closer than the sensor
  can measure) reads 0; NaN and finite readings below range_min (invalid, REP 117) read
  `nan_range` (default 0: an obstacle at contact, the side that cannot hide an obstacle).
- memory: an actor trained with `--env.obs-history K` sees its last observations too; the
  controller keeps them (one per `command` call, so call it once per period) and forgets them
  when the goal changes or on `reset()`, as the simulator starts an episode.
- a global planner: `command(..., goal, waypoint=...)` shows the policy the waypoint and keeps
  the episode (memory, arrival) on the goal; `jaxnav.planning.WaypointTable` (NumPy and SciPy,
  with `jaxnav/maps/`) plans on a map for the robot's radius, or take the waypoint from the
  robot's own planner.
- arrival: within the trained goal radius (`goal_radius` metadata, else `EnvConfig`'s 0.5 m)
  the controller returns (0, 0), as the simulator ends the episode there.
- a scanner that cannot show what the policy was trained on (range_max below R, or a field of
  view narrower than the trained one) triggers one `ScannerMismatchWarning` per reason and
  controller, naming the numbers.
"""

from __future__ import annotations

import argparse
import bisect
import math
import sys
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from jaxnav.config import EnvConfig
from jaxnav.policy_numpy import (
    NumpyPolicy,
    ObservationSpec,
    ObservationStack,
    PolicyFileError,
    observation_from_scan,
    resample_scan,
)

DEFAULT_PERIOD_S: float = EnvConfig.__dataclass_fields__["control_dt"].default
"""Control period in seconds when the actor's metadata has no `control_dt` (EnvConfig's 0.5)."""
DEFAULT_GOAL_RADIUS_M: float = EnvConfig.__dataclass_fields__["goal_radius"].default
"""Arrival radius in metres when the actor's metadata has no `goal_radius` (EnvConfig's 0.5)."""

LASER_SCAN_TYPES = ("sensor_msgs/msg/LaserScan", "sensor_msgs/LaserScan")
"""Message type names accepted on the scan topic (ROS 2 and ROS 1 spelling)."""
ODOMETRY_TYPES = ("nav_msgs/msg/Odometry", "nav_msgs/Odometry")
"""Message type names accepted on the odometry topic."""

INSTALL_HINT = "pip install 'jaxnav[deploy]'"
"""How to get the optional `rosbags` dependency of `replay`."""


class ScannerMismatchWarning(UserWarning):
    """The scanner cannot show the policy what it was trained on (range or field of view)."""


@dataclass(frozen=True)
class Scan:
    """A `sensor_msgs/LaserScan`-like scan (any object with these attributes works as well).

    Angles are radians in the robot frame (counter-clockwise positive, 0 = forward; the laser
    at the robot's centre facing forward), ranges in metres (REP 117: +inf = no return,
    -inf = closer than the sensor can measure, NaN = invalid).
    """

    ranges: Sequence[float] | np.ndarray  # [n] metres
    angle_min: float  # radians, angle of ranges[0]
    angle_increment: float  # radians between consecutive beams (negative = clockwise)
    range_min: float = 0.0  # metres: readings below it are invalid
    range_max: float = math.inf  # metres: the sensor's maximum range


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading (rotation about z) in radians, in (-pi, pi], of the unit quaternion (x, y, z, w)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def pose_from_odometry(msg: Any) -> tuple[float, float, float]:
    """(x m, y m, yaw rad) of a `nav_msgs/Odometry`-like message in its odometry (world) frame."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return float(p.x), float(p.y), yaw_from_quaternion(q.x, q.y, q.z, q.w)


def velocity_from_odometry(msg: Any) -> tuple[float, float]:
    """(v m/s forward, omega rad/s counter-clockwise) of a `nav_msgs/Odometry`-like message
    (its twist is in the robot's frame, `child_frame_id`)."""
    t = msg.twist.twist
    return float(t.linear.x), float(t.angular.z)


def goal_in_robot_frame(pose: Sequence[float], goal: Sequence[float]) -> tuple[float, float]:
    """The goal (x m, y m, world frame) in the robot frame (x forward, y left) of `pose`
    (x m, y m, yaw rad in the same world frame)."""
    x, y, yaw = (float(a) for a in pose)
    dx, dy = float(goal[0]) - x, float(goal[1]) - y
    c, s = math.cos(yaw), math.sin(yaw)
    return c * dx + s * dy, -s * dx + c * dy


def waypoint_on_path(
    path: Any, position: Sequence[float], lookahead_m: float
) -> tuple[float, float]:
    """The point `lookahead_m` metres along a planned path (a polyline [N, 2] of (x, y) metres
    from start to goal, e.g. a nav2 `nav_msgs/Path`'s poses) past the path point nearest to
    `position` (x, y); the path's last point when it ends sooner. Pass it as
    `Controller.command(..., waypoint=...)` with the path's end as the goal."""
    pts = np.asarray(path, np.float64).reshape(-1, 2)
    if len(pts) == 0:
        raise ValueError("the path has no points")
    if not lookahead_m >= 0:
        raise ValueError(f"lookahead_m must be >= 0, got {lookahead_m}")
    here = np.asarray(position, np.float64)[:2]
    seg = pts[1:] - pts[:-1]  # [N - 1, 2]
    length = np.linalg.norm(seg, axis=1)
    if not len(seg) or not length.any():
        return float(pts[-1, 0]), float(pts[-1, 1])
    # The nearest point on each segment, then the nearest of those: (segment i, fraction t).
    t = np.clip(np.einsum("ij,ij->i", here - pts[:-1], seg) / np.maximum(length, 1e-12) ** 2, 0, 1)
    i = int(np.argmin(np.linalg.norm(pts[:-1] + t[:, None] * seg - here, axis=1)))
    along = np.concatenate([[0.0], np.cumsum(length)])  # path length at each point
    target = along[i] + t[i] * length[i] + lookahead_m
    if target >= along[-1]:
        return float(pts[-1, 0]), float(pts[-1, 1])
    j = int(np.searchsorted(along, target, side="right")) - 1  # the segment holding `target`
    frac = (target - along[j]) / max(length[j], 1e-12)
    x, y = pts[j] + frac * seg[j]
    return float(x), float(y)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive (first, last) index ranges of the True runs of a 1-D boolean mask."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _ranges_text(runs: list[tuple[int, int]]) -> str:
    """'0-113 and 570-683' for [(0, 113), (570, 683)]; 'none' for []."""
    parts = [f"{a}-{b}" if b > a else f"{a}" for a, b in runs]
    if not parts:
        return "none"
    return parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]


@dataclass
class Controller:
    """An exported actor driving a robot: `command(scan, pose, velocity, goal) -> (v, omega)`.

    Call `command` once per `period_s` seconds (the period the policy was trained at) and send
    the result as the velocity command until the next call. Attributes:
    - `policy`: the `NumpyPolicy`;
    - `period_s`: seconds per command (the actor's `control_dt` metadata, else 0.5);
    - `period_from_metadata`: whether `period_s` came from the metadata;
    - `goal_radius_m`: metres; within it `command` returns (0, 0) (the actor's `goal_radius`
      metadata, else 0.5, unless given);
    - `nan_range`: metres fed for NaN and below-range_min readings (default 0: an obstacle at
      contact; pass a large value to treat them as dropped beams, which read M);
    - `robot_radius_m`: this robot's radius in metres, for an actor trained on clearances
      (`EnvConfig.obs_clearance`: it sees each range less the robot's radius); None = the
      radius it was evaluated with (`robot_radius` metadata). No effect on other actors;
    - `spec`: the observation layout used (the policy's, with `robot_radius_m` applied);
    - `v_max` (m/s), `w_max` (rad/s), `max_range_m` (R), `fov_deg`, `num_beams`: what the
      policy was trained with; `last_command`: the last (v, omega) returned.
    An actor that stacks past observations (`policy.spec.obs_history` > 1) gets them from the
    controller's own record of its `command` calls, cleared when the goal changes and by
    `reset()`.
    """

    policy: NumpyPolicy
    goal_radius_m: float | None = None
    nan_range: float = 0.0
    robot_radius_m: float | None = None
    spec: ObservationSpec = field(init=False)
    period_s: float = field(init=False)
    period_from_metadata: bool = field(init=False)
    last_command: tuple[float, float] = field(init=False, default=(0.0, 0.0))
    _warned: set[str] = field(init=False, default_factory=set, repr=False)
    _checked: tuple | None = field(init=False, default=None, repr=False)
    _stack: ObservationStack = field(init=False, repr=False)
    _goal: tuple[float, float] | None = field(init=False, default=None, repr=False)

    def __post_init__(self) -> None:
        """Read the period and goal radius from the policy's metadata (or the defaults)."""
        meta = self.policy.metadata
        period = _scalar(meta, "control_dt")
        self.period_from_metadata = period is not None
        self.period_s = period if period is not None else DEFAULT_PERIOD_S
        if self.goal_radius_m is None:
            radius = _scalar(meta, "goal_radius")
            self.goal_radius_m = radius if radius is not None else DEFAULT_GOAL_RADIUS_M
        if not (math.isfinite(self.goal_radius_m) and self.goal_radius_m >= 0):
            raise ValueError(f"goal_radius_m must be a finite value >= 0, got {self.goal_radius_m}")
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"control_dt metadata must be > 0 seconds, got {self.period_s}")
        self.spec = self.policy.spec
        if self.robot_radius_m is not None:
            if not (math.isfinite(self.robot_radius_m) and self.robot_radius_m > 0):
                raise ValueError(f"robot_radius_m must be > 0 metres, got {self.robot_radius_m}")
            if self.spec.clearance_radius > 0:
                self.spec = replace(self.spec, clearance_radius=float(self.robot_radius_m))
        self._stack = self.policy.new_stack()

    def reset(self) -> None:
        """Start a new episode: forget the past observations and the last command."""
        self._stack.reset()
        self._goal = None
        self.last_command = (0.0, 0.0)

    @classmethod
    def load(
        cls,
        path: str | Path,
        *,
        goal_radius_m: float | None = None,
        nan_range: float = 0.0,
        robot_radius_m: float | None = None,
    ) -> Controller:
        """A controller for the `actor.npz` at `path`, or for a shipped policy's name such as
        "default" (PolicyFileError naming file and key if it cannot be used); `goal_radius_m`
        (metres) overrides the trained arrival radius, `robot_radius_m` the robot's."""
        policy = NumpyPolicy.load(path)
        return cls(policy, goal_radius_m, nan_range, robot_radius_m)

    # ------------------------------------------------------------------ what was trained

    @property
    def v_max(self) -> float:
        """Largest linear velocity command in m/s (the smallest is 0)."""
        return self.policy.v_max

    @property
    def w_max(self) -> float:
        """Largest angular velocity command magnitude in rad/s."""
        return self.policy.w_max

    @property
    def max_range_m(self) -> float:
        """The trained LiDAR range R in metres (ranges are divided by it)."""
        return self.policy.spec.max_range

    @property
    def num_beams(self) -> int:
        """Beams of the trained scan layout (684 by default)."""
        return self.policy.spec.num_beams

    @property
    def fov_deg(self) -> float:
        """The trained field of view in degrees, from the first to the last beam."""
        a = self.policy.spec.beam_angles
        return math.degrees(float(a[-1] - a[0]))

    # ------------------------------------------------------------------ scanner checks

    def scanner_problems(self, scan: Any) -> dict[str, str]:
        """Why `scan`'s sensor cannot show the policy what it was trained on, by reason
        (`"range"`, `"fov"`); empty for a scanner that covers the trained range and beams."""
        spec, problems = self.policy.spec, {}
        r_max = float(scan.range_max)
        big_r = spec.max_range
        if r_max < big_r:
            seen = r_max / big_r
            problems["range"] = (
                f"scanner range_max {r_max:g} m is below the {big_r:g} m the policy was trained "
                f"with: readings are clipped to {r_max:g} m and a beam with no return reads "
                f"{r_max:g}/{big_r:g} = {seen:.3g} where the simulator reads 1.0, so open space "
                f"looks to the policy like a wall {r_max:g} m away (it never saw free space "
                f"read that way in training). Retrain with --env.max-range {r_max:g} for this "
                "scanner."
            )
        n = len(scan.ranges)
        # which trained beams the scan covers, by resample_scan's own rule: zeros where covered
        covered = resample_scan(np.zeros(n), scan.angle_min, scan.angle_increment, spec) == 0.0
        if not covered.all():
            m = min(r_max, big_r)
            a0 = math.degrees(float(scan.angle_min))
            a1 = math.degrees(float(scan.angle_min) + float(scan.angle_increment) * (n - 1))
            lo, hi = min(a0, a1), max(a0, a1)
            trained = np.degrees(spec.beam_angles)
            g = spec.beam_group
            groups = covered[: spec.num_groups * g].reshape(spec.num_groups, g)
            blind = ~groups.any(axis=1)
            partly = groups.any(axis=1) & ~groups.all(axis=1)
            problems["fov"] = (
                f"scanner covers {hi - lo:.1f} deg ({lo:.1f} to {hi:.1f} deg) of the "
                f"{self.fov_deg:.1f} deg ({trained[0]:.1f} to {trained[-1]:.1f} deg) the policy "
                f"was trained on: trained beams {_ranges_text(_runs(~covered))} "
                f"({int((~covered).sum())} of {spec.num_beams}) lie outside it and read the "
                f"scanner's maximum range {m:g} m (= {m / big_r:.3g} normalised, as a beam with "
                "no return); "
                f"beams {_ranges_text(_runs(covered))} take the nearest scan beam. "
                f"Observation groups {_ranges_text(_runs(blind))}"
                + f" ({int(blind.sum())} of {spec.num_groups}) are blind"
                + (f" and {_ranges_text(_runs(partly))} partly blind" if partly.any() else "")
                + ": the policy cannot see obstacles there."
            )
        return problems

    def _warn_once(self, scan: Any) -> None:
        """Issue each of `scanner_problems(scan)` as a ScannerMismatchWarning, once per reason."""
        key = (len(scan.ranges), float(scan.angle_min), float(scan.angle_increment))
        key += (float(scan.range_max),)
        if key == self._checked or self._warned >= {"range", "fov"}:
            return
        self._checked = key
        for reason, text in self.scanner_problems(scan).items():
            if reason not in self._warned:
                self._warned.add(reason)
                warnings.warn(f"jaxnav.deploy: {text}", ScannerMismatchWarning, stacklevel=3)

    # ------------------------------------------------------------------ control

    def observation(
        self,
        scan: Any,
        pose: Sequence[float],
        velocity: Sequence[float] | None,
        goal: Sequence[float],
        waypoint: Sequence[float] | None = None,
    ) -> np.ndarray:
        """The policy's input [obs_dim] float32 for these inputs (see `command`), with the past
        observations `command` recorded (this call records nothing)."""
        frame = self._frame(scan, pose, velocity, goal if waypoint is None else waypoint)
        if self._goal != _goal_key(goal):  # a new goal starts an episode: no past yet
            return ObservationStack(self.policy.spec).stacked(frame)
        return self._stack.stacked(frame)

    def _frame(
        self,
        scan: Any,
        pose: Sequence[float],
        velocity: Sequence[float] | None,
        goal: Sequence[float],
    ) -> np.ndarray:
        """This instant's observation [frame_dim] float32."""
        ranges = np.asarray(scan.ranges, dtype=np.float64)
        range_min = float(getattr(scan, "range_min", 0.0) or 0.0)
        if range_min > 0:  # REP 117: finite readings below range_min are invalid, like NaN
            ranges = np.where(np.isfinite(ranges) & (ranges < range_min), np.nan, ranges)
        vel = self.last_command if velocity is None else velocity
        return observation_from_scan(
            ranges,
            float(scan.angle_min),
            float(scan.angle_increment),
            goal_in_robot_frame(pose, goal),
            (float(vel[0]), float(vel[1])),
            float(scan.range_max),
            nan_range=self.nan_range,
            spec=self.spec,
        )

    def arrived(self, pose: Sequence[float], goal: Sequence[float]) -> bool:
        """Whether the robot at `pose` (x m, y m, yaw rad) is within `goal_radius_m` of `goal`
        (x m, y m, same frame)."""
        return math.hypot(float(goal[0]) - pose[0], float(goal[1]) - pose[1]) <= self.goal_radius_m

    def command(
        self,
        scan: Any,
        pose: Sequence[float],
        velocity: Sequence[float] | None,
        goal: Sequence[float],
        waypoint: Sequence[float] | None = None,
    ) -> tuple[float, float]:
        """The velocity command (v m/s in [0, v_max], omega rad/s in [-w_max, w_max]) to hold
        for the next `period_s` seconds.

        - `scan`: a LaserScan-like object (`Scan`, a ROS `sensor_msgs/LaserScan`, ...): `ranges`
          (metres), `angle_min`, `angle_increment` (radians, robot frame), `range_min`,
          `range_max` (metres). Any beam count and field of view: resampled to the trained
          layout by `NumpyPolicy.observation_from_scan` (nearest beam in angle); see the module
          docstring for what uncovered beams and no-returns read. A scanner that cannot cover
          the trained range or field of view warns once per reason (ScannerMismatchWarning).
        - `pose`: the robot's (x m, y m, yaw rad) in the odometry/world frame.
        - `velocity`: the measured (v m/s, omega rad/s), e.g. the odometry twist; None uses
          `last_command` (what the simulator's policy sees with an ideal actuator).
        - `goal`: (x m, y m) in the same frame as `pose`.
        - `waypoint`: (x m, y m), what the policy heads for instead of `goal` (a global
          planner's, e.g. `jaxnav.planning.WaypointTable.waypoint(pose[:2])` each period, as
          `eval.py --guide-lookahead` evaluates); it may change every call without starting a
          new episode: the memory and the arrival test follow `goal`.
        Returns (0.0, 0.0) when the goal is within `goal_radius_m`.
        """
        self._warn_once(scan)
        if self._goal != _goal_key(goal):
            self._stack.reset()
            self._goal = _goal_key(goal)
        heading_for = goal if waypoint is None else waypoint
        obs = self._stack.push(self._frame(scan, pose, velocity, heading_for))
        if self.arrived(pose, goal):
            out = (0.0, 0.0)
        else:
            v, w = self.policy(obs)
            out = (float(v), float(w))
        self.last_command = out
        return out


def _goal_key(goal: Sequence[float]) -> tuple[float, float]:
    """A goal (x m, y m) as a comparable pair."""
    return (float(goal[0]), float(goal[1]))


def _scalar(meta: dict[str, np.ndarray], key: str) -> float | None:
    """A finite scalar float metadata value, or None when absent or not one."""
    if key not in meta:
        return None
    arr = np.asarray(meta[key])
    if arr.shape != () or arr.dtype.kind not in "iuf" or not np.isfinite(arr):
        return None
    return float(arr)


# ---------------------------------------------------------------------------- bag replay


class ReplayError(Exception):
    """Input `replay` cannot use; the message names the bag, topic, type or field."""


@dataclass(frozen=True)
class ReplaySummary:
    """What `replay` wrote: rows, and how many were stops for lack of odometry or at the goal."""

    out: Path
    rows: int
    before_odometry: int
    arrived: int


def _import_rosbags() -> tuple[Any, Any, Any]:
    """(AnyReader, get_typestore, Stores) from rosbags, or ReplayError saying how to install it."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as err:
        raise ReplayError(
            f"replaying bags needs the rosbags package ({err}); install it with: {INSTALL_HINT}"
        ) from err
    return AnyReader, get_typestore, Stores


def _connections(reader: Any, bag: Path, topic: str, types: tuple[str, ...], what: str) -> list:
    """The bag's connections on `topic`, all of one of `types`, or ReplayError."""
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        have = ", ".join(f"{c.topic} ({c.msgtype})" for c in _unique(reader.connections)) or "none"
        raise ReplayError(f"bag {bag}: no topic {topic!r} ({what}); the bag has: {have}")
    for c in conns:
        if c.msgtype not in types:
            raise ReplayError(
                f"bag {bag}: topic {topic!r} carries {c.msgtype}, expected {types[0]} ({what})"
            )
    return conns


def _unique(conns: Sequence[Any]) -> list:
    """Connections with distinct (topic, type), sorted by topic."""
    seen = {(c.topic, c.msgtype): c for c in conns}
    return [seen[k] for k in sorted(seen)]


def _field(msg: Any, bag: Path, topic: str, t_ns: int, read: Any) -> Any:
    """`read(msg)`, or ReplayError naming the missing field."""
    try:
        return read(msg)
    except AttributeError as err:
        raise ReplayError(f"bag {bag}: topic {topic!r} message at t={t_ns} ns: {err}") from err


def _seconds(t_ns: int) -> str:
    """Nanoseconds as exact decimal seconds ('12.000000500')."""
    sign, t_ns = ("-", -t_ns) if t_ns < 0 else ("", t_ns)
    return f"{sign}{t_ns // 1_000_000_000}.{t_ns % 1_000_000_000:09d}"


def replay(
    bag: str | Path,
    actor: str | Path,
    goal: Sequence[float],
    out: str | Path,
    scan_topic: str = "/scan",
    odom_topic: str = "/odom",
) -> ReplaySummary:
    """Write `out` (CSV `t,v,w`): for every scan of `bag` (a ROS 1 `.bag` file or a ROS 2 bag
    folder), the bag time in seconds and the command (v m/s, omega rad/s) the controller of
    `actor` would have sent, with the goal (x m, y m) in the odometry frame.

    Each scan is paired with the latest odometry message recorded at or before it (bag record
    times; pose and twist as `pose_from_odometry` / `velocity_from_odometry`); a scan before the
    first odometry message gets (0, 0). ReplayError (naming bag, topic, type or field) for a
    missing bag, topic or rosbags package, a wrong message type, or a topic without messages;
    PolicyFileError for an unusable actor.
    """
    any_reader, get_typestore, stores = _import_rosbags()
    bag, out = Path(bag), Path(out)
    if not bag.exists():
        raise ReplayError(f"bag {bag}: no such file or folder")
    controller = Controller.load(actor)
    goal = (float(goal[0]), float(goal[1]))
    if not all(math.isfinite(g) for g in goal):
        raise ReplayError(f"--goal must be two finite metres, got {goal}")
    try:
        reader = any_reader([bag], default_typestore=get_typestore(stores.LATEST))
        reader.open()
    except Exception as err:  # rosbags' reader errors: not a bag, corrupt, unknown types
        raise ReplayError(f"bag {bag}: cannot read it: {type(err).__name__}: {err}") from err
    try:
        scans = _connections(reader, bag, scan_topic, LASER_SCAN_TYPES, "--scan-topic")
        odoms = _connections(reader, bag, odom_topic, ODOMETRY_TYPES, "--odom-topic")
        odom_t: list[int] = []
        odom_state: list[tuple[tuple[float, float, float], tuple[float, float]]] = []
        read = lambda m: (pose_from_odometry(m), velocity_from_odometry(m))
        for conn, t_ns, raw in reader.messages(connections=odoms):
            msg = reader.deserialize(raw, conn.msgtype)
            odom_t.append(int(t_ns))
            odom_state.append(_field(msg, bag, odom_topic, t_ns, read))
        if not odom_t:
            raise ReplayError(f"bag {bag}: topic {odom_topic!r} has no messages")
        order = np.argsort(odom_t, kind="stable")  # messages() merges by time; be sure
        odom_t = [odom_t[i] for i in order]
        odom_state = [odom_state[i] for i in order]

        rows: list[tuple[str, float, float]] = []
        before = arrived = 0
        for conn, t_ns, raw in reader.messages(connections=scans):
            scan = reader.deserialize(raw, conn.msgtype)
            _field(scan, bag, scan_topic, t_ns, lambda m: (m.ranges, m.angle_min, m.range_max))
            k = bisect.bisect_right(odom_t, int(t_ns)) - 1
            if k < 0:
                before += 1
                rows.append((_seconds(int(t_ns)), 0.0, 0.0))
                continue
            pose, vel = odom_state[k]
            try:
                v, w = controller.command(scan, pose, vel, goal)
            except ValueError as err:
                raise ReplayError(f"bag {bag}: topic {scan_topic!r} at t={t_ns} ns: {err}") from err
            arrived += controller.arrived(pose, goal)
            rows.append((_seconds(int(t_ns)), v, w))
        if not rows:
            raise ReplayError(f"bag {bag}: topic {scan_topic!r} has no messages")
    finally:
        reader.close()

    import csv

    from jaxnav.fileio import atomic_write

    def write(f: Any) -> None:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(("t", "v", "w"))
        w.writerows((t, repr(v), repr(om)) for t, v, om in rows)

    atomic_write(out, write)
    return ReplaySummary(out, len(rows), before, arrived)


# ---------------------------------------------------------------------------- command line


def _parser() -> argparse.ArgumentParser:
    """The `python -m jaxnav.deploy` parser; the top-level help shows every flag of `replay`."""
    top = argparse.ArgumentParser(
        prog="python -m jaxnav.deploy",
        description="Run an exported jaxnav actor (actor.npz) on robot data, without JAX.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = top.add_subparsers(dest="command", metavar="COMMAND", required=True)
    rp = sub.add_parser(
        "replay",
        help="replay a recorded ROS 1 / ROS 2 bag and write the commands the policy would send",
        description=(
            "Replay a recorded bag offline (rosbags; no ROS needed) and write CSV rows t,v,w: "
            "for every LaserScan, its bag time in seconds and the command (v m/s, omega rad/s) "
            "the policy would have sent, paired with the latest odometry at or before it "
            "(scans before the first odometry get 0,0; within the trained goal radius 0,0). "
            "Exit status 2 for a missing bag, topic, actor or rosbags package, or a wrong "
            "message type."
        ),
    )
    rp.add_argument("bag", metavar="BAG", help="ROS 1 .bag file or ROS 2 bag folder")
    rp.add_argument(
        "--actor", required=True, metavar="PATH", help="exported actor.npz, or 'default'"
    )
    rp.add_argument(
        "--goal",
        required=True,
        nargs=2,
        type=float,
        metavar=("X", "Y"),
        help="goal position in metres, in the odometry frame",
    )
    rp.add_argument(
        "--scan-topic", default="/scan", help="sensor_msgs/LaserScan topic (default: /scan)"
    )
    rp.add_argument(
        "--odom-topic", default="/odom", help="nav_msgs/Odometry topic (default: /odom)"
    )
    rp.add_argument("--out", required=True, metavar="CSV", help="output CSV file (t,v,w)")
    top.epilog = "command `replay`:\n\n" + rp.format_help()
    return top


def main(argv: list[str] | None = None) -> int:
    """Entry point of `python -m jaxnav.deploy`; returns the exit status (2 for bad input)."""
    args = _parser().parse_args(argv)
    try:
        summary = replay(
            args.bag, args.actor, args.goal, args.out, args.scan_topic, args.odom_topic
        )
    except (ReplayError, PolicyFileError) as err:
        print(f"jaxnav.deploy: error: {err}", file=sys.stderr)
        return 2
    print(
        f"jaxnav.deploy: wrote {summary.rows} rows to {summary.out} "
        f"({summary.before_odometry} before the first odometry and {summary.arrived} at the "
        "goal sent 0,0)",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
