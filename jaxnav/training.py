"""The fused training loop: robots act, the simulator steps, transitions enter the device replay
buffer and gradient updates run, all inside one jitted `lax.scan` per chunk of iterations.

`make_train(cfg)` returns a `Trainer` with `init(key) -> Runner` and a jitted
`run(runner, n_iters) -> (runner, metrics)`; Python only drives chunks of `run` (logging,
progress, checkpoints). Metrics are per-iteration arrays [n_iters].

Data parallelism (`jaxnav.distributed`): the program is written for the global batch of robots;
on a mesh of D devices (default: all of them, across processes too) the robot axis of the env
state, observations, episode counters and replay buffer is split over the devices, the sampled
learner batch along its batch axis, and agent, optimiser state and counters are replicated.
XLA inserts the collectives, so the global config fixes the result for any D up to float
reduction order; on one device the program is the single-device one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav import distributed
from jaxnav.agents import make_agent
from jaxnav.agents.base import Agent, random_actions
from jaxnav.config import TrainConfig
from jaxnav.env import EnvParams, EnvState, NavEnv, make_env
from jaxnav.replay import (
    ReplayState,
    replay_add,
    replay_add_delayed_reward,
    replay_init,
    replay_sample,
)


@struct.dataclass
class Runner:
    """The whole carried state of a run (everything `run` needs to continue exactly)."""

    agent: Any  # SACState or TD3State
    env_state: EnvState  # batched over robots [N, ...]
    obs: jax.Array  # [N, obs_dim] current observations
    replay: ReplayState
    key: jax.Array  # PRNG key carried through the loop
    iteration: jax.Array  # [] int32 iterations done
    env_steps: jax.Array  # [] int32 transitions collected
    episodes: jax.Array  # [] int32 episodes finished
    episode_return: jax.Array  # [N] float32 return so far of each robot's current episode
    episode_length: jax.Array  # [N] int32 steps so far of each robot's current episode


ROBOT_FIELDS = ("env_state", "obs", "replay", "episode_return", "episode_length")
"""Runner fields whose arrays have a leading robot axis (split over the devices); the replay
buffer's scalar write pointer and fill count, and every other field, are replicated."""


def runner_shardings(runner: Runner, mesh: jax.sharding.Mesh) -> Runner:
    """A Runner-shaped tree of shardings: ROBOT_FIELDS split along robots, the rest replicated."""
    whole, split = distributed.replicated(mesh), distributed.split_leading(mesh)
    by_rank = lambda x: split if len(x.shape) else whole  # noqa: E731
    spec = jax.tree_util.tree_map(lambda _: whole, runner)
    return spec.replace(
        **{f: jax.tree_util.tree_map(by_rank, getattr(runner, f)) for f in ROBOT_FIELDS}
    )


METRIC_NAMES = (
    "episodes",
    "successes",
    "collisions",
    "timeouts",
    "return_sum",
    "length_sum",
    "updated",
    "map_episodes",
    "next_map",
)
"""Per-iteration counters `run` returns besides the learner's losses (`map_episodes`: [M]
episodes finished on each map of the bank; `next_map`: the map the `global` or `cycle`
schedule starts new episodes on after the iteration)."""


@dataclass(frozen=True)
class Trainer:
    """A compiled-once training program for one config."""

    cfg: TrainConfig
    env: NavEnv
    params: EnvParams
    agent: Agent
    init: Callable[[jax.Array], Runner]
    run: Callable[[Runner, int], tuple[Runner, dict[str, jax.Array]]]
    loss_names: tuple[str, ...]
    mesh: jax.sharding.Mesh | None = None
    """Devices the run is split over (axis `distributed.DATA_AXIS`)."""
    shardings: Any = None
    """Runner-shaped tree of the runner's shardings (`runner_shardings`; None for seeds)."""
    num_seeds: int = 1
    """Seeds trained side by side (a leading axis on every Runner leaf when > 1)."""


