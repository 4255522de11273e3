"""Gymnasium (and Stable-Baselines3) environments over the JAX NavEnv, for RL libraries outside JAX.

    import gymnasium
    import jaxnav.gym  # registers "jaxnav/Nav-v0"
    env = gymnasium.make("jaxnav/Nav-v0", map="maps/train_small.yaml", render_mode="rgb_array")
    envs = jaxnav.gym.NavVectorEnv("maps/train_small.yaml", num_envs=16, seed=0)

- `NavGymEnv`: one robot as a `gymnasium.Env`, registered as `jaxnav/Nav-v0` (also reachable as
  `gymnasium.make("jaxnav.gym:jaxnav/Nav-v0")`, which imports this module first);
- `NavVectorEnv`: `num_envs` robots as one Gymnasium `VectorEnv` (next-step autoreset by
  default, same-step as an option); `gymnasium.make_vec("jaxnav/Nav-v0", num_envs=N)` builds it;
- `NavSB3VecEnv`: `num_envs` robots as one Stable-Baselines3 `VecEnv` (needs the `sb3` extra;
  built on first use, so importing this module never imports torch).

All three run their robots in one jitted call per step (compiled once; the compiled program is
shared by every env built with the same maps, config and robot count in a process) and move
arrays to NumPy once per step. Observations are float32 [obs_dim] (61 by default) in the JAX
env's normalised layout: (distance to goal / max_range, bearing / pi, v / v_max, omega / w_max,
57 LiDAR group minima / max_range). Actions are physical: (v m/s in [0, v_max], omega rad/s in
[-w_max, w_max]); the simulator clips anything outside. Maps are ROS map YAML paths or
`procedural:KIND[:KEY=VALUE]...` specs (or `Map` objects), one or a list.

The simulator ends an episode itself after `EnvConfig.max_steps` steps: a termination for
rewards whose timeout is terminal (`RewardStrategy.timeout_is_terminal`, e.g. `ours`), a
truncation for the others. `gymnasium.make(..., max_episode_steps=N)` adds Gymnasium's usual
`TimeLimit` on top (a truncation after N steps). Needs the optional `gymnasium` package
(`pip install jaxnav[gym]`).
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

try:
    import gymnasium
    from gymnasium.spaces import Box
    from gymnasium.vector import AutoresetMode
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "jaxnav.gym needs the gymnasium package: pip install 'jaxnav[gym]' (or gymnasium>=1.1)"
    ) from exc

import jax
import jax.numpy as jnp

from jaxnav.config import EnvConfig
from jaxnav.env import make_env
from jaxnav.mapgen import load_maps
from jaxnav.maps import Map

ENV_ID = "jaxnav/Nav-v0"
"""Gymnasium id of `NavGymEnv` (and, through `make_vec`, of `NavVectorEnv`)."""
DEFAULT_MAP = "maps/train_small.yaml"
"""The map every env uses unless given one (the bundled 12 m training map)."""
INFO_KEYS = ("success", "collision", "timeout", "gain", "distance")
"""Per-robot step outcomes copied into the info: how the step ended the episode (bool each),
the cells newly known G (float) and the distance to the goal after the move (metres)."""
RENDER_SIZE = (6.0, 6.0, 100)
"""Rendered frame as (width inches, height inches, dots per inch): 600 x 600 pixels."""
RENDER_BEAMS = 72
"""About this many LiDAR beams are drawn in a rendered frame (evenly spaced over the scan)."""
_CACHE_SIZE = 8
"""Compiled robot batches kept per process (by maps, config and robot count)."""


def make_config(reward: str | None = None, config: EnvConfig | None = None) -> EnvConfig:
    """`config` (default `EnvConfig()`) with its reward replaced by `reward` when given."""
    config = config or EnvConfig()
    return config if reward is None else dataclasses.replace(config, reward=reward)


def spaces(cfg: EnvConfig) -> tuple[Box, Box]:
    """New (observation, action) spaces for one robot: obs [obs_dim] float32 in [0, 1] (bearing
    and omega of every stacked observation in [-1, 1]); action (v m/s, omega rad/s) within the
    config's bounds."""
    frame = np.zeros(cfg.frame_dim, np.float32)
    frame[[1, 3]] = -1.0  # bearing / pi and omega / w_max are signed
    low = np.tile(frame, cfg.obs_history)
    obs = Box(low, np.ones(cfg.obs_dim, np.float32), dtype=np.float32)
    act = Box(
        np.array([0.0, -cfg.w_max], np.float32),
        np.array([cfg.v_max, cfg.w_max], np.float32),
        dtype=np.float32,
    )
    return obs, act


