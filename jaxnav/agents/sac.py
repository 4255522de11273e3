"""Soft actor-critic: twin critics with Polyak targets and a learned temperature (SPEC §7).

One `update` = critic step (clipped double-Q soft target) -> target Polyak step -> actor step
(against the freshly updated critics) -> temperature step (towards `target_entropy`, using the
log-probabilities of the actor's pre-update samples). All three optimisers are Adam.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import optax

from jaxnav.agents.base import Agent, AgentConfig, Params, Transition, select, td_target
from jaxnav.agents.networks import (
    DoubleCritic,
    GaussianActor,
    denormalise_action,
    normalise_action,
    sample_squashed,
    squash,
)


@flax.struct.dataclass
class SACState:
    """Everything SAC learns and carries."""

    actor_params: Params  # GaussianActor variables
    critic_params: Params  # DoubleCritic variables (leaves stacked [2, ...])
    target_critic_params: Params  # Polyak average of critic_params
    log_alpha: jax.Array  # [] float32, log of the entropy temperature
    actor_opt_state: optax.OptState
    critic_opt_state: optax.OptState
    alpha_opt_state: optax.OptState
    step: jax.Array  # [] int32, gradient updates done


def make_sac(cfg: AgentConfig) -> Agent:
    """Build SAC's pure `init`, `act`, `update` and deterministic `policy` for `cfg`."""
    actor = GaussianActor(cfg.hidden, cfg.log_std_min, cfg.log_std_max)
    critic = DoubleCritic(cfg.hidden)
    actor_opt = optax.adam(cfg.actor_lr)
    critic_opt = optax.adam(cfg.critic_lr)
    alpha_opt = optax.adam(cfg.alpha_lr)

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
        return squash(mean, cfg.v_max, cfg.w_max)

    def act(
        state: SACState, obs: jax.Array, key: jax.Array, deterministic: bool | jax.Array = False
    ) -> jax.Array:
        """Physical actions [B, 2]: squashed mean if deterministic, else a squashed sample."""
        mean, log_std = actor.apply(state.actor_params, obs)
        greedy = squash(mean, cfg.v_max, cfg.w_max)
        if deterministic is True:
            return greedy
        _, u, _ = sample_squashed(key, mean, log_std)
        return select(deterministic, greedy, denormalise_action(u, cfg.v_max, cfg.w_max))

    def update(
        state: SACState, batch: Transition, key: jax.Array
    ) -> tuple[SACState, dict[str, jax.Array]]:
        """One SAC gradient step on `batch`; jittable, scan-safe."""
        k_next, k_pi = jax.random.split(key)
        alpha = jnp.exp(state.log_alpha)
        u_batch = normalise_action(batch.action, cfg.v_max, cfg.w_max)

        # Soft clipped double-Q target from the target critics and a fresh next action.
        next_mean, next_log_std = actor.apply(state.actor_params, batch.next_obs)
        _, next_u, next_logp = sample_squashed(k_next, next_mean, next_log_std)
        next_q = critic.apply(state.target_critic_params, batch.next_obs, next_u).min(axis=0)
        target_q = td_target(batch.reward, batch.terminated, next_q - alpha * next_logp, cfg.gamma)
        target_q = jax.lax.stop_gradient(target_q)

        def critic_loss_fn(params: Params) -> tuple[jax.Array, jax.Array]:
            """0.5 * sum over both critics of the mean squared TD error."""
            q = critic.apply(params, batch.obs, u_batch)  # [2, B]
            return 0.5 * jnp.sum(jnp.mean(jnp.square(q - target_q[None]), axis=1)), q

        (critic_loss, q), critic_grads = jax.value_and_grad(critic_loss_fn, has_aux=True)(
            state.critic_params
        )
        c_updates, critic_opt_state = critic_opt.update(
            critic_grads, state.critic_opt_state, state.critic_params
        )
        critic_params = optax.apply_updates(state.critic_params, c_updates)
        target_critic_params = optax.incremental_update(
            critic_params, state.target_critic_params, cfg.tau
        )

        def actor_loss_fn(params: Params) -> tuple[jax.Array, jax.Array]:
            """E[alpha * log pi(u|s) - min_i Q_i(s, u)] with u reparameterised."""
            mean, log_std = actor.apply(params, batch.obs)
            _, u, logp = sample_squashed(k_pi, mean, log_std)
            q_pi = critic.apply(critic_params, batch.obs, u).min(axis=0)
            return jnp.mean(alpha * logp - q_pi), logp

        (actor_loss, logp), actor_grads = jax.value_and_grad(actor_loss_fn, has_aux=True)(
            state.actor_params
        )
        a_updates, actor_opt_state = actor_opt.update(
            actor_grads, state.actor_opt_state, state.actor_params
        )
        actor_params = optax.apply_updates(state.actor_params, a_updates)

        logp = jax.lax.stop_gradient(logp)

        def alpha_loss_fn(log_alpha: jax.Array) -> jax.Array:
            """-log_alpha * E[log pi + target_entropy] (raises alpha when entropy is too low)."""
            return -jnp.mean(log_alpha * (logp + cfg.target_entropy))

        alpha_loss, alpha_grad = jax.value_and_grad(alpha_loss_fn)(state.log_alpha)
        t_updates, alpha_opt_state = alpha_opt.update(
            alpha_grad, state.alpha_opt_state, state.log_alpha
        )
        log_alpha = optax.apply_updates(state.log_alpha, t_updates)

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
            "actor_loss": actor_loss,
            "alpha_loss": alpha_loss,
            "alpha": alpha,
            "entropy": -jnp.mean(logp),
            "q_mean": jnp.mean(q),
            "target_q_mean": jnp.mean(target_q),
        }
        return new_state, {k: jnp.asarray(v, jnp.float32) for k, v in metrics.items()}

    return Agent(init=init, act=act, update=update, policy=policy, config=cfg)
