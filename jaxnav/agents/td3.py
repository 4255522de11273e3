"""TD3: twin critics, target policy smoothing, delayed actor and target updates (§7).

Every `update` takes a critic step (`losses.critic_loss`, the same loss as SAC's). On every
`policy_delay`-th one (the 2nd, 4th, ... with the default 2, as in the reference implementation)
it also takes an actor step and moves the actor and critic targets by `tau`. The delay uses no
`lax.cond`: the actor step (a `gradients.gradient_update_fn`, like the critic's) is always computed
and then kept or discarded leaf-wise with `jnp.where` (parameters and Adam state alike), so the
program is branch-free and vmaps over seeds without surprises; the price is one actor gradient per
critic step.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import optax

from jaxnav.agents import losses
from jaxnav.agents.base import Agent, select, td_target
from jaxnav.agents.gradients import gradient_update_fn
from jaxnav.agents.networks import (
    DeterministicActor,
    DoubleCritic,
    denormalise_action,
    normalise_action,
    squash,
    squash_normalised,
)
from jaxnav.config import AgentConfig, EnvConfig
from jaxnav.types import Params, Transition


@flax.struct.dataclass
class TD3State:
    """Everything TD3 learns and carries."""

    actor_params: Params  # DeterministicActor variables
    target_actor_params: Params  # Polyak average of actor_params (policy steps only)
    critic_params: Params  # DoubleCritic variables (leaves stacked [2, ...])
    target_critic_params: Params  # Polyak average of critic_params (policy steps only)
    actor_opt_state: optax.OptState  # Adam state of actor_params
    critic_opt_state: optax.OptState  # Adam state of critic_params
    step: jax.Array  # [] int32, critic updates done


def make_td3(cfg: AgentConfig, env: EnvConfig) -> Agent:
    """Build TD3's pure `init`, `act`, `update` and deterministic `policy` for `cfg`; the action
    bounds are `env.v_max` (m/s) and `env.w_max` (rad/s)."""
    v_max, w_max = env.v_max, env.w_max
    actor = DeterministicActor(cfg.hidden)
    critic = DoubleCritic(cfg.hidden)
    actor_opt = optax.adam(cfg.actor_lr)
    critic_opt = optax.adam(cfg.critic_lr)

    def actor_loss(params: Params, obs: jax.Array, critic_params: Params) -> jax.Array:
        """-E[Q_1(s, pi(s))] against the given (freshly updated) critics' first critic."""
        u = squash_normalised(actor.apply(params, obs))
        return -jnp.mean(critic.apply(critic_params, obs, u)[0])

    critic_step = gradient_update_fn(losses.critic_loss, critic_opt, has_aux=True)
    actor_step = gradient_update_fn(actor_loss, actor_opt)

    def init(key: jax.Array, obs_dim: int) -> TD3State:
        """Fresh networks with targets equal to them."""
        k_actor, k_critic = jax.random.split(key)
        obs = jnp.zeros((1, obs_dim), jnp.float32)
        u = jnp.zeros((1, 2), jnp.float32)
        actor_params = actor.init(k_actor, obs)
        critic_params = critic.init(k_critic, obs, u)
        return TD3State(
            actor_params=actor_params,
            target_actor_params=actor_params,
            critic_params=critic_params,
            target_critic_params=critic_params,
            actor_opt_state=actor_opt.init(actor_params),
            critic_opt_state=critic_opt.init(critic_params),
            step=jnp.zeros((), jnp.int32),
        )

    def policy(actor_params: Params, obs: jax.Array) -> jax.Array:
        """Deterministic physical action [B, 2]."""
        return squash(actor.apply(actor_params, obs), v_max, w_max)

    def act(
        state: TD3State, obs: jax.Array, key: jax.Array, deterministic: bool | jax.Array = False
    ) -> jax.Array:
        """Physical actions [B, 2]; exploring adds N(0, exploration_noise) half-ranges, clipped."""
        u = squash_normalised(actor.apply(state.actor_params, obs))
        greedy = denormalise_action(u, v_max, w_max)
        if deterministic is True:
            return greedy
        noise = cfg.exploration_noise * jax.random.normal(key, u.shape, u.dtype)
        noisy = denormalise_action(jnp.clip(u + noise, -1.0, 1.0), v_max, w_max)
        return select(deterministic, greedy, noisy)

    def update(
        state: TD3State, batch: Transition, key: jax.Array
    ) -> tuple[TD3State, dict[str, jax.Array]]:
        """One TD3 critic step, plus the actor/target step when due; jittable, scan-safe."""
        u_batch = normalise_action(batch.action, v_max, w_max)

        # Target policy smoothing: clipped Gaussian noise in half-range units.
        next_u = squash_normalised(actor.apply(state.target_actor_params, batch.next_obs))
        noise = cfg.policy_noise * jax.random.normal(key, next_u.shape, next_u.dtype)
        noise = jnp.clip(noise, -cfg.noise_clip, cfg.noise_clip)
        next_u = jnp.clip(next_u + noise, -1.0, 1.0)
        next_q = critic.apply(state.target_critic_params, batch.next_obs, next_u).min(axis=0)
        target_q = jax.lax.stop_gradient(
            td_target(batch.reward, batch.terminated, next_q, cfg.gamma)
        )

        (critic_loss, q), critic_params, critic_opt_state = critic_step(
            state.critic_params, state.critic_opt_state, critic.apply, batch.obs, u_batch, target_q
        )

        # Always computed; kept below only on a policy step.
        actor_loss_value, stepped_actor, stepped_opt_state = actor_step(
            state.actor_params, state.actor_opt_state, batch.obs, critic_params
        )

        # Delayed policy step, branch-free: keep the stepped values only when due.
        policy_step = (state.step + 1) % cfg.policy_delay == 0
        actor_params = select(policy_step, stepped_actor, state.actor_params)
        actor_opt_state = select(policy_step, stepped_opt_state, state.actor_opt_state)
        target_actor_params = select(
            policy_step,
            optax.incremental_update(actor_params, state.target_actor_params, cfg.tau),
            state.target_actor_params,
        )
        target_critic_params = select(
            policy_step,
            optax.incremental_update(critic_params, state.target_critic_params, cfg.tau),
            state.target_critic_params,
        )

        new_state = TD3State(
            actor_params=actor_params,
            target_actor_params=target_actor_params,
            critic_params=critic_params,
            target_critic_params=target_critic_params,
            actor_opt_state=actor_opt_state,
            critic_opt_state=critic_opt_state,
            step=state.step + 1,
        )
        metrics = {
            "critic_loss": critic_loss,
            "actor_loss": actor_loss_value,
            "q_mean": jnp.mean(q),
            "target_q_mean": jnp.mean(target_q),
            "policy_step": policy_step,
        }
        return new_state, {k: jnp.asarray(v, jnp.float32) for k, v in metrics.items()}

    return Agent(init=init, act=act, update=update, policy=policy, config=cfg)
