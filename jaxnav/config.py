"""Every setting of jaxnav, in one place: frozen dataclasses, and the presets as instances.

- `EnvConfig`: simulator, sensor, episode, maps and reward (`RewardConstants` overrides);
- `AgentConfig`: the learner (algorithm, networks, optimisers);
- `TrainConfig`: the compiled training program (env + agent + robots, budget, replay, seed);
- `RunConfig`: the host side of one run (folder, logging, checkpoints, evaluations);
- `PRESETS`: named (TrainConfig, RunConfig) pairs; `config_to_dict` / `train_config_from_dict` /
  `run_config_from_dict` convert to and from the JSON of a run folder's `config.json`.

Every other module reads these; none keeps a copy of a number that lives here. Fields that fix
array shapes (beam count, robot radius via the collision window, knowledge cell size) are static:
changing them recompiles. Values one may want to randomise are copied into `EnvParams` by
`make_env` and traced. Section numbers (§N) refer to `docs/paper.md`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

MAP_SCHEDULES = ("per-robot", "global", "cycle")
ALGOS = ("sac", "td3")


class ConfigError(ValueError):
    """A setting, or a combination of settings, that cannot run; the message names the field."""


@dataclass(frozen=True)
class RewardConstants:
    """Overrides of the chosen reward's constants; unset (None) keeps the strategy's own value.

    Setting a constant the chosen reward does not have is an error naming the reward's constants.
    The robot's radius, v_max and LiDAR range that some rewards use are the env's, not set here.
    """

    r_arrive: float | None = None
    """Reward on reaching the goal (ours 100, cimurs 80, hu 40, grando 100)."""
    r_collision: float | None = None
    """Reward on a collision (ours -200, cimurs -100, hu -1, grando -10)."""
    r_timeout: float | None = None
    """ours: reward of the terminal timeout step (-200)."""
    front_start: int | None = None
    """ours: first front beam of the clearance term, inclusive (336)."""
    front_end: int | None = None
    """ours: end front beam of the clearance term, exclusive (348)."""
    c_v: float | None = None
    """cimurs_code: weight of v (0.5)."""
    c_omega: float | None = None
    """cimurs_code: weight of |omega| (0.5)."""
    c_obstacle: float | None = None
    """cimurs_code: weight of the obstacle term (0.5)."""
    obstacle_margin: float | None = None
    """cimurs_code: metres; the obstacle term is max(0, margin - l_min) (1.0)."""
    c_d: float | None = None
    """hu: reward per metre of progress towards the goal (40)."""
    r_cpo: float | None = None
    """hu: penalty when the nearest obstacle is closer than two radii (-1)."""
    r_av: float | None = None
    """hu: penalty when |omega| exceeds w_turn (-1)."""
    r_lv: float | None = None
    """hu: penalty when v is below v_low_frac * v_max (-1)."""
    w_turn: float | None = None
    """hu: rad/s above which turning is penalised (0.8)."""
    v_low_frac: float | None = None
    """hu: fraction of v_max below which slow driving is penalised (0.2)."""
    extra: tuple[tuple[str, float], ...] = ()
    """Constants of a user-registered reward, as (name, value) pairs."""

    def overrides(self) -> dict[str, float]:
        """The constants that are set, by name (the `extra` pairs included)."""
        out = {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.name != "extra" and getattr(self, f.name) is not None
        }
        out.update((str(k), v) for k, v in self.extra)
        return out


@dataclass(frozen=True)
class EnvConfig:
    """Simulator, sensor, episode and reward settings (§2-§6)."""

    # --- robot and kinematics (§2) ---
    radius: float = 0.175
    """Robot disc radius in metres (of every evaluation trial, and of training episodes unless
    `radius_range` is set)."""
    radius_range: tuple[float, float] | None = None
    """(smallest, largest) robot radius in metres, or None: each training episode (`reset` and
    the auto-reset) draws its robot's radius uniformly from this range, a domain randomisation
    for robots of other sizes; `reset_to` (evaluation) keeps `radius`. The policy does not
    observe the radius. Spawn cells and free regions are those of the largest robot."""
    control_dt: float = 0.5
    """Seconds per control step (one `env.step`)."""
    max_substep_dt: float = 0.1
    """Longest integration sub-step in seconds; collision and goal are checked after each."""
    v_max: float = 0.5
    """Largest linear velocity command in m/s (the smallest is 0)."""
    w_max: float = 1.0
    """Largest angular velocity command magnitude in rad/s."""

    # --- LiDAR (§3) ---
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
    obs_clearance: bool = False
    """If True the policy sees each group's minimum range less the robot's radius, clipped at
    0 (the clearance left along the beam), over `max_range`, instead of the range itself: a
    robot of another size sees its own margin (the episode's radius with `radius_range`;
    `jaxnav.deploy.Controller(robot_radius=...)` on a robot). Rewards still read the ranges."""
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

    # --- episode (§4) ---
    goal_radius: float = 0.5
    """Success when the distance to the goal is at most this, in metres (d_min)."""
    max_steps: int = 500
    """Steps before timeout (1500 in evaluation)."""
    spawn_margin: float = 0.1
    """Extra clearance in metres beyond the radius for sampled starts and goals."""
    min_goal_distance: float = 1.0
    """Smallest start-goal distance in metres."""

    # --- information gain (§5) ---
    knowledge_cell: float = 0.5
    """Cell size in metres of the per-robot known-cell grid used for the gain G."""

    # --- maps (§7) ---
    map_schedule: str = "per-robot"
    """`per-robot`: each robot redraws its map after `map_switch_episodes` of its own episodes;
    `global`: every robot takes a newly drawn map each time the total episode count passes a
    multiple of `map_switch_episodes` (handled by the batched wrapper); `cycle`: as `global`,
    but the maps take turns in the bank's order from a drawn first one, so that each map gets
    its share of the blocks however few there are."""
    map_switch_episodes: int = 500
    """Episodes between map changes."""
    map_switch_steps: int = 0
    """With the `global` or `cycle` schedule, > 0 counts the blocks in transitions instead of
    episodes: the batch's map changes after this many robot-steps summed over all robots, so
    every map gets the same share of the training budget however long its episodes last (at
    most one change per control step). 0: blocks of `map_switch_episodes` episodes."""

    # --- reward (§6) ---
    reward: str = "ours"
    """Registered reward strategy name: ours, cimurs, cimurs_code, hu, grando, or a user's own."""
    reward_constants: RewardConstants = field(default_factory=RewardConstants)
    """Overrides of the strategy's constants (unset: the strategy's own)."""

    step_chunk: int = -1
    """Robots stepped together by `batch_step`: chunks of this many run one after the other so
    their working set stays in the CPU cache (faster on CPU); 0 = all at once;
    -1 = automatic (256 on CPU, all at once on accelerators)."""

    exact_final_obs: bool = False
    """If True, terminal steps scan twice so `info["final_obs"]` (and the rewards of truncated
    timeouts) use a scan at the terminal pose; if False the terminal observation's LiDAR part is
    the last scan before the final move (one scan per step, faster)."""

    # --- second fidelity, "realistic" (§9); the defaults switch every effect off ---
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

    # --- the policy's memory ---
    obs_history: int = 1
    """Observations stacked into what the policy sees, newest first: the current one and the
    `obs_history - 1` before it, `history_stride` control steps apart (an episode's first
    observation fills the places before its start). 1 = the paper's single observation."""
    history_stride: int = 1
    """Control steps between two stacked observations (with `obs_history` > 1)."""

    def __post_init__(self) -> None:
        """Accept the reward constants as (name, value) pairs or a dict; validate every field."""
        if not isinstance(self.reward_constants, RewardConstants):
            object.__setattr__(
                self, "reward_constants", reward_constants(**dict(self.reward_constants))
            )
        errors = []
        positive = (
            "radius control_dt max_substep_dt v_max w_max max_range fov_deg goal_radius "
            "knowledge_cell min_goal_distance"
        ).split()
        for name in positive:
            if not getattr(self, name) > 0:
                errors.append(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in (
            "num_beams",
            "beam_group",
            "max_steps",
            "map_switch_episodes",
            "obs_history",
            "history_stride",
        ):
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
        if self.radius_range is not None:
            rng = tuple(self.radius_range)
            if not (len(rng) == 2 and all(math.isfinite(r) for r in rng) and 0 < rng[0] <= rng[1]):
                errors.append(
                    "radius_range must be None or (smallest, largest) metres with "
                    f"0 < smallest <= largest, got {self.radius_range!r}"
                )
            else:
                object.__setattr__(self, "radius_range", (float(rng[0]), float(rng[1])))
        if self.map_schedule not in MAP_SCHEDULES:
            errors.append(f"map_schedule must be one of {MAP_SCHEDULES}, got {self.map_schedule!r}")
        if int(self.map_switch_steps) < 0:
            errors.append(f"map_switch_steps must be >= 0, got {self.map_switch_steps!r}")
        elif self.map_switch_steps and not self.batch_schedule:
            errors.append(
                "map_switch_steps counts the blocks of a batch schedule: it needs map_schedule "
                f"'global' or 'cycle', got {self.map_schedule!r}"
            )
        if errors:
            raise ConfigError("invalid EnvConfig: " + "; ".join(errors))

    @property
    def batch_schedule(self) -> bool:
        """Whether the whole batch shares one map at a time (`global` or `cycle`)."""
        return self.map_schedule in ("global", "cycle")

    @property
    def num_groups(self) -> int:
        """Number of decimated LiDAR values in the observation (57)."""
        return self.num_beams // self.beam_group

    @property
    def frame_dim(self) -> int:
        """Length of one observation: goal distance, bearing, v, omega, the group minima (61)."""
        return 4 + self.num_groups

    @property
    def obs_dim(self) -> int:
        """Length of what the policy sees: `obs_history` observations (61 by default)."""
        return self.frame_dim * self.obs_history

    @property
    def history_steps(self) -> int:
        """Past observations a state keeps for the stack: (obs_history - 1) * history_stride."""
        return (self.obs_history - 1) * self.history_stride

    @property
    def num_substeps(self) -> int:
        """Integration sub-steps per control step."""
        return max(1, math.ceil(self.control_dt / self.max_substep_dt - 1e-9))

    @property
    def largest_radius(self) -> float:
        """Radius in metres of the largest robot an episode can have (maps are banked for it)."""
        return max(self.radius, self.radius_range[1]) if self.radius_range else self.radius

    @property
    def ideal_actuator(self) -> bool:
        """True when the velocity equals the command at once (no acceleration limit, no latency)."""
        return self.max_accel_v is None and self.max_accel_w is None and not self.latency_substeps

    def replace(self, **changes) -> EnvConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


def reward_constants(**constants: float) -> RewardConstants:
    """`RewardConstants` from keyword overrides; names it has no field for go to `extra`."""
    known = {f.name for f in dataclasses.fields(RewardConstants)} - {"extra"}
    extra = tuple(sorted((k, float(v)) for k, v in constants.items() if k not in known))
    return RewardConstants(**{k: v for k, v in constants.items() if k in known}, extra=extra)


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
"""Simulator fidelities by name: the EnvConfig fields each one sets (§2-§3 and §9).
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


@dataclass(frozen=True)
class AgentConfig:
    """Learner hyper-parameters (§7, Table 1 of the paper); the action bounds are the env's
    (`EnvConfig.v_max`, `EnvConfig.w_max`)."""

    algo: str = "sac"
    """Learning algorithm: `sac` (soft actor-critic) or `td3` (twin delayed DDPG)."""
    hidden: tuple[int, ...] = (512, 512, 512)
    """Widths of the dense ReLU layers of the actor and of each critic."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 3e-4
    """Adam learning rate of the twin critics."""
    alpha_lr: float = 3e-4
    """Adam learning rate of SAC's log-temperature (unused by TD3)."""
    batch_size: int = 256
    """Transitions per gradient update (sampled uniformly from the replay buffer)."""
    gamma: float = 0.99
    """Discount factor per control step."""
    tau: float = 0.005
    """Polyak rate of the target networks: target <- tau * online + (1 - tau) * target."""
    init_temperature: float = 1.0
    """SAC: initial entropy temperature alpha (the log-temperature starts at its log)."""
    target_entropy: float = -2.0
    """SAC: target policy entropy in nats, measured in the normalised action box [-1, 1]^2
    (-2 = -dim(A), the usual heuristic for tanh-squashed actions)."""
    log_std_min: float = -5.0
    """SAC: smallest log standard deviation of the Gaussian pre-activation."""
    log_std_max: float = 2.0
    """SAC: largest log standard deviation of the Gaussian pre-activation."""
    exploration_noise: float = 0.1
    """TD3: std of the Gaussian noise `act` adds when not deterministic, in units of the action
    half-range (i.e. in the normalised box [-1, 1]^2; 0.1 is 0.025 m/s and 0.1 rad/s by default)."""
    policy_noise: float = 0.2
    """TD3: std of the target-policy smoothing noise, in units of the action half-range."""
    noise_clip: float = 0.5
    """TD3: the smoothing noise is clipped to [-noise_clip, noise_clip] half-ranges."""
    policy_delay: int = 2
    """TD3: the actor and all targets are updated on every `policy_delay`-th critic update."""

    def __post_init__(self) -> None:
        """Normalise `hidden` to a tuple and validate every field (ValueError names the field)."""
        if not isinstance(self.hidden, tuple):
            object.__setattr__(self, "hidden", tuple(self.hidden))
        errors = []
        if self.algo not in ALGOS:
            errors.append(f"algo must be one of {ALGOS}, got {self.algo!r}")
        if len(self.hidden) == 0 or any(
            not isinstance(h, int) or isinstance(h, bool) or h < 1 for h in self.hidden
        ):
            errors.append(f"hidden must be a non-empty tuple of positive ints, got {self.hidden!r}")
        positive = ("actor_lr critic_lr alpha_lr tau init_temperature").split()
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                errors.append(f"{name} must be a finite number > 0, got {value!r}")
        if not self.tau <= 1:
            errors.append(f"tau must be <= 1, got {self.tau!r}")
        if not 0 <= self.gamma <= 1:
            errors.append(f"gamma must be in [0, 1], got {self.gamma!r}")
        for name in ("exploration_noise", "policy_noise", "noise_clip"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                errors.append(f"{name} must be a finite number >= 0, got {value!r}")
        for name in ("batch_size", "policy_delay"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                errors.append(f"{name} must be an int >= 1, got {value!r}")
        for name in ("target_entropy", "log_std_min", "log_std_max"):
            if not math.isfinite(getattr(self, name)):
                errors.append(f"{name} must be finite, got {getattr(self, name)!r}")
        if not self.log_std_min < self.log_std_max:
            errors.append(
                f"log_std_min ({self.log_std_min!r}) must be < log_std_max ({self.log_std_max!r})"
            )
        if errors:
            raise ConfigError("invalid AgentConfig: " + "; ".join(errors))

    def replace(self, **changes: Any) -> AgentConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run needs besides the maps' contents."""

    env: EnvConfig = field(default_factory=EnvConfig)
    """Simulator, sensor, episode and reward settings."""
    agent: AgentConfig = field(default_factory=AgentConfig)
    """Learner settings (algorithm, networks, optimiser)."""
    maps: tuple[str, ...] = ("maps/train_small.yaml",)
    """Training maps: map YAML files (relative to the working directory), bundled map names
    (train_small, ..., test_3) or `procedural:` specs; files and names may end with
    `:unknown=obstacle` (see `jaxnav.mapgen.load_maps`)."""
    num_envs: int = 64
    """Robots stepping in lockstep."""
    updates_per_iter: int = 1
    """Gradient updates after each iteration (one transition per robot)."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions (split evenly over the robots)."""
    warmup_steps: int = 10_000
    """Transitions collected with uniform random actions before the policy acts and learns."""
    total_steps: int = 0
    """Stop after this many transitions (0 = no step limit)."""
    total_episodes: int = 0
    """Stop after this many finished episodes (0 = no episode limit)."""
    delayed_reward: bool | None = None
    """Spread terminal rewards over the last `delayed_horizon` stored transitions (§7);
    None = on for TD3, off for SAC."""
    delayed_horizon: int = 10
    """Transitions a terminal reward is spread back over."""
    seed: int = 0
    """Seed of every random number in the run."""

    def __post_init__(self) -> None:
        errors = []
        for name in ("num_envs", "updates_per_iter", "buffer_size", "delayed_horizon"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                errors.append(f"{name} must be an int >= 1, got {value!r}")
        for name in ("warmup_steps", "total_steps", "total_episodes"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 0:
                errors.append(f"{name} must be an int >= 0, got {value!r}")
        if isinstance(self.buffer_size, int) and isinstance(self.num_envs, int):
            if self.buffer_size < self.num_envs:
                errors.append(
                    f"buffer_size ({self.buffer_size}) must hold at least one transition per "
                    f"robot (num_envs = {self.num_envs})"
                )
            elif self.agent.batch_size > self.buffer_size:
                errors.append(
                    f"batch_size ({self.agent.batch_size}) must not exceed buffer_size "
                    f"({self.buffer_size})"
                )
            elif self.num_envs >= 1 and self.capacity_per_env > 2**31 - 1:  # int32 slot index
                errors.append(
                    f"buffer_size ({self.buffer_size}): {self.capacity_per_env:,} slots per "
                    f"robot exceed the replay buffer's int32 index range (at most "
                    f"{(2**31 - 1) * self.num_envs:,} transitions for {self.num_envs} robots)"
                )
        if not isinstance(self.maps, tuple):
            object.__setattr__(self, "maps", tuple(self.maps))
        if not self.maps:
            errors.append("maps must name at least one map file")
        if errors:
            raise ConfigError("invalid TrainConfig: " + "; ".join(errors))

    @property
    def capacity_per_env(self) -> int:
        """Replay slots per robot."""
        return max(1, self.buffer_size // self.num_envs)

    @property
    def use_delayed_reward(self) -> bool:
        """Whether terminal rewards are spread back (the TD3 default)."""
        if self.delayed_reward is None:
            return self.agent.algo == "td3"
        return self.delayed_reward

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


TRAIN_MAPS = ("train_small", "train_medium", "train_large")
"""The bundled training maps (§9) by name (found from any folder), trained on by every preset but
smoke."""

TRANSFER_MAPS = (
    "procedural:office:seed=0:count=2:size=30x14:res=0.05:slam=1",
    "procedural:rooms:seed=0:count=2:size=18:res=0.03:slam=1",
    "procedural:traps:seed=0:count=2:size=24:res=0.05:slam=1",
    "procedural:boxes:seed=0:count=2:size=30:res=0.1:slam=1",
)
"""Procedural maps with SLAM artefacts (`jaxnav.artefacts`) that the `transfer` preset trains on
beside `TRAIN_MAPS`: two each of offices, rooms, U-traps and a cluttered hall, 18-30 m across at
0.03, 0.05 and 0.1 m, from training seeds (never the held-out suite's stream)."""

BUDGET_FIELDS = ("total_steps", "total_episodes")
"""TrainConfig fields that may change when a run is resumed (its budget)."""


@dataclass(frozen=True)
class RunConfig:
    """The host side of one run: its folder, logging, checkpoints and evaluations."""

    out: str | None = None
    """Run folder (default: runs/<algo>-<reward>-seed<seed>)."""
    log_every: int = 500
    """Iterations per compiled chunk: one metrics row and one progress update each."""
    checkpoint_every: int = 5000
    """Iterations between checkpoints, rounded up to a multiple of log_every."""
    keep_checkpoints: int = 3
    """Checkpoints kept (older ones are deleted)."""
    light_checkpoints: bool = False
    """Leave the replay buffer out of checkpoints (smaller; resume is then not exact)."""
    eval_maps: tuple[str, ...] = ()
    """Held-out maps (files or procedural specs, as --maps) evaluated during training
    (generalisation), logged to RUN/eval.csv."""
    eval_every: int = 0
    """Iterations between evaluations on --eval-maps (0 = never; rounded to log_every)."""
    periodic_eval_trials: int = 60
    """Trials per map in each periodic evaluation (1500-step timeout, deterministic policy)."""
    eval_trials: int = 200
    """Evaluation trials per training map at the end (deterministic policy, 1500-step timeout);
    0 skips it (summary.json's "eval" is then {}; evaluate later with eval.py --run)."""
    num_seeds: int = 1
    """Seeds trained side by side in one compiled program (a vmapped seed axis): --seed,
    --seed + 1, ...; each gets RUN/seed<S>/, a complete run folder (eval.py --run RUN/seed<S>),
    and RUN/summary.json lists every seed's. One device and one process only. Seed S matches
    `--seed S` alone bit for bit until the first gradient update, then to float rounding; an
    episode budget runs until every seed has reached it."""

    def __post_init__(self) -> None:
        """Validate every field (ConfigError names the flag)."""
        if not isinstance(self.eval_maps, tuple):
            object.__setattr__(self, "eval_maps", tuple(self.eval_maps))
        errors = []
        for name in (
            "log_every",
            "checkpoint_every",
            "keep_checkpoints",
            "periodic_eval_trials",
            "num_seeds",
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                errors.append(f"--{name.replace('_', '-')} must be an int >= 1, got {value!r}")
        for name in ("eval_every", "eval_trials"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                errors.append(f"--{name.replace('_', '-')} must be an int >= 0, got {value!r}")
        if errors:
            raise ConfigError("; ".join(errors))

    def replace(self, **changes: Any) -> RunConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class Preset:
    """A named starting point: the training program and the run options; flags override it."""

    train: TrainConfig
    run: RunConfig
    summary: str
    """One line for `--help`."""


GLOBAL_MAPS = EnvConfig(map_schedule="global")
"""The env of the presets that train on several maps: the paper's schedule, a new map after
every `map_switch_episodes` (500) episodes counted over the whole batch of robots."""

DEFAULT_ENV = GLOBAL_MAPS.replace(obs_history=3, history_stride=4)
"""The default preset's simulator: the paper's map schedule, and an actor that sees its
observations of now, 2 s and 4 s before (docs/results.md section 10: over six seeds none
collapsed and test_1 rose significantly)."""

_DEFAULT_TRAIN = TrainConfig(
    agent=AgentConfig(hidden=(256, 256), batch_size=256),
    env=DEFAULT_ENV,
    maps=TRAIN_MAPS,
    num_envs=32,
    updates_per_iter=2,
    buffer_size=1_000_000,
    warmup_steps=10_000,
    total_steps=640_000,
    delayed_reward=True,
    delayed_horizon=3,
)
"""The default preset's training program (the transfer preset changes its maps, schedule and
budget)."""

PRESETS: dict[str, Preset] = {
    "default": Preset(
        _DEFAULT_TRAIN,
        RunConfig(),
        "a laptop CPU: 2x256 networks (faster per update on a CPU than the paper's 3x512), 32 "
        "robots, two updates per iteration, terminal rewards spread over the last 3 "
        "transitions, an actor that sees 0, 2 and 4 s back (stacked observations), 640k "
        "transitions on the three training maps (a new map every 500 of the batch's episodes)",
    ),
    "transfer": Preset(
        _DEFAULT_TRAIN.replace(
            env=EnvConfig(map_schedule="per-robot", map_switch_episodes=5),
            maps=TRAIN_MAPS + TRANSFER_MAPS,
            total_steps=1_280_000,
        ),
        RunConfig(),
        "for maps unlike the bundled ones: the default's learner on 11 maps at once (the three "
        "training maps and eight SLAM-like procedural maps: offices, rooms, U-traps, a hall; "
        "0.03-0.1 m cells), each robot drawing a new map every 5 of its episodes, for twice "
        "the default's budget (1.28 M transitions)",
    ),
    "smoke": Preset(
        TrainConfig(
            agent=AgentConfig(hidden=(32, 32), batch_size=64),
            maps=("train_small",),
            num_envs=8,
            updates_per_iter=1,
            buffer_size=20_000,
            warmup_steps=500,
            total_steps=4_000,
        ),
        RunConfig(log_every=50, checkpoint_every=200, eval_trials=30),
        "seconds, for tests and CI: tiny networks, 8 robots, 4000 transitions on train_small",
    ),
    "gpu": Preset(
        TrainConfig(
            agent=AgentConfig(hidden=(256, 256), batch_size=1024),
            env=GLOBAL_MAPS,
            maps=TRAIN_MAPS,
            num_envs=1024,
            updates_per_iter=16,
            buffer_size=2_000_000,
            warmup_steps=20_000,
            total_steps=50_000_000,
            delayed_reward=True,
        ),
        RunConfig(log_every=50, checkpoint_every=1000),
        "one accelerator: 1024 robots, 16 updates of batch 1024 per iteration (a starting "
        "point; `python -m jaxnav.bench gpu` measures it)",
    ),
    "paper": Preset(
        TrainConfig(
            agent=AgentConfig(hidden=(512, 512, 512), batch_size=256),
            env=GLOBAL_MAPS,
            maps=TRAIN_MAPS,
            num_envs=64,
            updates_per_iter=64,
            buffer_size=1_000_000,
            warmup_steps=10_000,
            total_episodes=20_000,
        ),
        RunConfig(),
        "the paper's settings (§7): 3x512 networks, batch 256, one update per collected "
        "transition, 20 000 episodes; for accelerators",
    ),
}
"""The named presets; `python train.py --preset NAME --help` shows one's values."""


# --------------------------------------------------------------------------- JSON round trip


def config_to_dict(cfg: Any) -> dict:
    """A config dataclass as plain JSON-able data (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=list))


def _tuples(value: Any) -> Any:
    """JSON lists back to the tuples the frozen configs hold (recursively)."""
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    return value


def _fields_of(cls: type, data: Any, where: str, dropped: tuple[str, ...] = ()) -> dict:
    """Keyword arguments of `cls` from its JSON dict: unknown keys are errors, missing keys
    default, keys in `dropped` (fields that older versions wrote) are ignored."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a JSON object, got {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names - set(dropped))
    if unknown:
        raise ConfigError(
            f"{where}: unknown fields {unknown} (written by a newer jaxnav?); "
            f"known fields: {sorted(names)}"
        )
    return {k: _tuples(v) for k, v in data.items() if k in names}


def env_config_from_dict(doc: Any, where: str = "env") -> EnvConfig:
    """The EnvConfig a JSON dict describes (ConfigError naming the field if it cannot be)."""
    kwargs = _fields_of(EnvConfig, doc, where)
    constants = kwargs.get("reward_constants")
    try:
        if isinstance(constants, tuple):  # jaxnav <= 0.1 wrote (name, value) pairs
            kwargs["reward_constants"] = reward_constants(**dict(constants))
        elif constants is not None:
            kwargs["reward_constants"] = RewardConstants(
                **_fields_of(RewardConstants, constants, f"{where}: reward_constants")
            )
        return EnvConfig(**kwargs)
    except (TypeError, ValueError) as err:
        if str(err).startswith(where):  # already names the file and section
            raise
        raise ConfigError(f"{where}: {err}") from err


def train_config_from_dict(doc: Any, where: str = "config.json: train") -> TrainConfig:
    """The TrainConfig a run's `config.json["train"]` describes (ConfigError if it cannot be)."""
    kwargs = _fields_of(TrainConfig, doc, where)
    env = env_config_from_dict(doc.get("env", {}), f"{where}: env")
    try:
        # Older versions stored the action bounds in the agent too; they are the env's.
        agent_doc = (
            {k: v for k, v in doc.get("agent", {}).items() if k not in ("v_max", "w_max")}
            if isinstance(doc.get("agent", {}), dict)
            else doc.get("agent")
        )
        kwargs["agent"] = AgentConfig(**_fields_of(AgentConfig, agent_doc, f"{where}: agent"))
        kwargs["env"] = env
        return TrainConfig(**kwargs)
    except (TypeError, ValueError) as err:
        if str(err).startswith(where):  # already names the file and section
            raise
        raise ConfigError(f"{where}: {err}") from err


def run_config_from_dict(doc: Any, where: str = "config.json: run") -> RunConfig:
    """The RunConfig a run's `config.json["run"]` describes (ConfigError if it cannot be)."""
    try:
        return RunConfig(**_fields_of(RunConfig, doc, where))
    except (TypeError, ValueError) as err:
        if str(err).startswith(where):  # already names the file and section
            raise
        raise ConfigError(f"{where}: {err}") from err


@dataclass(frozen=True)
class LaunchConfig:
    """How this process joins a multi-host run (per process; not recorded in config.json).
    Without any of them and the JAX_* variables: one process on all local devices."""

    coordinator: str | None = None
    """HOST:PORT of process 0's coordinator, the same for every process (default
    $JAX_COORDINATOR_ADDRESS)."""
    num_processes: int | None = None
    """Number of processes (default $JAX_NUM_PROCESSES)."""
    process_id: int | None = None
    """This process's index in [0, num_processes) (default $JAX_PROCESS_ID)."""
    collective_timeout_s: float | None = None
    """Multi-process runs: seconds one chunk of the training loop (its collectives, metrics,
    periodic evaluation and checkpoint; a chunk that compiles is not timed) may take before
    this process decides another one hangs, prints how to resume every process and exits with
    status 5 (default 600: many times a slow chunk plus a large checkpoint write, so that a
    working cluster never trips it; a dead process is noticed sooner, by its closed
    connections or its missing heartbeats)."""

    def flags(self) -> tuple[str, ...]:
        """The command-line flags that give these settings (for a printed resume command)."""
        out: list[str] = []
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is not None:
                out += [f"--{f.name.replace('_', '-')}", str(value)]
        return tuple(out)


@dataclass(frozen=True)
class EvalConfig:
    """An evaluation by the §8 protocol: which policy, which maps, how many trials.

    Give either `run` (its config.json and newest checkpoint, or `checkpoint`) or `actor` with
    at least one map. Per map, trial t uses start/goal pair t mod P and its own key folded from
    (seed, t); the policy is deterministic.
    """

    run: str | None = None
    """Run folder written by train.py (uses its config.json and checkpoints/)."""
    checkpoint: int | None = None
    """Checkpoint step of --run to evaluate (default: the newest one)."""
    actor: str | None = None
    """Exported actor.npz (NumpyPolicy format) to evaluate instead of a run, or the name of a
    shipped policy (`default`, `transfer`: `jaxnav.policies.names()`); needs --map."""
    map: tuple[str, ...] = ()
    """Map YAML (ROS map_server) or procedural spec to evaluate on; repeat the flag for several
    maps (default with --run: the run's training maps)."""
    pairs: tuple[str, ...] = ()
    """Start/goal pairs YAML, one per --map in the same order (default: STEM.pairs.yaml beside
    each map if present, else 15 pairs drawn with the spawn sampler from a fixed seed)."""
    trials: int = 500
    """Trials per map (they cycle through the pairs)."""
    seed: int = 0
    """Seed the trial keys are folded from (start heading, sensor noise)."""
    max_steps: int = EVAL_ENV.max_steps
    """Timeout in control steps (§8)."""
    fidelity: str = "default"
    """Simulator fidelity: default (§2-§3) or realistic (§9: acceleration limits, latency,
    Gaussian noise, dropped beams, radius 0.26 m)."""
    out: str | None = None
    """Output JSON (default: RUN/eval.json with --run, ./eval.json with --actor)."""
    render: bool = False
    """Also write OUT_STEM_<map>.png (trajectories of the first --render-trials trials) and
    OUT_STEM_<map>.gif (trial 0 animated) beside the output JSON."""
    render_trials: int = 15
    """Trials drawn in each --render picture."""
    trial_chunk: int = -1
    """Trials stepped together per rollout call, grouped by pair, so that finished chunks stop
    costing: -1 = automatic (32 on a CPU, all at once on an accelerator), 0 = all at once.
    Outcomes can differ in rare trials between chunk sizes (rounding; see BENCHMARKS.md)."""
    guide_lookahead: float = 0.0
    """Metres of path ahead for a global planner's waypoint: > 0 gives the policy, at every
    step, the point this far along the shortest path to the goal (planned on the map for the
    robot's radius, `jaxnav.planning`; nearer where a straight run to it would cut a corner)
    as its goal, as on a robot under a global planner; success is still judged at the goal.
    0 = the goal itself (the paper's protocol)."""

    def __post_init__(self) -> None:
        """Check the settings alone (no file is read); ConfigError names the flag."""
        for name in ("map", "pairs"):
            if not isinstance(getattr(self, name), tuple):
                object.__setattr__(self, name, tuple(getattr(self, name)))
        problem = self._problem()
        if problem:
            raise ConfigError(problem)

    def _problem(self) -> str | None:
        if (self.run is None) == (self.actor is None):
            return "give exactly one of --run RUN_DIR or --actor actor.npz"
        if self.checkpoint is not None and self.run is None:
            return "--checkpoint needs --run"
        if self.checkpoint is not None and self.checkpoint < 0:
            return f"--checkpoint must be >= 0, got {self.checkpoint}"
        if self.actor is not None and not self.map:
            return "--actor needs at least one --map"
        for name, low in (("trials", 1), ("max_steps", 1), ("render_trials", 1)):
            if getattr(self, name) < low:
                return f"--{name.replace('_', '-')} must be >= {low}, got {getattr(self, name)}"
        if not 0 <= self.seed < 2**32:
            return f"--seed must be in [0, 2**32), got {self.seed}"
        if self.trial_chunk < -1:
            return (
                "--trial-chunk must be -1 (automatic), 0 (all at once) or > 0, got "
                f"{self.trial_chunk}"
            )
        if self.pairs and len(self.pairs) != len(self.map):
            return (
                f"--pairs given {len(self.pairs)} times for {len(self.map)} --map flags; give "
                "one pairs file per --map, in the same order"
            )
        if self.fidelity not in FIDELITIES:
            return f"--fidelity {self.fidelity!r}: expected one of {tuple(FIDELITIES)}"
        if not (math.isfinite(self.guide_lookahead) and self.guide_lookahead >= 0):
            return f"--guide-lookahead must be >= 0 metres (0 = off), got {self.guide_lookahead}"
        return None

    def replace(self, **changes: Any) -> EvalConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)
