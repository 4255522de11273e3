"""NumPy-only deterministic actor loaded from `actor.npz` (for robots without JAX).

This module imports nothing but NumPy, the standard library and `jaxnav.config` (which imports no
JAX either; the simulator's defaults below are its `EnvConfig` field defaults), so it runs on a
robot without JAX: copy `jaxnav/__init__.py` (its imports are lazy), `jaxnav/config.py` and this
file, and `jaxnav/policies/` for the shipped actors (standard library only; loaded when a name
such as "default" is given instead of a file). `jaxnav.export.export_actor` writes the file;
this module owns its format (the key names and `FORMAT_VERSION`).

File format (`np.savez`, plain arrays only, read with `allow_pickle=False`):
- `layer{i}_kernel` [in, out] float32 and `layer{i}_bias` [out] float32: the dense ReLU layers
  in order, then the output head (for SAC the mean head: the exported policy is deterministic).
- metadata: `format_version` int, `algo` str (`sac`/`td3`), `obs_dim` int, `hidden` int [L],
  `v_max`, `w_max` float, `obs_max_range` float (R), `obs_head_divisors` float [4]
  ([R, pi, v_max, w_max], the divisors of the first four observation values), `action_low`
  float [2] ([0, -w_max]), `action_high` float [2] ([v_max, w_max]), `num_beams`, `beam_group`
  int, `fov_deg` float, `beam_angles_rad` float [num_beams] (relative to the heading,
  counter-clockwise positive, rightmost first), `param_checksum` bytes (SHA-256 hex of the full
  JAX actor parameters, `jaxnav.export.param_checksum`), `weights_checksum` bytes (SHA-256 hex
  of the exported layers, `weights_checksum`; verified on load); optional `obs_history` and
  `history_stride` int (observations stacked into the input, `EnvConfig`'s fields of those
  names; 1 and 1 when absent, the files written before them); optional `obs_clearance` int
  (1: the LiDAR values are clearances, range less `robot_radius`, see `ObservationSpec`;
  0 when absent); optional extras such as
  `goal_radius`, `control_dt`, `robot_radius` land in `NumpyPolicy.metadata`.

The policy: h = relu(h @ kernel + bias) through the hidden layers, z = h @ kernel + bias for the
head, then v = v_max sigmoid(z0), omega = w_max tanh(z1).
"""

from __future__ import annotations

import collections
import hashlib
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from jaxnav.config import ALGOS, EnvConfig

FORMAT_VERSION = 1
"""Version of the `actor.npz` layout written by `jaxnav.export` and read here."""


def _env_default(name: str) -> Any:
    """The default of `EnvConfig` field `name`."""
    return EnvConfig.__dataclass_fields__[name].default


DEFAULT_NUM_BEAMS: int = _env_default("num_beams")
"""Beams per simulated scan (§3; `EnvConfig.num_beams`'s default)."""
DEFAULT_FOV_DEG: float = _env_default("fov_deg")
"""Simulated field of view in degrees (`EnvConfig.fov_deg`'s default)."""
DEFAULT_MAX_RANGE: float = _env_default("max_range")
"""Simulated LiDAR range in metres (`EnvConfig.max_range`'s default)."""
DEFAULT_BEAM_GROUP: int = _env_default("beam_group")
"""Beams per observation minimum (`EnvConfig.beam_group`'s default)."""
DEFAULT_V_MAX: float = _env_default("v_max")
"""Largest linear velocity in m/s (`EnvConfig.v_max`'s default)."""
DEFAULT_W_MAX: float = _env_default("w_max")
"""Largest angular velocity magnitude in rad/s (`EnvConfig.w_max`'s default)."""

DEFAULT_MAX_FILE_BYTES = 1 << 30
"""`NumpyPolicy.load` refuses archives whose members declare more bytes than this."""

METADATA_KEYS = (
    "format_version",
    "algo",
    "obs_dim",
    "hidden",
    "v_max",
    "w_max",
    "obs_max_range",
    "obs_head_divisors",
    "action_low",
    "action_high",
    "num_beams",
    "fov_deg",
    "beam_group",
    "beam_angles_rad",
    "param_checksum",
    "weights_checksum",
)
"""Keys every `actor.npz` must hold besides the layers."""