def make_train(
    cfg: TrainConfig, maps=None, mesh: jax.sharding.Mesh | None = None, num_seeds: int = 1
) -> Trainer:
    """Build `init` and the jitted `run` for `cfg` (maps: Maps/paths, default `cfg.maps`).

    `mesh`: the 1-D device mesh robots are split over (default `distributed.data_mesh()`, every
    device); ValueError before compiling unless num_envs and batch_size divide by its size.
    `num_seeds` > 1: `init` takes keys [num_seeds, 2] and every Runner leaf and metric has a
    leading seed axis; seed k of the batch follows the run `init(keys[k])` alone would (to
    float rounding: XLA may order a batched reduction differently). One device only.
    """
    mesh = distributed.data_mesh() if mesh is None else mesh
    shards = mesh.devices.size
    if num_seeds < 1 or (num_seeds > 1 and shards > 1):
        raise ValueError(
            f"num_seeds must be >= 1, and 1 on a mesh of several devices; got {num_seeds} "
            f"on {shards} device(s)"
        )
    distributed.check_divisible(cfg.num_envs, cfg.agent.batch_size, shards)
    env_cfg = cfg.env
    if shards > 1:
        # `batch_step`'s CPU chunking (`lax.map` over the robot axis) would run the chunks one
        # after the other across devices; split over devices, every device vmaps its robots.
        env_cfg = env_cfg.replace(step_chunk=0)
    env, params = make_env(list(maps if maps is not None else cfg.maps), env_cfg)
    agent = make_agent(cfg.agent, cfg.env)
    n = cfg.num_envs
    a_cfg = cfg.agent
    batch_sharding = distributed.split_leading(mesh)

    def init(key: jax.Array) -> Runner:
        k_agent, k_env, k_run = jax.random.split(key, 3)
        obs, env_state = env.batch_reset(k_env, params, n)
        runner = Runner(
            agent=agent.init(k_agent, env.obs_dim),
            env_state=env_state,
            obs=obs,
            replay=replay_init(n, cfg.capacity_per_env, env.obs_dim),
            key=k_run,
            iteration=jnp.zeros((), jnp.int32),
            env_steps=jnp.zeros((), jnp.int32),
            episodes=jnp.zeros((), jnp.int32),
            episode_return=jnp.zeros(n, jnp.float32),
            episode_length=jnp.zeros(n, jnp.int32),
        )
        # Targets start equal to the online networks: give every leaf its own buffer so the
        # whole runner can be donated to `run`.
        return jax.tree_util.tree_map(jnp.copy, runner)

    def learn(agent_state, replay: ReplayState, key: jax.Array):
        """`updates_per_iter` gradient updates on fresh samples."""

        def one(state, k):
            k_sample, k_update = jax.random.split(k)
            batch = replay_sample(replay, k_sample, a_cfg.batch_size)
            # Data parallelism: each device computes the loss on its share of the batch, the
            # gradient means become all-reduces (XLA gathers the sampled rows from their owners).
            batch = jax.lax.with_sharding_constraint(batch, batch_sharding)
            return agent.update(state, batch, k_update)

        state, losses = jax.lax.scan(one, agent_state, jax.random.split(key, cfg.updates_per_iter))
        return state, jax.tree_util.tree_map(jnp.mean, losses)

    loss_shapes = jax.eval_shape(
        lambda: learn(
            agent.init(jax.random.PRNGKey(0), env.obs_dim),
            replay_init(n, cfg.capacity_per_env, env.obs_dim),
            jax.random.PRNGKey(0),
        )[1]
    )
    loss_names = tuple(sorted(loss_shapes))
    shardings = runner_shardings(jax.eval_shape(init, jax.random.PRNGKey(0)), mesh)

    def iteration(runner: Runner, _):
        key, k_act, k_rand, k_step, k_learn = jax.random.split(runner.key, 5)
        warm = runner.env_steps < cfg.warmup_steps
        policy_action = agent.act(runner.agent, runner.obs, k_act, False)
        explore = random_actions(k_rand, n, cfg.env.v_max, cfg.env.w_max)
        action = jnp.where(warm, explore, policy_action)
        obs, env_state, reward, terminated, truncated, info = env.batch_step(
            k_step, runner.env_state, action, params
        )
        done = terminated | truncated
        replay = replay_add(
            runner.replay, runner.obs, action, reward, info["final_obs"], terminated, done
        )
        if cfg.use_delayed_reward:
            ended = info["success"] | info["collision"]
            replay = replay_add_delayed_reward(
                replay, jnp.where(ended, reward, 0.0), cfg.delayed_horizon
            )
        env_steps = runner.env_steps + n
        can_learn = (env_steps >= cfg.warmup_steps) & (env_steps >= a_cfg.batch_size)
        zero_losses = {k: jnp.zeros((), jnp.float32) for k in loss_names}
        agent_state, losses = jax.lax.cond(
            can_learn,
            lambda: learn(runner.agent, replay, k_learn),
            lambda: (runner.agent, zero_losses),
        )
        ep_return = runner.episode_return + reward
        ep_length = runner.episode_length + 1
        metrics = {
            "episodes": jnp.sum(done, dtype=jnp.int32),
            "successes": jnp.sum(info["success"], dtype=jnp.int32),
            "collisions": jnp.sum(info["collision"], dtype=jnp.int32),
            "timeouts": jnp.sum(info["timeout"], dtype=jnp.int32),
            "return_sum": jnp.sum(jnp.where(done, ep_return, 0.0)),
            "length_sum": jnp.sum(jnp.where(done, ep_length, 0), dtype=jnp.int32),
            "updated": can_learn.astype(jnp.int32),
            "map_episodes": jnp.zeros(params.bank.num_maps, jnp.int32)
            .at[info["map_id"]]
            .add(done.astype(jnp.int32)),
            "next_map": env_state.next_map_id[0],
            **losses,
        }
        runner = Runner(
            agent=agent_state,
            env_state=env_state,
            obs=obs,
            replay=replay,
            key=key,
            iteration=runner.iteration + 1,
            env_steps=env_steps,
            episodes=runner.episodes + metrics["episodes"],
            episode_return=jnp.where(done, 0.0, ep_return),
            episode_length=jnp.where(done, 0, ep_length),
        )
        if num_seeds > 1:  # one device: nothing to place (a seed batch is not sharded)
            return runner, metrics
        return jax.lax.with_sharding_constraint(runner, shardings), metrics

    def run(runner: Runner, n_iters: int):
        return jax.lax.scan(iteration, runner, None, length=n_iters)

    whole = distributed.replicated(mesh)
    if num_seeds > 1:
        # Seeds as a batch axis (purejaxrl's `jit(vmap(train))`): every Runner leaf and metric
        # gains a leading [num_seeds] axis; one program advances all the seeds in lockstep.
        seeds_run = jax.vmap(run, in_axes=(0, None), axis_size=num_seeds)
        run_jit = jax.jit(seeds_run, static_argnums=1, donate_argnums=0)
        init_jit = jax.jit(jax.vmap(init, axis_size=num_seeds))
        shardings = None
        return Trainer(
            cfg, env, params, agent, init_jit, run_jit, loss_names, mesh, shardings, num_seeds
        )
    run_jit = jax.jit(run, static_argnums=1, donate_argnums=0, out_shardings=(shardings, whole))
    init_jit = jax.jit(init, out_shardings=shardings)

    def init_runner(key: jax.Array) -> Runner:
        if jax.process_count() > 1:  # a host-local key -> one global, replicated array
            key = distributed.put_replicated(key, mesh)
        return init_jit(key)

    return Trainer(cfg, env, params, agent, init_runner, run_jit, loss_names, mesh, shardings)


def iterations_for(cfg: TrainConfig) -> int | None:
    """Iterations the step budget needs (None when only an episode budget is set)."""
    if cfg.total_steps:
        return math.ceil(cfg.total_steps / cfg.num_envs)
    return None