class Robots:
    """`num_envs` robots of one JAX NavEnv on `maps`, behind two jitted calls.

    Holds no episode state (the front ends keep the key and the `EnvState`), so one instance
    serves every env built with the same maps, config and count (`robots()` caches them).
    """

    def __init__(self, maps: Sequence[Map], cfg: EnvConfig, num_envs: int):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        self.maps = list(maps)
        self.env, self.params = make_env(self.maps, cfg)
        self.cfg = self.env.cfg
        self.num_envs = num_envs
        self.no_hold = np.zeros(num_envs, bool)
        self._reset = jax.jit(self._reset_fn)
        self._step = jax.jit(self._step_fn)
        self._scan = jax.jit(self._scan_fn)

    def _reset_fn(self, key):
        key, k = jax.random.split(key)
        obs, state = self.env.batch_reset(k, self.params, self.num_envs)
        return key, obs, state

    def _step_fn(self, key, state, actions, hold):
        """One batched step; robots where `hold` [N] is set stand still and report their
        current (fresh) episode start instead: obs, no reward, no episode end."""
        env, params = self.env, self.params
        key, k = jax.random.split(key)
        actions = jnp.where(hold[:, None], 0.0, actions)
        # A held robot, standing still at its spawn, cannot collide or arrive, so it never adds
        # to the episode count of the `global` map schedule (unless max_steps == 1).
        obs, nxt, reward, terminated, truncated, info = env.batch_step(k, state, actions, params)
        moved = {
            "obs": obs,
            "final_obs": info["final_obs"],
            "reward": reward,
            "terminated": terminated,
            "truncated": truncated,
            **{name: info[name] for name in INFO_KEYS},
            "episode_length": info["episode_length"],
            "map_id": info["map_id"],
            "pose": info["final_pose"],
            "goal": state.goal,
        }
        start_obs = jax.vmap(env.observe, in_axes=(0, None))(state, params)
        held = jax.tree_util.tree_map(jnp.zeros_like, moved)
        held.update(
            obs=start_obs,
            final_obs=start_obs,
            distance=jnp.linalg.norm(state.goal - state.pose[:, :2], axis=-1),
            episode_length=state.steps,
            map_id=state.map_id,
            pose=state.pose,
            goal=state.goal,
        )

        def pick(a, b):
            return jnp.where(hold.reshape(hold.shape + (1,) * (b.ndim - 1)), a, b)

        out = jax.tree_util.tree_map(pick, held, moved)
        kept = jax.tree_util.tree_map(pick, state, nxt)
        # The global schedule's shared counters come from the step for every robot.
        nxt = kept.replace(
            total_episodes=nxt.total_episodes,
            next_map_id=nxt.next_map_id,
            block_steps=nxt.block_steps,
        )
        return key, nxt, out

    def _scan_fn(self, map_id, pose):
        from jaxnav.sim.lidar import scan_bank

        return scan_bank(self.params.bank, map_id, pose, self.cfg)

    def reset(self, key: jax.Array) -> tuple[jax.Array, np.ndarray, Any]:
        """(next key, observations [N, obs_dim] float32 NumPy, EnvState) of fresh episodes."""
        key, obs, state = self._reset(key)
        return key, np.array(obs), state

    def step(
        self, key: jax.Array, state: Any, actions: Any, hold: np.ndarray | None = None
    ) -> tuple[jax.Array, Any, dict[str, np.ndarray]]:
        """(next key, next EnvState, outputs) for physical actions [N, 2] (v m/s, omega rad/s).

        The outputs, NumPy arrays with a leading robot axis N (read-only): `obs` [obs_dim] (the
        next episode's first one for robots that finished), `final_obs` [obs_dim] (the one the
        step ended on), `reward`, `terminated`, `truncated`, the `INFO_KEYS`, `episode_length`,
        `map_id`, `pose` [3] (x m, y m, theta rad) after the move and `goal` [2] (x, y) metres
        of the episode the step belonged to. `hold` [N] bool marks robots whose action is
        ignored (see `_step_fn`); default none.
        """
        actions = np.asarray(actions, np.float32)
        if actions.shape != (self.num_envs, 2):
            raise ValueError(
                f"actions must have shape ({self.num_envs}, 2) (v m/s, omega rad/s), "
                f"got {actions.shape}"
            )
        hold = self.no_hold if hold is None else np.asarray(hold, bool)
        key, state, out = self._step(key, state, actions, hold)
        return key, state, jax.device_get(out)

    def frame(self, map_id: int, pose: Any, goal: Any) -> np.ndarray:
        """RGB uint8 [H, W, 3] picture of map `map_id` with a robot at `pose` (x m, y m,
        theta rad): its disc at its true radius, heading, noise-free LiDAR beams from that pose
        (about `RENDER_BEAMS` of them) and the goal (x, y) with its success circle."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.patches import Circle

        from jaxnav.sim.lidar import beam_offsets
        from jaxnav.viz import draw_map, map_extent, plot_scan

        cfg = self.cfg
        pose = np.asarray(pose, np.float32)
        goal = np.asarray(goal, np.float32)
        ranges = np.asarray(self._scan(jnp.int32(map_id), jnp.asarray(pose)))
        every = max(1, cfg.num_beams // RENDER_BEAMS)
        width, height, dpi = RENDER_SIZE
        fig = Figure(figsize=(width, height), dpi=dpi)
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        draw_map(ax, self.maps[map_id])
        plot_scan(ax, pose, ranges[::every], beam_offsets(cfg)[::every], cfg.max_range)
        ax.add_patch(Circle(pose[:2], cfg.radius, fc="tab:blue", ec="black", lw=0.8, zorder=5))
        tip = pose[:2] + cfg.radius * np.array([np.cos(pose[2]), np.sin(pose[2])])
        ax.plot([pose[0], tip[0]], [pose[1], tip[1]], color="white", lw=1.2, zorder=6)
        ax.add_patch(Circle(goal, cfg.goal_radius, fill=False, ec="tab:green", ls="--", zorder=3))
        ax.plot(goal[0], goal[1], "*", ms=12, mfc="tab:green", mec="black", zorder=4)
        left, right, bottom, top = map_extent(self.maps[map_id])
        ax.set_xlim(left, right)
        ax.set_ylim(bottom, top)
        ax.set_title(self.maps[map_id].name)
        fig.tight_layout()
        canvas.draw()
        return np.array(canvas.buffer_rgba())[..., :3]


_ROBOTS: dict[tuple, Robots] = {}


def _as_maps(map_: Any) -> list[Map]:
    """Maps from a map YAML path, a procedural spec, a `Map`, or a sequence of them."""
    specs = [map_] if isinstance(map_, (str, Path, Map)) else list(map_)
    if not specs:
        raise ValueError("at least one map is needed")
    return [m for s in specs for m in ([s] if isinstance(s, Map) else load_maps([s]))]


def _fingerprint(m: Map) -> tuple:
    occupied = np.ascontiguousarray(np.asarray(m.occupied, bool))
    digest = hashlib.blake2b(np.packbits(occupied).tobytes(), digest_size=16).hexdigest()
    return (m.name, float(m.resolution), tuple(map(float, m.origin)), occupied.shape, digest)


def robots(map_: Any, cfg: EnvConfig, num_envs: int) -> Robots:
    """The `Robots` for these maps (paths, specs or Maps), config and count; built and compiled
    once per process for the same map contents (the last `_CACHE_SIZE` kept)."""
    maps = _as_maps(map_)
    key = (tuple(_fingerprint(m) for m in maps), cfg, num_envs)
    if key not in _ROBOTS:
        if len(_ROBOTS) >= _CACHE_SIZE:
            _ROBOTS.pop(next(iter(_ROBOTS)))
        _ROBOTS[key] = Robots(maps, cfg, num_envs)
    return _ROBOTS[key]


class NavGymEnv(gymnasium.Env):
    """One robot as a Gymnasium `Env` (`gymnasium.make("jaxnav/Nav-v0", ...)`).

    `map`: a map YAML path or procedural spec, or a list of them (each episode draws one, as
    `EnvConfig.map_schedule` says); `reward`: a registered reward name (default: the config's,
    `ours`); `env_config`: every other setting (`EnvConfig`); `render_mode`: None or
    "rgb_array". `reset(seed=s)` is deterministic per seed; `reset()` continues the seeded
    stream. A step returns the observation the robot ended on, a float reward, the two flags
    and `info` with the `INFO_KEYS` plus `episode_length` (steps, int) and `map_id` (int).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        map: Any = DEFAULT_MAP,
        reward: str | None = None,
        env_config: EnvConfig | None = None,
        render_mode: str | None = None,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.robots = robots(map, make_config(reward, env_config), 1)
        cfg = self.robots.cfg
        self.observation_space, self.action_space = spaces(cfg)
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / cfg.control_dt}
        self._key: jax.Array | None = None
        self._state = None
        self._shown: tuple[Any, Any, Any] | None = None  # (map_id, pose, goal) to render

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: observation [obs_dim] float32 and an empty info (options unused)."""
        super().reset(seed=seed)
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        elif self._key is None:
            self._key = jax.random.PRNGKey(int(self.np_random.integers(2**31)))
        self._key, obs, self._state = self.robots.reset(self._key)
        self._shown = (self._state.map_id[0], self._state.pose[0], self._state.goal[0])
        return obs[0], {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move the robot one control step under `action` (v m/s, omega rad/s)."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, np.float32)
        if action.shape != (2,):
            raise ValueError(
                f"action must have shape (2,) (v m/s, omega rad/s), got {action.shape}"
            )
        self._key, self._state, out = self.robots.step(self._key, self._state, action[None])
        self._shown = (out["map_id"][0], out["pose"][0], out["goal"][0])
        info = {name: out[name][0].item() for name in (*INFO_KEYS, "episode_length", "map_id")}
        # The simulator has already started the next episode; reset() starts a fresh one.
        return (
            np.array(out["final_obs"][0]),
            float(out["reward"][0]),
            bool(out["terminated"][0]),
            bool(out["truncated"][0]),
            info,
        )

    def render(self) -> np.ndarray | None:
        """RGB uint8 [600, 600, 3] frame of the last observation (see `Robots.frame`), or
        None without `render_mode="rgb_array"`."""
        if self.render_mode is None:
            return None
        if self._shown is None:
            raise RuntimeError("call reset() before render()")
        map_id, pose, goal = self._shown
        return self.robots.frame(int(map_id), pose, goal)


class NavVectorEnv(gymnasium.vector.VectorEnv):
    """`num_envs` robots on `map` as one Gymnasium `VectorEnv`; all step in one jitted call.

    `map`, `reward` and `env_config` as for `NavGymEnv`; `seed` starts the key stream (a later
    `reset(seed=...)` restarts it). `info` carries the per-robot `INFO_KEYS` arrays.

    `autoreset_mode` is `AutoresetMode.NEXT_STEP` by default, Gymnasium's default and what its
    vector wrappers (`NormalizeObservation`, `TransformObservation`, `FlattenObservation`,
    `RecordVideo`, ...) and most Gymnasium-based learners expect: a step that ends a robot's
    episode returns the observation it ended on, and the next step ignores that robot's action
    and returns its new episode's first observation with reward 0 and neither flag set (that
    pair is not a transition). In the jitted call such a robot stands still and its results are
    replaced, so it costs one robot-step per episode. `AutoresetMode.SAME_STEP` (the JAX env's
    own behaviour, no idle step) returns the new episode's first observation at once and the
    one it ended on in `info["final_obs"]` (mask `info["_final_obs"]`).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        map: Any = DEFAULT_MAP,
        num_envs: int = 16,
        reward: str | None = None,
        env_config: EnvConfig | None = None,
        seed: int = 0,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    ):
        mode = AutoresetMode(autoreset_mode)
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(
                f"autoreset_mode must be NEXT_STEP or SAME_STEP (the simulator always resets "
                f"finished robots), got {mode}"
            )
        self.robots = robots(map, make_config(reward, env_config), num_envs)
        self.env, self.params = self.robots.env, self.robots.params
        self.num_envs = num_envs
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.single_observation_space, self.single_action_space = spaces(self.robots.cfg)
        batch = gymnasium.vector.utils.batch_space
        self.observation_space = batch(self.single_observation_space, num_envs)
        self.action_space = batch(self.single_action_space, num_envs)
        self._key = jax.random.PRNGKey(seed)
        self._state = None
        self._autoreset = np.zeros(num_envs, bool)  # robots to restart at the next step

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a fresh episode for every robot; `seed` restarts the key stream."""
        super().reset(seed=seed)
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        self._key, obs, self._state = self.robots.reset(self._key)
        self._autoreset = np.zeros(self.num_envs, bool)
        return obs, {}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every robot with physical actions [num_envs, 2] (v m/s, omega rad/s)."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        next_step = self.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        hold = self._autoreset if next_step else None
        self._key, self._state, out = self.robots.step(self._key, self._state, actions, hold)
        terminated, truncated = np.array(out["terminated"]), np.array(out["truncated"])
        done = terminated | truncated
        infos = {name: np.array(out[name]) for name in INFO_KEYS}
        if next_step:
            obs = np.where(done[:, None], out["final_obs"], out["obs"])
            self._autoreset = done
        else:
            obs = np.array(out["obs"])
            infos["final_obs"] = np.array(out["final_obs"])
            infos["_final_obs"] = done
        return obs, np.array(out["reward"]), terminated, truncated, infos


def register_envs() -> None:
    """Register `jaxnav/Nav-v0` with Gymnasium (idempotent). Runs on import of this module;
    it is also this package's `gymnasium.envs` entry point (which Gymnasium < 1.0 loaded by
    itself; Gymnasium 1.x loads no plugins, so import `jaxnav.gym` or use the id
    `"jaxnav.gym:jaxnav/Nav-v0"`)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point="jaxnav.gym:NavGymEnv",
            vector_entry_point="jaxnav.gym:NavVectorEnv",
        )