_LAYER_KEY = re.compile(r"^layer(\d+)_(kernel|bias)$")
_HEX64 = re.compile(r"^[0-9a-f]{64}$")


class PolicyFileError(ValueError):
    """An `actor.npz` that cannot be used; the message names the file, the key and the fault."""

    def __init__(self, path: str | Path, key: str | None, expected: str, got: str) -> None:
        """Record where (file, key) and what (expected vs got) went wrong."""
        self.path = Path(path)
        self.key = key
        self.expected = expected
        self.got = got
        where = f"{self.path}" if key is None else f"{self.path}: key {key!r}"
        super().__init__(f"{where}: expected {expected}, got {got}")


def layer_keys(index: int) -> tuple[str, str]:
    """The (kernel, bias) key names of layer `index`."""
    return f"layer{index}_kernel", f"layer{index}_bias"


def beam_angles(num_beams: int = DEFAULT_NUM_BEAMS, fov_deg: float = DEFAULT_FOV_DEG) -> np.ndarray:
    """Beam angles [num_beams] float64 in radians about the heading, both ends, rightmost first."""
    half = math.radians(fov_deg) / 2.0
    return np.linspace(-half, half, int(num_beams), dtype=np.float64)


def weights_checksum(arrays: Iterable[np.ndarray]) -> str:
    """SHA-256 hex of the arrays (e.g. kernel0, bias0, kernel1, ...) as little-endian float32."""
    digest = hashlib.sha256()
    for a in arrays:
        digest.update(np.ascontiguousarray(a, dtype="<f4").tobytes())
    return digest.hexdigest()


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angle wrapped to (-pi, pi] (the simulator's convention)."""
    return np.pi - np.mod(np.pi - np.asarray(a, np.float64), 2.0 * np.pi)


@dataclass(frozen=True, eq=False)
class ObservationSpec:
    """What the policy expects to see: beam layout, range and the head divisors."""

    beam_angles: np.ndarray  # [num_beams] float64 rad about the heading, rightmost first
    beam_group: int  # consecutive beams per observation minimum
    max_range: float  # metres, R: ranges are normalised by it and clipped at it
    head_divisors: np.ndarray  # [4] float64 (R, pi, v_max, w_max)
    v_max: float  # m/s
    w_max: float  # rad/s
    obs_history: int = 1  # observations stacked into the input (EnvConfig.obs_history)
    history_stride: int = 1  # control steps between two of them (EnvConfig.history_stride)
    clearance_radius: float = 0.0  # metres taken off every group minimum (clipped at 0) before
    # it is divided by R: the robot's radius for an actor trained with EnvConfig.obs_clearance
    # (the file's `robot_radius`; `dataclasses.replace` it for a robot of another size), 0 else

    @classmethod
    def default(cls) -> ObservationSpec:
        """The simulator's default layout (684 beams over 270 deg, groups of 12, 20 m)."""
        return cls(
            beam_angles=beam_angles(),
            beam_group=DEFAULT_BEAM_GROUP,
            max_range=DEFAULT_MAX_RANGE,
            head_divisors=np.array(
                [DEFAULT_MAX_RANGE, math.pi, DEFAULT_V_MAX, DEFAULT_W_MAX], np.float64
            ),
            v_max=DEFAULT_V_MAX,
            w_max=DEFAULT_W_MAX,
        )

    @property
    def num_beams(self) -> int:
        """Beams of the simulated scan (684)."""
        return int(self.beam_angles.shape[0])

    @property
    def num_groups(self) -> int:
        """Decimated LiDAR values in the observation (57)."""
        return self.num_beams // self.beam_group

    @property
    def frame_dim(self) -> int:
        """Length of one observation (61): what `observation_from_scan` returns."""
        return 4 + self.num_groups

    @property
    def obs_dim(self) -> int:
        """Length of the policy's input: `obs_history` observations (61 for the paper's actor)."""
        return self.frame_dim * self.obs_history


class ObservationStack:
    """The input of an actor that sees its past (`obs_history` > 1), built as the simulator
    builds it: the newest observation first, then the ones `history_stride`, 2 `history_stride`,
    ... control steps before it; an episode's first observation fills the places before its
    start. `push` one observation per control step; `reset` when a new episode (goal) starts.
    With `obs_history` = 1, `push` returns its observation unchanged."""

    def __init__(self, spec: ObservationSpec) -> None:
        self.spec = spec
        steps = (spec.obs_history - 1) * spec.history_stride
        self._past: collections.deque[np.ndarray] = collections.deque(maxlen=max(steps, 1))
        self._steps = steps

    def reset(self) -> None:
        """Forget the past: the next observation starts an episode."""
        self._past.clear()

    def stacked(self, frame: Sequence[float] | np.ndarray) -> np.ndarray:
        """The input [obs_dim] float32 if `frame` [frame_dim] were pushed now (nothing stored)."""
        frame = np.asarray(frame, np.float32)
        if frame.shape != (self.spec.frame_dim,):
            raise ValueError(f"an observation has shape [{self.spec.frame_dim}], got {frame.shape}")
        if not self._steps:
            return frame
        past = list(self._past) or [frame]
        stride = self.spec.history_stride
        picks = [past[min(k * stride - 1, len(past) - 1)] for k in range(1, self.spec.obs_history)]
        return np.concatenate([frame, *picks]).astype(np.float32)

    def push(self, frame: Sequence[float] | np.ndarray) -> np.ndarray:
        """Store `frame` [frame_dim] as this control step's observation; the input [obs_dim]."""
        obs = self.stacked(frame)
        if self._steps:
            self._past.appendleft(obs[: self.spec.frame_dim].copy())
        return obs


def resample_scan(
    ranges: Sequence[float] | np.ndarray,
    angle_min: float,
    angle_increment: float,
    spec: ObservationSpec | None = None,
    range_max: float | None = None,
    nan_range: float = 0.0,
) -> np.ndarray:
    """A raw scan -> ranges [spec.num_beams] float64 metres at the policy's beam angles.

    Each policy beam takes the scan beam nearest to it in angle (angles wrap, so 0..2pi and
    -pi..pi scans both work; a negative `angle_increment` is a clockwise scan). A policy beam more
    than half an increment beyond the scan's first or last beam is uncovered and reads the
    effective maximum M = min(range_max, R) (R = `spec.max_range`; M = R when range_max is None).
    Readings (ROS REP 117): +inf (no return) -> M; -inf (closer than the sensor's minimum) -> 0;
    NaN (invalid reading) -> `nan_range` (default 0: an invalid beam is treated as an obstacle at
    contact distance, the safe side, since it can never hide an obstacle; pass `nan_range=M` to
    treat it as a dropped beam as the simulator's realistic fidelity does); then every value is
    clipped to [0, M].
    """
    spec = spec or ObservationSpec.default()
    r = np.asarray(ranges, dtype=np.float64)
    if r.ndim != 1 or r.shape[0] < 1:
        raise ValueError(f"ranges must be a non-empty 1-D sequence, got shape {r.shape}")
    angle_min, inc = float(angle_min), float(angle_increment)
    if not math.isfinite(angle_min):
        raise ValueError(f"angle_min must be finite, got {angle_min!r}")
    if not (math.isfinite(inc) and inc != 0.0):
        raise ValueError(f"angle_increment must be finite and non-zero, got {inc!r}")
    top = spec.max_range
    if range_max is not None:
        range_max = float(range_max)
        if math.isnan(range_max) or range_max <= 0:
            raise ValueError(f"range_max must be > 0, got {range_max!r}")
        top = min(range_max, spec.max_range)
    nan_range = float(nan_range)
    if not math.isfinite(nan_range):
        raise ValueError(f"nan_range must be finite, got {nan_range!r}")

    clean = np.where(np.isnan(r), nan_range, r)
    clean = np.where(np.isposinf(clean), top, clean)
    clean = np.clip(np.where(np.isneginf(clean), 0.0, clean), 0.0, top)

    n, step, two_pi = r.shape[0], abs(inc), 2.0 * math.pi
    rel = np.mod(math.copysign(1.0, inc) * (spec.beam_angles - angle_min), two_pi)  # [0, 2pi)
    j = np.rint(rel / step)
    inside = j <= n - 1
    before_first = (two_pi - rel) <= 0.5 * step  # just clockwise of beam 0, across the wrap
    idx = np.where(inside, j, 0).astype(np.int64)
    covered = inside | before_first
    return np.where(covered, clean[idx], top)


def observation_from_scan(
    ranges: Sequence[float] | np.ndarray,
    angle_min: float,
    angle_increment: float,
    goal_xy_robot: Sequence[float] | np.ndarray,
    velocity: Sequence[float] | np.ndarray,
    range_max: float | None = None,
    *,
    nan_range: float = 0.0,
    spec: ObservationSpec | None = None,
) -> np.ndarray:
    """One observation [frame_dim] float32 (the policy's whole input unless it stacks past
    ones: see `ObservationStack`) from a ROS `sensor_msgs/LaserScan`-like scan.

    - `ranges`, `angle_min`, `angle_increment`, `range_max`: the LaserScan fields (any beam count
      and angles, radians, counter-clockwise positive in the robot frame: the laser must sit at
      the robot centre facing forward, or be transformed so first). Resampled to the policy's
      beams by `resample_scan` (nearest beam in angle; uncovered beams and +inf read
      M = min(range_max, R); -inf reads 0; NaN reads `nan_range`, default 0 = obstacle at contact,
      the safe side; all clipped to [0, M]); then the minimum of each group of `beam_group`
      consecutive beams (less `spec.clearance_radius`, clipped at 0, for an actor trained on
      clearances), divided by R.
    - `goal_xy_robot`: the goal (x forward, y left) in metres in the robot frame -> [min(d, R) / R,
      bearing / pi] with bearing = atan2(y, x) wrapped to (-pi, pi].
    - `velocity`: the measured (v m/s, omega rad/s) -> [v / v_max, omega / w_max], clipped to the
      training range [0, 1] x [-1, 1].
    Non-finite goal or velocity values raise ValueError (they are not sensor readings).
    `spec` defaults to the simulator's layout; `NumpyPolicy.observation_from_scan` passes its own.
    """
    spec = spec or ObservationSpec.default()
    goal = np.asarray(goal_xy_robot, dtype=np.float64)
    vel = np.asarray(velocity, dtype=np.float64)
    if goal.shape != (2,) or not np.all(np.isfinite(goal)):
        raise ValueError(f"goal_xy_robot must be 2 finite metres (x, y), got {goal_xy_robot!r}")
    if vel.shape != (2,) or not np.all(np.isfinite(vel)):
        raise ValueError(f"velocity must be 2 finite values (v, omega), got {velocity!r}")
    beams = resample_scan(ranges, angle_min, angle_increment, spec, range_max, nan_range)
    groups = beams[: spec.num_groups * spec.beam_group].reshape(spec.num_groups, spec.beam_group)
    div = spec.head_divisors
    dist = math.hypot(goal[0], goal[1])
    bearing = float(wrap_angle(math.atan2(goal[1], goal[0])))
    head = np.array(
        [
            min(dist, spec.max_range) / div[0],
            bearing / div[1],
            np.clip(vel[0] / div[2], 0.0, 1.0),
            np.clip(vel[1] / div[3], -1.0, 1.0),
        ]
    )
    lidar = groups.min(axis=1) / spec.max_range
    if spec.clearance_radius > 0:
        lidar = np.maximum(lidar - spec.clearance_radius / spec.max_range, 0.0)
    return np.concatenate([head, lidar]).astype(np.float32)


# ---------------------------------------------------------------------------- loading


def _shipped():
    """`jaxnav.policies`, or None on a robot that copied only this module and its two
    dependencies (then only files load)."""
    try:
        from jaxnav import policies
    except ImportError:
        return None
    return policies


def _resolve(path: str | Path) -> Path:
    """The actor file `path` names: itself, or a shipped policy of that name (`jaxnav.policies`)
    when no such file exists."""
    shipped = _shipped()
    return Path(path) if shipped is None else shipped.resolve(path)


def _read_archive(path: Path, max_bytes: int) -> dict[str, np.ndarray]:
    """Every member of the npz as a plain array, or PolicyFileError."""
    if not path.exists():
        shipped = _shipped()
        names = f" or a shipped policy name {shipped.names()}" if shipped else ""
        raise PolicyFileError(path, None, f"an existing actor.npz file{names}", "no such file")
    if not path.is_file():
        raise PolicyFileError(path, None, "a regular file", "a directory or special file")
    try:
        npz = np.load(path, allow_pickle=False)
    except Exception as exc:  # zip, npy-header, pickle refusals, I/O: all mean unusable
        raise PolicyFileError(
            path, None, "an .npz archive written by jaxnav.export", f"{type(exc).__name__}: {exc}"
        ) from exc
    if not isinstance(npz, np.lib.npyio.NpzFile):
        raise PolicyFileError(path, None, "an .npz archive", "a single .npy array")
    arrays: dict[str, np.ndarray] = {}
    with npz:
        declared = sum(info.file_size for info in npz.zip.infolist())
        if declared > max_bytes:
            raise PolicyFileError(
                path, None, f"at most {max_bytes} bytes of arrays", f"{declared} bytes declared"
            )
        for key in npz.files:
            try:
                arr = npz[key]
            except ValueError as exc:
                if "pickle" in str(exc).lower() or "object" in str(exc).lower():
                    raise PolicyFileError(
                        path, key, "a plain numeric or string array", "an object (pickled) array"
                    ) from exc
                raise PolicyFileError(
                    path, key, "readable array data", f"{type(exc).__name__}: {exc}"
                ) from exc
            except Exception as exc:  # truncated or corrupt member
                raise PolicyFileError(
                    path, key, "readable array data", f"{type(exc).__name__}: {exc}"
                ) from exc
            if not isinstance(arr, np.ndarray) or arr.dtype.hasobject or arr.dtype.names:
                raise PolicyFileError(path, key, "a plain numeric or string array", "object data")
            arrays[key] = arr
    return arrays


class _Reader:
    """Typed, shape-checked access to the members of one archive."""

    def __init__(self, path: Path, arrays: dict[str, np.ndarray]) -> None:
        self.path, self.arrays = path, arrays

    def fail(self, key: str | None, expected: str, got: str) -> PolicyFileError:
        """The error for `key`."""
        return PolicyFileError(self.path, key, expected, got)

    def get(self, key: str, kind: str, shape: tuple[int | None, ...]) -> np.ndarray:
        """Member `key` of kind `int`, `float`, `float32` or `str` with `shape` (None: any)."""
        kinds = {"int": "iu", "float": "f", "float32": "f", "str": "US"}[kind]
        want = f"{kind} array of shape {tuple('*' if s is None else s for s in shape)}"
        if key not in self.arrays:
            raise self.fail(key, want, "a missing key")
        arr = self.arrays[key]
        bad_dtype = arr.dtype.kind not in kinds or (kind == "float32" and arr.dtype.itemsize != 4)
        bad_shape = arr.ndim != len(shape) or any(
            s is not None and s != a for s, a in zip(shape, arr.shape, strict=False)
        )
        if bad_dtype or bad_shape:
            raise self.fail(key, want, f"dtype {arr.dtype} shape {arr.shape}")
        if kind in ("float", "float32") and not np.all(np.isfinite(arr)):
            bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
            raise self.fail(key, f"finite values ({want})", f"{bad} NaN/Inf entries")
        return arr

    def scalar(self, key: str, kind: str, check: Any = None, expected: str = "") -> Any:
        """A 0-d member as a Python value, optionally validated by `check(value) -> bool`."""
        arr = self.get(key, kind, ())
        if kind == "str":
            raw = arr.item()
            try:
                value: Any = raw.decode("ascii") if isinstance(raw, bytes) else str(raw)
            except UnicodeDecodeError as exc:
                raise self.fail(key, "ASCII text", "undecodable bytes") from exc
        else:
            value = int(arr) if kind == "int" else float(arr)
        if check is not None and not check(value):
            raise self.fail(key, expected, repr(value))
        return value


class NumpyPolicy:
    """The exported deterministic actor: `policy(obs) -> (v m/s, omega rad/s)`, NumPy only."""

    def __init__(
        self,
        layers: Sequence[tuple[np.ndarray, np.ndarray]],
        spec: ObservationSpec,
        algo: str,
        param_checksum: str = "",
        metadata: dict[str, np.ndarray] | None = None,
        path: Path | None = None,
    ) -> None:
        """Wrap (kernel [in, out], bias [out]) layers, the last being the 2-output head."""
        self.layers = [(np.asarray(k, np.float64), np.asarray(b, np.float64)) for k, b in layers]
        self.spec = spec
        self.algo = algo
        self.param_checksum = param_checksum
        self.metadata = dict(metadata or {})
        self.path = path

    @property
    def obs_dim(self) -> int:
        """Observation length the network reads."""
        return int(self.layers[0][0].shape[0])

    @property
    def v_max(self) -> float:
        """Largest linear velocity in m/s."""
        return self.spec.v_max

    @property
    def w_max(self) -> float:
        """Largest angular velocity magnitude in rad/s."""
        return self.spec.w_max

    @classmethod
    def load(cls, path: str | Path, max_bytes: int = DEFAULT_MAX_FILE_BYTES) -> NumpyPolicy:
        """Read and validate an `actor.npz`; any fault raises PolicyFileError naming file and key.

        Checks: a readable npz without object arrays (`allow_pickle=False`), every key of
        `METADATA_KEYS` and every layer present with the right dtype and shape, kernels chaining
        from `obs_dim` through `hidden` to 2 outputs, no unexpected layers, finite weights and
        metadata, consistent beam layout and action bounds, and `weights_checksum` matching.
        `path` may also name a shipped policy (`jaxnav.policies`, e.g. "default") when no file
        of that name exists.
        """
        path = _resolve(path)
        rd = _Reader(path, _read_archive(path, max_bytes))
        version = rd.scalar("format_version", "int")
        if version != FORMAT_VERSION:
            raise rd.fail("format_version", f"format version {FORMAT_VERSION}", str(version))
        algo = rd.scalar("algo", "str", lambda a: a in ALGOS, f"one of {ALGOS}")
        obs_dim = rd.scalar("obs_dim", "int", lambda n: n >= 1, "an int >= 1")
        hidden = rd.get("hidden", "int", (None,))
        if hidden.size < 1 or np.any(hidden < 1):
            raise rd.fail("hidden", "a non-empty list of positive widths", repr(hidden.tolist()))
        positive = lambda x: x > 0
        v_max = rd.scalar("v_max", "float", positive, "a finite value > 0")
        w_max = rd.scalar("w_max", "float", positive, "a finite value > 0")
        max_range = rd.scalar("obs_max_range", "float", positive, "a finite value > 0")
        divisors = rd.get("obs_head_divisors", "float", (4,))
        if np.any(divisors <= 0):
            raise rd.fail("obs_head_divisors", "4 values > 0", repr(divisors.tolist()))
        for key, want in (("action_low", [0.0, -w_max]), ("action_high", [v_max, w_max])):
            got = rd.get(key, "float", (2,))
            if not np.allclose(got, want, rtol=1e-6, atol=1e-9):
                raise rd.fail(key, f"{want} (from v_max, w_max)", repr(got.tolist()))
        num_beams = rd.scalar("num_beams", "int", lambda n: n >= 1, "an int >= 1")
        group = rd.scalar("beam_group", "int", lambda n: n >= 1, "an int >= 1")
        history = stride = 1
        if "obs_history" in rd.arrays:
            history = rd.scalar("obs_history", "int", lambda n: n >= 1, "an int >= 1")
        if "history_stride" in rd.arrays:
            stride = rd.scalar("history_stride", "int", lambda n: n >= 1, "an int >= 1")
        clearance = 0.0
        is_flag = lambda c: c in (0, 1)
        if "obs_clearance" in rd.arrays and rd.scalar("obs_clearance", "int", is_flag, "0 or 1"):
            clearance = rd.scalar("robot_radius", "float", lambda r: r > 0, "a radius > 0 m")
        if num_beams % group or obs_dim != history * (4 + num_beams // group):
            raise rd.fail(
                "beam_group",
                f"a divisor of num_beams ({num_beams}) with obs_dim ({obs_dim}) = obs_history "
                f"({history}) x (4 + beams/group)",
                str(group),
            )
        rd.scalar("fov_deg", "float", lambda f: 0 < f <= 360, "a value in (0, 360]")
        angles = rd.get("beam_angles_rad", "float", (num_beams,))
        if np.any(np.diff(angles) <= 0) or np.any(np.abs(angles) > math.pi + 1e-9):
            raise rd.fail("beam_angles_rad", "strictly increasing angles in [-pi, pi]", "others")
        checksum_ok = lambda s: bool(_HEX64.match(s))
        param_sum = rd.scalar("param_checksum", "str", checksum_ok, "64 lowercase hex digits")
        stored_sum = rd.scalar("weights_checksum", "str", checksum_ok, "64 lowercase hex digits")

        widths = [obs_dim, *(int(h) for h in hidden), 2]
        layers = []
        for i in range(len(widths) - 1):
            k_key, b_key = layer_keys(i)
            layers.append(
                (
                    rd.get(k_key, "float32", (widths[i], widths[i + 1])),
                    rd.get(b_key, "float32", (widths[i + 1],)),
                )
            )
        for key in rd.arrays:
            m = _LAYER_KEY.match(key)
            if m and int(m.group(1)) >= len(layers):
                raise rd.fail(key, f"no such layer ({len(layers)} layers from `hidden`)", "extra")
        actual = weights_checksum(a for layer in layers for a in layer)
        if actual != stored_sum:
            raise rd.fail("weights_checksum", f"{actual} (of the stored layers)", stored_sum)

        spec = ObservationSpec(
            beam_angles=angles.astype(np.float64),
            beam_group=group,
            max_range=max_range,
            head_divisors=divisors.astype(np.float64),
            v_max=v_max,
            w_max=w_max,
            obs_history=history,
            history_stride=stride,
            clearance_radius=clearance,
        )
        metadata = {k: v for k, v in rd.arrays.items() if not _LAYER_KEY.match(k)}
        return cls(layers, spec, algo, param_sum, metadata, path)

    def pre_activation(self, obs: Sequence[float] | np.ndarray) -> np.ndarray:
        """The head's output z [..., 2] (before the squash) for obs [obs_dim] or [B, obs_dim]."""
        x = np.asarray(obs)
        if x.dtype.kind not in "biuf":
            raise ValueError(f"obs must be a real numeric array, got dtype {x.dtype}")
        if x.ndim not in (1, 2) or x.shape[-1] != self.obs_dim:
            raise ValueError(f"obs must have shape [{self.obs_dim}] or [B, {self.obs_dim}]")
        x = x.astype(np.float64)
        finite = np.isfinite(x)
        if not np.all(finite):
            bad = np.argwhere(~finite)[:5].tolist()
            raise ValueError(f"obs holds non-finite values (first at indices {bad})")
        h = x.reshape(-1, self.obs_dim)
        for kernel, bias in self.layers[:-1]:
            h = np.maximum(h @ kernel + bias, 0.0)
        kernel, bias = self.layers[-1]
        z = h @ kernel + bias
        return z[0] if x.ndim == 1 else z

    def __call__(self, obs: Sequence[float] | np.ndarray) -> np.ndarray:
        """Physical actions (v, omega) float64: [2] for obs [obs_dim], [B, 2] for [B, obs_dim].

        v = v_max sigmoid(z0) in [0, v_max], omega = w_max tanh(z1) in [-w_max, w_max].
        Non-finite observation values raise ValueError (never a silent action):
        `observation_from_scan` always produces finite observations from raw scans.
        """
        z = self.pre_activation(obs)
        v = self.spec.v_max * 0.5 * (1.0 + np.tanh(0.5 * z[..., 0]))  # = sigmoid, overflow-free
        w = self.spec.w_max * np.tanh(z[..., 1])
        return np.stack([v, w], axis=-1)

    def observation_from_scan(
        self,
        ranges: Sequence[float] | np.ndarray,
        angle_min: float,
        angle_increment: float,
        goal_xy_robot: Sequence[float] | np.ndarray,
        velocity: Sequence[float] | np.ndarray,
        range_max: float | None = None,
        *,
        nan_range: float = 0.0,
    ) -> np.ndarray:
        """`observation_from_scan` with this policy's beam layout and scaling: one observation
        [frame_dim] (stack them with `new_stack()` when `spec.obs_history` > 1)."""
        return observation_from_scan(
            ranges,
            angle_min,
            angle_increment,
            goal_xy_robot,
            velocity,
            range_max,
            nan_range=nan_range,
            spec=self.spec,
        )

    def new_stack(self) -> ObservationStack:
        """An empty `ObservationStack` for this policy's `obs_history` and `history_stride`."""
        return ObservationStack(self.spec)
