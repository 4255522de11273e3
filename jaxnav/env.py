"""NavEnv: the functional navigation environment (gymnax style: state and params passed in).

One robot per call; `jax.vmap` (or `batch_reset` / `batch_step`) runs many in lockstep. A step
moves the robot, decides the outcome, auto-resets finished robots by a leaf-wise select, and
then takes ONE LiDAR scan and one knowledge update at the resulting pose (so a reset robot's
scan seeds its fresh grid).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav.config import EnvConfig
from jaxnav.mapbank import MapBank, as_bank, collision_window
from jaxnav.rewards import RewardInputs, get_reward
from jaxnav.sim.kinematics import actuate, move, move_profile, wrap_angle
from jaxnav.sim.knowledge import make_knowledge_grid, update_knowledge
from jaxnav.sim.lidar import decimate, scan_bank, scan_bank_with_returns
from jaxnav.sim.spawn import sample_start_goal


@struct.dataclass
class EnvParams:
    """Traced environment parameters (vmappable); the maps live here too."""

    bank: MapBank  # the maps robots are drawn onto
    v_max: jax.Array  # [] m/s, largest linear velocity command
    w_max: jax.Array  # [] rad/s, largest angular velocity magnitude
    goal_radius: jax.Array  # [] metres, success distance d_min
    range_noise: jax.Array  # [] metres, half-width of uniform range noise
    max_steps: jax.Array  # [] int32 steps before timeout


@struct.dataclass
class EnvState:
    """One robot's episode state."""

    pose: jax.Array  # [3] (x m, y m, theta rad) world frame
    goal: jax.Array  # [2] (x, y) metres
    velocity: jax.Array  # [2] (v m/s, omega rad/s) measured (= last command, ideal actuator)
    map_id: jax.Array  # [] int32 index into params.bank
    steps: jax.Array  # [] int32 steps taken in this episode
    known: jax.Array  # [rows, cols] bool known-cell grid (KnowledgeGrid.shape)
    lidar_min: jax.Array  # [57] normalised group minima of the last scan
    episodes_on_map: jax.Array  # [] int32 episodes this robot finished on its current map
    next_map_id: jax.Array  # [] int32 map for the next reset under the `global` schedule
    total_episodes: jax.Array  # [] int32 episodes finished by all robots (global schedule)
    # [2] (v m/s, omega rad/s) last clipped command, still acting during the latency; None
    # without actuation latency (so default-fidelity states keep their leaves and checkpoints).
    command: jax.Array | None = None
    # [] metres, this episode's robot radius; None without `EnvConfig.radius_range` (every
    # robot then has `EnvConfig.radius`, and states keep their leaves and checkpoints).
    radius: jax.Array | None = None
    # [history_steps, frame_dim] float32, the episode's past observations, newest first (the
    # first one repeated before its start); None with `EnvConfig.obs_history` = 1.
    history: jax.Array | None = None
    # [] int32 transitions of the whole batch since its current map block began (from 0 up to
    # `EnvConfig.map_switch_steps`); None when the blocks are counted in episodes.
    block_steps: jax.Array | None = None