register_envs()


def _make_sb3_vec_env() -> type:
    """Build `NavSB3VecEnv` (imports stable-baselines3, hence torch)."""
    try:
        from stable_baselines3.common.vec_env import VecEnv
    except ImportError as exc:
        raise ImportError(
            "NavSB3VecEnv needs stable-baselines3: pip install 'jaxnav[sb3]'"
        ) from exc

    class NavSB3VecEnv(VecEnv):
        """`num_envs` robots on `map` as one Stable-Baselines3 `VecEnv` (one jitted call).

        `map`, `reward`, `env_config` and `seed` as for `NavVectorEnv`. SB3's conventions:
        finished robots restart in the same step, `infos[i]["terminal_observation"]` holds the
        observation robot i ended on and `infos[i]["TimeLimit.truncated"]` says whether that
        end was a truncation (a timeout of a reward whose timeout is not terminal). Each info
        also has the `INFO_KEYS` of the step. `seed(s)` takes effect at the next `reset()`.
        """

        def __init__(
            self,
            map: Any = DEFAULT_MAP,
            num_envs: int = 16,
            reward: str | None = None,
            env_config: EnvConfig | None = None,
            seed: int = 0,
        ):
            self.robots = robots(map, make_config(reward, env_config), num_envs)
            self.render_mode = None
            super().__init__(num_envs, *spaces(self.robots.cfg))
            self._key = jax.random.PRNGKey(seed)
            self._state = None
            self._actions: np.ndarray | None = None

        def reset(self) -> np.ndarray:
            """Fresh episodes for every robot: observations [num_envs, obs_dim] float32."""
            if self._seeds[0] is not None:
                self._key = jax.random.PRNGKey(self._seeds[0])
            self._reset_seeds()
            self._reset_options()
            self._key, obs, self._state = self.robots.reset(self._key)
            return obs

        def step_async(self, actions: np.ndarray) -> None:
            """Keep physical actions [num_envs, 2] (v m/s, omega rad/s) for `step_wait`."""
            self._actions = np.asarray(actions, np.float32)

        def step_wait(self):
            """(observations [N, obs_dim], rewards [N], dones [N], infos: N dicts)."""
            if self._state is None:
                raise RuntimeError("call reset() before step()")
            self._key, self._state, out = self.robots.step(self._key, self._state, self._actions)
            terminated, truncated = out["terminated"], out["truncated"]
            dones = terminated | truncated
            infos = [{k: out[k][i].item() for k in INFO_KEYS} for i in range(self.num_envs)]
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = np.array(out["final_obs"][i])
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            return np.array(out["obs"]), np.array(out["reward"]), dones, infos

        def close(self) -> None:
            """Nothing to release."""

        def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
            """This env's attribute, once per selected robot."""
            return [getattr(self, attr_name) for _ in self._get_indices(indices)]

        def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
            """Set an attribute of this env (shared by all robots)."""
            setattr(self, attr_name, value)

        def env_method(self, method_name: str, *args, indices: Any = None, **kwargs) -> list:
            """This env's method called once, its result repeated per selected robot."""
            result = getattr(self, method_name)(*args, **kwargs)
            return [result for _ in self._get_indices(indices)]

        def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
            """False for every robot: no Gymnasium wrapper sits inside."""
            return [False for _ in self._get_indices(indices)]

    NavSB3VecEnv.__module__ = __name__
    NavSB3VecEnv.__qualname__ = "NavSB3VecEnv"
    return NavSB3VecEnv


def __getattr__(name: str) -> Any:
    """`NavSB3VecEnv` is built on first access, so this module imports torch only then."""
    if name == "NavSB3VecEnv":
        cls = _make_sb3_vec_env()
        globals()[name] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
