"""Soft actor-critic: twin critics with Polyak targets and a learned temperature (§7).

One `update` = critic step (clipped double-Q soft target, `losses.critic_loss`) -> target Polyak
step -> actor step (against the freshly updated critics) -> temperature step (towards
`target_entropy`, using the log-probabilities of the actor's pre-update samples). All three
optimisers are Adam; each step is a `gradients.gradient_update_fn`.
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
    DoubleCritic,
    GaussianActor,
    denormalise_action,
    normalise_action,
    sample_squashed,
    squash,
)
from jaxnav.config import AgentConfig, EnvConfig
from jaxnav.types import Params, Transition


@flax.struct.dataclass
class SACState:
    """Everything SAC learns and carries."""

    actor_params: Params  # GaussianActor variables
    critic_params: Params  # DoubleCritic variables (leaves stacked [2, ...])
    target_critic_params: Params  # Polyak average of critic_params
    log_alpha: jax.Array  # [] float32, log of the entropy temperature
    actor_opt_state: optax.OptState  # Adam state of actor_params
    critic_opt_state: optax.OptState  # Adam state of critic_params
    alpha_opt_state: optax.OptState  # Adam state of log_alpha
    step: jax.Array  # [] int32, gradient updates done


def make_sac(cfg: AgentConfig, env: EnvConfig) -> Agent:
    """Build SAC's pure `init`, `act`, `update` and deterministic `policy` for `cfg`; the action
    bounds are `env.v_max` (m/s) and `env.w_max` (rad/s)."""
    v_max, w_max = env.v_max, env.w_max
    actor = GaussianActor(cfg.hidden, cfg.log_std_min, cfg.log_std_max)
    critic = DoubleCritic(cfg.hidden)
    actor_opt = optax.adam(cfg.actor_lr)
    critic_opt = optax.adam(cfg.critic_lr)
    alpha_opt = optax.adam(cfg.alpha_lr)

    def actor_loss(
        params: Params, obs: jax.Array, critic_params: Params, alpha: jax.Array, key: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        """E[alpha * log pi(u|s) - min_i Q_i(s, u)] with u reparameterised; aux: log pi [B]."""
        mean, log_std = actor.apply(params, obs)
        _, u, logp = sample_squashed(key, mean, log_std)
        q_pi = critic.apply(critic_params, obs, u).min(axis=0)
        return jnp.mean(alpha * logp - q_pi), logp

    def alpha_loss(log_alpha: jax.Array, logp: jax.Array) -> jax.Array:
        """-log_alpha * E[log pi + target_entropy] (raises alpha when entropy is too low)."""
        return -jnp.mean(log_alpha * (logp + cfg.target_entropy))

    critic_step = gradient_update_fn(losses.critic_loss, critic_opt, has_aux=True)
    actor_step = gradient_update_fn(actor_loss, actor_opt, has_aux=True)
    alpha_step = gradient_update_fn(alpha_loss, alpha_opt)

    def init(key: jax.Array, obs_dim: int) -> SACState:
        """Fresh networks (targets equal to the critics), temperature `init_temperature`."""
        k_actor, k_critic = jax.random.split(key)
        obs = jnp.zeros((1, obs_dim), jnp.float32)
        u = jnp.zeros((1, 2), jnp.float32)
        actor_params = actor.init(k_actor, obs)
        critic_params = critic.init(k_critic, obs, u)
        log_alpha = jnp.asarray(jnp.log(cfg.init_temperature), jnp.float32)
        return SACState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_critic_params=critic_params,
            log_alpha=log_alpha,
            actor_opt_state=actor_opt.init(actor_params),
            critic_opt_state=critic_opt.init(critic_params),
            alpha_opt_state=alpha_opt.init(log_alpha),
            step=jnp.zeros((), jnp.int32),
        )

    def policy(actor_params: Params, obs: jax.Array) -> jax.Array:
        """Deterministic physical action [B, 2]: the squashed Gaussian mean."""
        mean, _ = actor.apply(actor_params, obs)
        return squash(mean, v_max, w_max)

    def act(
        state: SACState, obs: jax.Array, key: jax.Array, deterministic: bool | jax.Array = False
    ) -> jax.Array:
        """Physical actions [B, 2]: squashed mean if deterministic, else a squashed sample."""
        mean, log_std = actor.apply(state.actor_params, obs)
        greedy = squash(mean, v_max, w_max)
        if deterministic is True:
            return greedy
        _, u, _ = sample_squashed(key, mean, log_std)
        return select(deterministic, greedy, denormalise_action(u, v_max, w_max))

    def update(
        state: SACState, batch: Transition, key: jax.Array
    ) -> tuple[SACState, dict[str, jax.Array]]:
        """One SAC gradient step on `batch`; jittable, scan-safe."""
        k_next, k_pi = jax.random.split(key)
        alpha = jnp.exp(state.log_alpha)
        u_batch = normalise_action(batch.action, v_max, w_max)

        # Soft clipped double-Q target from the target critics and a fresh next action.
        next_mean, next_log_std = actor.apply(state.actor_params, batch.next_obs)
        _, next_u, next_logp = sample_squashed(k_next, next_mean, next_log_std)
        next_q = critic.apply(state.target_critic_params, batch.next_obs, next_u).min(axis=0)
        target_q = td_target(batch.reward, batch.terminated, next_q - alpha * next_logp, cfg.gamma)
        target_q = jax.lax.stop_gradient(target_q)

        (critic_loss, q), critic_params, critic_opt_state = critic_step(
            state.critic_params, state.critic_opt_state, critic.apply, batch.obs, u_batch, target_q
        )
        target_critic_params = optax.incremental_update(
            critic_params, state.target_critic_params, cfg.tau
        )

        (actor_loss_value, logp), actor_params, actor_opt_state = actor_step(
            state.actor_params, state.actor_opt_state, batch.obs, critic_params, alpha, k_pi
        )

        logp = jax.lax.stop_gradient(logp)
        alpha_loss_value, log_alpha, alpha_opt_state = alpha_step(
            state.log_alpha, state.alpha_opt_state, logp
        )

        new_state = SACState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_critic_params=target_critic_params,
            log_alpha=log_alpha,
            actor_opt_state=actor_opt_state,
            critic_opt_state=critic_opt_state,
            alpha_opt_state=alpha_opt_state,
            step=state.step + 1,
        )
        metrics = {
            "critic_loss": critic_loss,
            "actor_loss": actor_loss_value,
            "alpha_loss": alpha_loss_value,
            "alpha": alpha,
            "entropy": -jnp.mean(logp),
            "q_mean": jnp.mean(q),
            "target_q_mean": jnp.mean(target_q),
        }
        return new_state, {k: jnp.asarray(v, jnp.float32) for k, v in metrics.items()}

    return Agent(init=init, act=act, update=update, policy=policy, config=cfg)