class NavEnv:
    """Differential-drive LiDAR navigation on a bank of occupancy maps."""

    def __init__(self, cfg: EnvConfig, bank: MapBank):
        self.cfg = cfg
        self.bank = bank
        min_res = float(jnp.min(bank.resolution))
        largest = cfg.largest_radius
        self.window = collision_window(largest, min_res)
        if bank.pad < math.ceil(largest / min_res) + 1:
            raise ValueError(
                f"map bank border ({bank.pad} cells) is too thin for radius {largest} m; "
                "build the bank with the EnvConfig's largest radius (`make_env` does)"
            )
        self.knowledge = make_knowledge_grid(bank, cfg)
        self.reward_fn = get_reward(cfg.reward, env=cfg, **cfg.reward_constants.overrides())

    @property
    def obs_dim(self) -> int:
        """Observation length (61 by default)."""
        return self.cfg.obs_dim

    def default_params(self) -> EnvParams:
        """Parameters from the config."""
        c = self.cfg
        f = lambda v: jnp.asarray(v, jnp.float32)
        return EnvParams(
            bank=self.bank,
            v_max=f(c.v_max),
            w_max=f(c.w_max),
            goal_radius=f(c.goal_radius),
            range_noise=f(c.range_noise),
            max_steps=jnp.asarray(c.max_steps, jnp.int32),
        )

    # ------------------------------------------------------------------ observation
    def observe(self, state: EnvState, params: EnvParams) -> jax.Array:
        """What the policy sees in a state [obs_dim]: the 61-value observation of §4 of
        docs/paper.md (from its stored scan), then the stacked past ones (`obs_history`)."""
        return self.stack(self._frame(state, params), state.history)

    def _frame(self, state: EnvState, params: EnvParams) -> jax.Array:
        """The state's own observation [frame_dim] (no history)."""
        return self.frame_toward(state, params, state.goal)

    def frame_toward(self, state: EnvState, params: EnvParams, goal: jax.Array) -> jax.Array:
        """The state's own observation [frame_dim] with `goal` (x, y) metres in place of the
        episode's goal: a global planner's waypoint given to the policy (`jaxnav.planning`)."""
        return self._observe(
            state.pose, goal, state.velocity, state.lidar_min, params, state.radius
        )

    def stack(self, frame: jax.Array, history: jax.Array | None) -> jax.Array:
        """`frame` [frame_dim] then every `history_stride`-th past observation [obs_dim]."""
        if history is None:
            return frame
        stride = self.cfg.history_stride
        return jnp.concatenate([frame, history[stride - 1 :: stride].reshape(-1)])

    def first_history(self, frame: jax.Array) -> jax.Array | None:
        """A fresh episode's history [history_steps, frame_dim]: its first observation `frame`
        in every place; None without `obs_history`."""
        if not self.cfg.history_steps:
            return None
        return jnp.broadcast_to(frame, (self.cfg.history_steps, self.cfg.frame_dim))

    def push(self, frame: jax.Array, history: jax.Array | None) -> jax.Array | None:
        """The history after a step: the observation `frame` of the state stepped from joins at
        the front, the oldest leaves; None stays None."""
        if history is None:
            return None
        return jnp.concatenate([frame[None], history[:-1]])

    def _first_history(self, state: EnvState, params: EnvParams) -> jax.Array | None:
        """A fresh episode's history: its first observation in every place, or None."""
        if not self.cfg.history_steps:
            return None
        return self.first_history(self._frame(state, params))

    def _pushed_history(self, state: EnvState, params: EnvParams) -> jax.Array | None:
        """The history after a step from `state`: its own observation joins at the front."""
        if state.history is None:
            return None
        return self.push(self._frame(state, params), state.history)

    def _observe(self, pose, goal, velocity, lidar_min, params, radius=None) -> jax.Array:
        """One observation [frame_dim]: the head, then the LiDAR's group minima over R, or
        their clearance (less the robot's `radius`, default `cfg.radius`) with
        `cfg.obs_clearance`."""
        rng = self.cfg.max_range
        delta = goal - pose[:2]
        dist = jnp.linalg.norm(delta)
        bearing = wrap_angle(jnp.arctan2(delta[1], delta[0]) - pose[2])
        head = jnp.stack(
            [
                jnp.minimum(dist, rng) / rng,
                bearing / jnp.pi,
                velocity[0] / params.v_max,
                velocity[1] / params.w_max,
            ]
        )
        if self.cfg.obs_clearance:
            r = self.cfg.radius if radius is None else radius
            lidar_min = jnp.maximum(lidar_min - r / rng, 0.0)
        return jnp.concatenate([head, lidar_min]).astype(jnp.float32)

    def _scan(self, key, params, map_id, pose) -> jax.Array:
        return scan_bank(params.bank, map_id, pose, self.cfg, key, noise=params.range_noise)

    # ------------------------------------------------------------------ reset
    def reset(
        self, key: jax.Array, params: EnvParams, map_id: jax.Array | None = None
    ) -> tuple[jax.Array, EnvState]:
        """Start an episode on `map_id` (drawn uniformly if None) at a sampled start/goal."""
        k_map, k_spawn, k_scan = jax.random.split(key, 3)
        if map_id is None:
            map_id = jax.random.randint(k_map, (), 0, params.bank.num_maps)
        map_id = jnp.asarray(map_id, jnp.int32)
        pose, goal = sample_start_goal(k_spawn, params.bank, map_id, self.cfg.min_goal_distance)
        obs, state = self.reset_to(k_scan, params, map_id, pose, goal)
        return obs, state.replace(radius=self._draw_radius(k_spawn))

    def reset_to(
        self, key: jax.Array, params: EnvParams, map_id, pose, goal
    ) -> tuple[jax.Array, EnvState]:
        """Start an episode at a given pose (x, y, theta) and goal (x, y) on `map_id`."""
        map_id = jnp.asarray(map_id, jnp.int32)
        zero_i = jnp.zeros((), jnp.int32)
        state = EnvState(
            pose=jnp.asarray(pose, jnp.float32),
            goal=jnp.asarray(goal, jnp.float32),
            velocity=jnp.zeros(2, jnp.float32),
            map_id=map_id,
            steps=zero_i,
            known=self.knowledge.empty(),
            lidar_min=jnp.zeros(self.cfg.num_groups, jnp.float32),
            episodes_on_map=zero_i,
            next_map_id=map_id,
            total_episodes=zero_i,
            command=self._zero_command(),
            radius=None if self.cfg.radius_range is None else jnp.float32(self.cfg.radius),
            block_steps=zero_i if self.cfg.map_switch_steps else None,
        )
        state, _, _ = self._sense(key, state, params)
        state = state.replace(history=self._first_history(state, params))
        return self.observe(state, params), state

    def _draw_radius(self, key: jax.Array) -> jax.Array | None:
        """A training episode's robot radius [] in metres, uniform in `radius_range` (drawn from
        a key folded off the spawn key, so the spawn draws stay those of a fixed radius); None
        without a range."""
        if self.cfg.radius_range is None:
            return None
        lo, hi = self.cfg.radius_range
        return jax.random.uniform(jax.random.fold_in(key, 1), (), jnp.float32, lo, hi)

    def _zero_command(self) -> jax.Array | None:
        """The `command` of a fresh state: zeros with actuation latency, else None."""
        return jnp.zeros(2, jnp.float32) if self.cfg.latency_substeps else None

    def integrate(self, state: EnvState, action: jax.Array, params: EnvParams):
        """Move one control step from `state` under `action` (clipped to the bounds).

        Returns (pose [3], velocity [2] measured at the end, command [2] or None for the next
        state, collided [], reached [], clipped action [2]); the motion NavEnv.step applies.
        """
        cfg = self.cfg
        action = jnp.stack(
            [
                jnp.clip(action[0], 0.0, params.v_max),
                jnp.clip(action[1], -params.w_max, params.w_max),
            ]
        ).astype(jnp.float32)
        args = (params.bank, state.map_id, state.pose)
        tail = (state.goal, params.goal_radius, cfg, self.window, state.radius)
        if cfg.ideal_actuator:
            pose, collided, reached = move(*args, action, *tail)
            velocity = action
        else:
            profile = actuate(state.velocity, state.command, action, cfg)
            pose, velocity, collided, reached = move_profile(*args, profile, *tail)
        command = action if cfg.latency_substeps else None
        return pose, velocity, command, collided, reached, action

    def _sense(self, key, state: EnvState, params: EnvParams):
        """Scan at the state's pose and update its grid: (state, ranges [684], gain). A dropped
        beam (realistic fidelity) reads max range but marks no cell: it observed nothing."""
        ranges, returned = scan_bank_with_returns(
            params.bank, state.map_id, state.pose, self.cfg, key, noise=params.range_noise
        )
        seen_to = jnp.where(returned, ranges, 0.0)
        known, gain = update_knowledge(
            self.knowledge, state.known, params.bank, state.map_id, state.pose, seen_to, self.cfg
        )
        state = state.replace(known=known, lidar_min=decimate(ranges, self.cfg))
        return state, ranges, gain

    # ------------------------------------------------------------------ step
    def step(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
        """Advance one control step with auto-reset.

        Returns (obs, state, reward, terminated, truncated, info); for a robot that finished,
        obs and state are the next episode's first ones. `info` holds (shapes per robot):

        - `success`, `collision`, `timeout`: [] bool, how this step ended the episode (if it did);
        - `gain`: [] float32, cells newly known at this step, G (0 on a terminal step);
        - `distance`: [] float32 metres from the pose after the move to the goal;
        - `final_obs`: [obs_dim] float32, the observation after the move, before any reset
          (its LiDAR part: see `EnvConfig.exact_final_obs`);
        - `final_pose`: [3] float32 (x m, y m, theta rad) world pose after the move, before any
          reset (equal to `state.pose` where the episode goes on);
        - `episode_length`: [] int32 steps of the episode including this one;
        - `map_id`: [] int32 map the step was taken on.
        """
        cfg = self.cfg
        k_reset, k_scan, k_final = jax.random.split(key, 3)
        prev_dist = jnp.linalg.norm(state.goal - state.pose[:2])
        pose, velocity, command, collided, reached, action = self.integrate(state, action, params)
        dist = jnp.linalg.norm(state.goal - pose[:2])
        steps = state.steps + 1
        timed_out = (steps >= params.max_steps) & ~collided & ~reached
        done = collided | reached | timed_out

        history = self._pushed_history(state, params)
        moved = state.replace(
            pose=pose, velocity=velocity, command=command, steps=steps, history=history
        )
        fresh = self._reset_state(k_reset, state, params)
        nxt = jax.tree_util.tree_map(lambda r, m: jnp.where(done, r, m), fresh, moved)
        next_map, block_steps = self._next_global_map(
            jax.random.fold_in(k_reset, 1), state, done.astype(jnp.int32), 1, params
        )
        nxt = nxt.replace(
            total_episodes=state.total_episodes + done.astype(jnp.int32),
            next_map_id=next_map,
            block_steps=block_steps,
        )
        nxt, ranges, gain = self._sense(k_scan, nxt, params)
        if history is not None:
            nxt = nxt.replace(history=jnp.where(done, self._first_history(nxt, params), history))

        if cfg.exact_final_obs:
            final_ranges = self._scan(k_final, params, state.map_id, pose)
            final_min = decimate(final_ranges, cfg)
            final_ranges = jnp.where(done, final_ranges, ranges)
            final_min = jnp.where(done, final_min, nxt.lidar_min)
        else:
            # The terminal pose is not scanned: its LiDAR part is the scan before the move.
            final_min = jnp.where(done, state.lidar_min, nxt.lidar_min)
            final_ranges = jnp.where(
                done, jnp.repeat(state.lidar_min * cfg.max_range, cfg.beam_group), ranges
            )
        final_obs = self.stack(
            self._observe(pose, state.goal, velocity, final_min, params, state.radius), history
        )
        inputs = RewardInputs(
            distance=dist,
            prev_distance=prev_dist,
            gain=jnp.where(done, 0.0, gain),
            ranges_norm=final_ranges / cfg.max_range,
            lidar_min=final_min,
            v=action[0],
            omega=action[1],
            collided=collided,
            reached=reached,
            timed_out=timed_out,
        )
        reward = jnp.asarray(self.reward_fn(inputs), jnp.float32)
        if self.reward_fn.timeout_is_terminal:
            terminated, truncated = done, jnp.zeros((), bool)
        else:
            terminated, truncated = collided | reached, timed_out
        info = {
            "success": reached,
            "collision": collided,
            "timeout": timed_out,
            "gain": inputs.gain,
            "distance": dist,
            "final_obs": final_obs,
            "final_pose": pose,
            "episode_length": steps,
            "map_id": state.map_id,
        }
        return self.observe(nxt, params), nxt, reward, terminated, truncated, info

    def _reset_state(self, key, state: EnvState, params: EnvParams) -> EnvState:
        """The state a finished robot restarts from (its grid cleared, not yet scanned)."""
        k_map, k_spawn = jax.random.split(key)
        cfg = self.cfg
        if cfg.batch_schedule:
            map_id = state.next_map_id
            on_map = jnp.where(map_id == state.map_id, state.episodes_on_map + 1, 0)
        else:
            switch = state.episodes_on_map + 1 >= cfg.map_switch_episodes
            drawn = jax.random.randint(k_map, (), 0, params.bank.num_maps)
            map_id = jnp.where(switch, drawn, state.map_id)
            on_map = jnp.where(switch, 0, state.episodes_on_map + 1)
        pose, goal = sample_start_goal(k_spawn, params.bank, map_id, cfg.min_goal_distance)
        return state.replace(
            pose=pose,
            goal=goal,
            velocity=jnp.zeros(2, jnp.float32),
            map_id=map_id.astype(jnp.int32),
            steps=jnp.zeros((), jnp.int32),
            known=self.knowledge.empty(),
            episodes_on_map=on_map.astype(jnp.int32),
            command=self._zero_command(),
            radius=self._draw_radius(k_spawn),
        )

    def _next_global_map(self, key, state: EnvState, finished, stepped, params: EnvParams):
        """(map for later resets, block_steps after) once `finished` more episodes and
        `stepped` more transitions are done under a batch schedule: the next block's map when
        the block ends (counted in episodes, or in transitions with `map_switch_steps`)."""
        cfg = self.cfg
        if not cfg.batch_schedule:
            return state.next_map_id, state.block_steps
        block_steps = state.block_steps
        if cfg.map_switch_steps:
            total = block_steps + stepped
            crossed = total >= cfg.map_switch_steps
            block_steps = (total % cfg.map_switch_steps).astype(jnp.int32)
        else:
            k = cfg.map_switch_episodes
            crossed = (state.total_episodes + finished) // k > state.total_episodes // k
        drawn = self._block_map(key, state.next_map_id, params)
        return jnp.where(crossed, drawn, state.next_map_id).astype(jnp.int32), block_steps

    def _block_map(self, key: jax.Array, current: jax.Array, params: EnvParams) -> jax.Array:
        """The map of the block after one on `current`: drawn uniformly (`global`) or the next
        in the bank's order (`cycle`)."""
        if self.cfg.map_schedule == "cycle":
            return (current + 1) % params.bank.num_maps
        return jax.random.randint(key, (), 0, params.bank.num_maps)

    # ------------------------------------------------------------------ batches
    def step_chunk(self, num_envs: int) -> int:
        """Robots per chunk in `batch_step` for `num_envs` robots (0 = one vmap over all)."""
        chunk = self.cfg.step_chunk
        if chunk < 0:
            chunk = 256 if jax.default_backend() == "cpu" else 0
        return chunk if 0 < chunk < num_envs else 0

    def batch_reset(
        self, key: jax.Array, params: EnvParams, num_envs: int
    ) -> tuple[jax.Array, EnvState]:
        """Reset `num_envs` robots (all on one drawn map under the global schedule)."""
        k_map, k_envs = jax.random.split(key)
        keys = jax.random.split(k_envs, num_envs)
        if self.cfg.batch_schedule:
            m = jax.random.randint(k_map, (), 0, params.bank.num_maps)
            ids = jnp.full((num_envs,), m, jnp.int32)
        else:
            ids = jax.random.randint(k_map, (num_envs,), 0, params.bank.num_maps)
        return jax.vmap(self.reset, in_axes=(0, None, 0))(keys, params, ids)

    def batch_step(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
        """`step` for a batch of robots; keeps the global schedule's shared episode count."""
        k_map, k_envs = jax.random.split(key)
        num = action.shape[0]
        keys = jax.random.split(k_envs, num)
        chunk = self.step_chunk(num)
        if chunk:
            out = jax.lax.map(
                lambda x: self.step(x[0], x[1], x[2], params),
                (keys, state, action),
                batch_size=chunk,
            )
        else:
            out = jax.vmap(self.step, in_axes=(0, 0, 0, None))(keys, state, action, params)
        obs, nxt, reward, terminated, truncated, info = out
        if self.cfg.batch_schedule:
            done = info["success"] | info["collision"] | info["timeout"]
            finished = jnp.sum(done, dtype=jnp.int32)
            shared = jax.tree_util.tree_map(lambda x: x[0], state)
            nxt_map, block_steps = self._next_global_map(k_map, shared, finished, num, params)
            nxt = nxt.replace(
                total_episodes=jnp.full_like(nxt.total_episodes, shared.total_episodes + finished),
                next_map_id=jnp.full_like(nxt.next_map_id, nxt_map),
                block_steps=None
                if block_steps is None
                else jnp.full_like(nxt.block_steps, block_steps),
            )
        return obs, nxt, reward, terminated, truncated, info


def make_env(
    maps: MapBank | Sequence | str, cfg: EnvConfig | None = None, **bank_kwargs
) -> tuple[NavEnv, EnvParams]:
    """`env, params = make_env(maps, cfg)` for Maps, YAML paths or a ready MapBank."""
    cfg = cfg or EnvConfig()
    bank = as_bank(
        maps,
        radius=cfg.largest_radius,
        spawn_margin=cfg.spawn_margin,
        min_goal_distance=cfg.min_goal_distance,
        **bank_kwargs,
    )
    env = NavEnv(cfg, bank)
    return env, env.default_params()
