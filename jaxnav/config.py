"""Frozen configuration dataclasses; every number of SPEC.md lives here, nowhere else.

Fields that fix array shapes (beam count, robot radius via the collision window, knowledge cell
size) are static: changing them recompiles. Values one may want to randomise are copied into
`EnvParams` by `make_env` and traced.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

MAP_SCHEDULES = ("per-robot", "global")


@dataclass(frozen=True)
class EnvConfig:
    """Simulator, sensor, episode and reward settings (SPEC §2-§6)."""

    # --- robot and kinematics (SPEC §2) ---
    radius: float = 0.175
    """Robot disc radius in metres."""
    control_dt: float = 0.5
    """Seconds per control step (one `env.step`)."""
    max_substep_dt: float = 0.1
    """Longest integration sub-step in seconds; collision and goal are checked after each."""
    v_max: float = 0.5
    """Largest linear velocity command in m/s (the smallest is 0)."""
    w_max: float = 1.0
    """Largest angular velocity command magnitude in rad/s."""

    # --- LiDAR (SPEC §3) ---
    num_beams: int = 684
    """Beams per scan, spread evenly over `fov_deg` with both ends included; beam 0 rightmost."""
    fov_deg: float = 270.0
    """Field of view in degrees, centred on the heading."""
    max_range: float = 20.0
    """LiDAR range in metres; beams without a hit read this value."""
    range_noise: float = 0.004
    """Half-width in metres of the uniform per-beam noise (only applied when a key is given)."""
    beam_group: int = 12
    """Consecutive beams whose minimum forms one observation value (684 / 12 = 57)."""
    lidar_schedule: tuple[tuple[int, float], ...] = (
        (16, 1.0),
        (8, 0.25),
        (8, 0.08),
        (16, 0.02),
        (16, 0.004),
    )
    """Ray-marcher phases as (iterations, fraction of the batch's beam blocks): the first
    marches every beam, each later one the first blocks with an unfinished beam among the
    previous phase's, and the last repeats until every beam has ended (see
    `jaxnav.sim.lidar`). A speed setting only: the ranges are the same for any schedule."""

    # --- episode (SPEC §4) ---
    goal_radius: float = 0.5
    """Success when the distance to the goal is at most this, in metres (d_min)."""
    max_steps: int = 500
    """Steps before timeout (1500 in evaluation)."""
    spawn_margin: float = 0.1
    """Extra clearance in metres beyond the radius for sampled starts and goals."""
    min_goal_distance: float = 1.0
    """Smallest start-goal distance in metres."""

    # --- information gain (SPEC §5) ---
    knowledge_cell: float = 0.5
    """Cell size in metres of the per-robot known-cell grid used for the gain G."""

    # --- maps (SPEC §7) ---
    map_schedule: str = "per-robot"
    """`per-robot`: each robot redraws its map after `map_switch_episodes` of its own episodes;
    `global`: every robot takes a newly drawn map each time the total episode count passes a
    multiple of `map_switch_episodes` (handled by the batched wrapper)."""
    map_switch_episodes: int = 500
    """Episodes between map changes."""

    # --- reward (SPEC §6) ---
    reward: str = "ours"
    """Registered reward strategy name: ours, cimurs, cimurs_code, hu, grando, or a user's own."""
    reward_constants: tuple[tuple[str, float], ...] = ()
    """Overrides of the strategy's constants, as (name, value) pairs."""

    step_chunk: int = -1
    """Robots stepped together by `batch_step`: chunks of this many run one after the other so
    their working set stays in the CPU cache (measured faster on CPU); 0 = all at once;
    -1 = automatic (256 on CPU, all at once on accelerators)."""

    exact_final_obs: bool = False
    """If True, terminal steps scan twice so `info["final_obs"]` (and the rewards of truncated
    timeouts) use a scan at the terminal pose; if False the terminal observation's LiDAR part is
    the last scan before the final move (one scan per step, faster)."""

    # --- second fidelity, "realistic" (SPEC §9); the defaults switch every effect off ---
    max_accel_v: float | None = None
    """Largest |dv/dt| in m/s^2: the actual linear velocity moves towards the command by at most
    this times the sub-step length per sub-step; None = no limit (velocity = command at once)."""
    max_accel_w: float | None = None
    """Largest |d omega/dt| in rad/s^2, like `max_accel_v`; None = no limit."""
    latency_substeps: int = 0
    """Actuation latency in integration sub-steps (of control_dt / num_substeps seconds): a
    command takes effect only after this many sub-steps of its control step, the previous
    command acting meanwhile; 0..num_substeps."""
    range_noise_std: float = 0.0
    """Standard deviation in metres of Gaussian per-beam range noise, added to the uniform noise
    (only applied when a key is given)."""
    beam_dropout: float = 0.0
    """Probability that a beam is dropped and reads `max_range` (only applied when a key is
    given), in [0, 1)."""

    def __post_init__(self) -> None:
        errors = []
        positive = (
            "radius control_dt max_substep_dt v_max w_max max_range fov_deg goal_radius "
            "knowledge_cell min_goal_distance"
        ).split()
        for name in positive:
            if not getattr(self, name) > 0:
                errors.append(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("num_beams", "beam_group", "max_steps", "map_switch_episodes"):
            if int(getattr(self, name)) < 1:
                errors.append(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.num_beams % max(self.beam_group, 1):
            errors.append(
                f"num_beams ({self.num_beams}) must be a multiple of beam_group ({self.beam_group})"
            )
        if not self.lidar_schedule or any(
            int(n) < 1 or not 0 < f <= 1 for n, f in self.lidar_schedule
        ):
            errors.append(
                "lidar_schedule must be non-empty (iterations >= 1, fraction in (0, 1]), "
                f"got {self.lidar_schedule!r}"
            )
        if self.range_noise < 0:
            errors.append(f"range_noise must be >= 0, got {self.range_noise!r}")
        if self.step_chunk < -1:
            errors.append(
                f"step_chunk must be -1 (auto), 0 (off) or positive, got {self.step_chunk}"
            )
        if self.spawn_margin < 0:
            errors.append(f"spawn_margin must be >= 0, got {self.spawn_margin!r}")
        for name in ("max_accel_v", "max_accel_w"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                errors.append(
                    f"{name} must be None (no limit) or a finite value > 0, got {value!r}"
                )
        substeps = self.num_substeps if self.control_dt > 0 and self.max_substep_dt > 0 else 1
        if not isinstance(self.latency_substeps, int) or not (
            0 <= self.latency_substeps <= substeps
        ):
            errors.append(
                f"latency_substeps must be an int in [0, num_substeps = {substeps}], "
                f"got {self.latency_substeps!r}"
            )
        if not (math.isfinite(self.range_noise_std) and self.range_noise_std >= 0):
            errors.append(f"range_noise_std must be >= 0, got {self.range_noise_std!r}")
        if not 0 <= self.beam_dropout < 1:
            errors.append(f"beam_dropout must be in [0, 1), got {self.beam_dropout!r}")
        if self.map_schedule not in MAP_SCHEDULES:
            errors.append(f"map_schedule must be one of {MAP_SCHEDULES}, got {self.map_schedule!r}")
        if errors:
            raise ValueError("invalid EnvConfig: " + "; ".join(errors))

    @property
    def num_groups(self) -> int:
        """Number of decimated LiDAR values in the observation (57)."""
        return self.num_beams // self.beam_group

    @property
    def obs_dim(self) -> int:
        """Observation length: goal distance, bearing, v, omega, then the group minima (61)."""
        return 4 + self.num_groups

    @property
    def num_substeps(self) -> int:
        """Integration sub-steps per control step."""
        return max(1, math.ceil(self.control_dt / self.max_substep_dt - 1e-9))

    @property
    def ideal_actuator(self) -> bool:
        """True when the velocity equals the command at once (no acceleration limit, no latency)."""
        return self.max_accel_v is None and self.max_accel_w is None and not self.latency_substeps

    def replace(self, **changes) -> EnvConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


def reward_constants(**constants: float) -> tuple[tuple[str, float], ...]:
    """Pack keyword overrides into the hashable form `EnvConfig.reward_constants` stores."""
    return tuple(sorted((k, float(v)) for k, v in constants.items()))


EVAL_ENV = EnvConfig(max_steps=1500)
"""The evaluation protocol's environment: the training defaults with a 1500-step timeout."""


FIDELITY_FIELDS = (
    "radius",
    "range_noise",
    "range_noise_std",
    "beam_dropout",
    "max_accel_v",
    "max_accel_w",
    "latency_substeps",
)
"""The EnvConfig fields a fidelity sets."""

FIDELITIES: dict[str, dict[str, object]] = {
    "default": {k: EnvConfig.__dataclass_fields__[k].default for k in FIDELITY_FIELDS},
    "realistic": dict(
        radius=0.26,
        range_noise=0.0,
        range_noise_std=0.02,
        beam_dropout=0.01,
        max_accel_v=0.5,
        max_accel_w=1.5,
        latency_substeps=1,
    ),
}
"""Simulator fidelities by name: the EnvConfig fields each one sets (SPEC §2-§3 and §9).
`realistic` is the sim-to-sim analogue of the paper's CoppeliaSim runs [choice]: acceleration
limits 0.5 m/s^2 and 1.5 rad/s^2, one 0.1 s sub-step of actuation latency, Gaussian range noise
sigma = 0.02 m instead of the uniform +-0.004 m, 1% of beams dropped (reading max range) and a
Pioneer P3-DX radius of 0.26 m. Add an entry to offer another fidelity."""


def fidelity_config(name: str, base: EnvConfig | None = None) -> EnvConfig:
    """`base` (default EnvConfig()) with the fields of fidelity `name` set (see FIDELITIES).

    Every field a fidelity lists takes its value; all others (episode length, reward, LiDAR
    layout, ...) come from `base`. Unknown names raise ValueError listing the known ones.
    """
    if name not in FIDELITIES:
        raise ValueError(f"unknown fidelity {name!r}; expected one of {tuple(FIDELITIES)}")
    return (base if base is not None else EnvConfig()).replace(**FIDELITIES[name])
