"""SAC / TD3 agents: config validation, registry, squashing density, update invariants, shared
critic loss, bounds, jit + scan."""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.agents import ALGORITHMS, AgentConfig, Transition, losses, make_agent, td_target
from jaxnav.agents.networks import (
    Critic,
    DoubleCritic,
    gaussian_log_prob,
    log_det_jacobian,
    normalise_action,
    physical_log_prob_offset,
    sample_squashed,
    squash,
    squash_normalised,
    squashed_log_prob,
)
from jaxnav.config import ALGOS, EnvConfig

OBS_DIM = 61
BATCH = 16
HIDDEN = (32, 32)
V_MAX, W_MAX = 0.5, 1.0


def tiny_cfg(algo: str, **kw) -> AgentConfig:
    """Small networks for fast tests."""
    return AgentConfig(algo=algo, hidden=HIDDEN, batch_size=BATCH, **kw)


def make_batch(key: jax.Array, n: int = BATCH, obs_dim: int = OBS_DIM) -> Transition:
    """Random transitions with physical actions inside the bounds."""
    k = jax.random.split(key, 5)
    action = jnp.stack(
        [
            jax.random.uniform(k[1], (n,), minval=0.0, maxval=V_MAX),
            jax.random.uniform(k[2], (n,), minval=-W_MAX, maxval=W_MAX),
        ],
        axis=-1,
    )
    return Transition(
        obs=jax.random.uniform(k[0], (n, obs_dim), minval=-1.0, maxval=1.0),
        action=action,
        reward=jax.random.normal(k[3], (n,)),
        next_obs=jax.random.uniform(k[4], (n, obs_dim), minval=-1.0, maxval=1.0),
        terminated=(jnp.arange(n) % 4 == 0).astype(jnp.float32),
    )


@functools.cache
def built(algo: str):
    """(agent, jitted update, jitted act) per algorithm, compiled once per test session."""
    agent = make_agent(tiny_cfg(algo))
    return agent, jax.jit(agent.update), jax.jit(agent.act, static_argnums=3)


def tree_allclose(a, b, atol: float = 0.0) -> bool:
    """All leaves equal within atol."""
    leaves = jax.tree_util.tree_leaves(
        jax.tree_util.tree_map(lambda x, y: jnp.abs(x - y).max(), a, b)
    )
    return all(float(x) <= atol for x in leaves)


def all_finite(tree) -> bool:
    """Every floating leaf finite."""
    return all(
        bool(jnp.all(jnp.isfinite(x)))
        for x in jax.tree_util.tree_leaves(tree)
        if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)
    )


# ---------------------------------------------------------------- config


def test_config_defaults_match_spec():
    cfg = AgentConfig()
    assert cfg.hidden == (512, 512, 512)
    assert (cfg.actor_lr, cfg.critic_lr, cfg.alpha_lr) == (3e-4, 3e-4, 3e-4)
    assert (cfg.batch_size, cfg.gamma, cfg.tau) == (256, 0.99, 0.005)
    assert (cfg.init_temperature, cfg.target_entropy) == (1.0, -2.0)
    assert (cfg.exploration_noise, cfg.policy_noise, cfg.noise_clip, cfg.policy_delay) == (
        0.1,
        0.2,
        0.5,
        2,
    )
    assert AgentConfig(hidden=[8, 8]).hidden == (8, 8)


@pytest.mark.parametrize(
    "field,value",
    [
        ("algo", "ppo"),
        ("hidden", ()),
        ("actor_lr", 0.0),
        ("critic_lr", -1.0),
        ("gamma", 1.5),
        ("tau", 0.0),
        ("tau", 2.0),
        ("batch_size", 0),
        ("init_temperature", 0.0),
        ("policy_delay", 0),
        ("noise_clip", -0.1),
        ("log_std_min", 3.0),
    ],
)
def test_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        AgentConfig(**{field: value})


def test_action_bounds_are_the_env_configs():
    """v_max / w_max live in EnvConfig only (validated there); AgentConfig has no such fields."""
    with pytest.raises(ValueError, match="v_max"):
        EnvConfig(v_max=0.0)
    with pytest.raises(ValueError, match="w_max"):
        EnvConfig(w_max=-1.0)
    assert not {"v_max", "w_max"} & {f.name for f in dataclasses.fields(AgentConfig)}
    with pytest.raises(TypeError):
        AgentConfig(v_max=0.5)


# ---------------------------------------------------------------- registry


def test_registry_covers_the_configurable_algorithms():
    assert set(ALGORITHMS) == set(ALGOS)
    for algo in ALGOS:
        assert make_agent(tiny_cfg(algo)).config.algo == algo


def test_make_agent_unknown_algo_lists_known_ones():
    cfg = tiny_cfg("sac")
    object.__setattr__(cfg, "algo", "ppo")  # past AgentConfig's own validation
    with pytest.raises(ValueError, match="ppo") as err:
        make_agent(cfg)
    for algo in ALGORITHMS:
        assert repr(algo) in str(err.value)


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_action_bounds_follow_env_config(algo):
    """The actor's actions span EnvConfig's [0, v_max] x [-w_max, w_max], not the defaults."""
    v_max, w_max = 1.2, 2.5
    agent = make_agent(tiny_cfg(algo), EnvConfig(v_max=v_max, w_max=w_max))
    default = make_agent(tiny_cfg(algo))
    state = agent.init(jax.random.PRNGKey(30), OBS_DIM)
    obs = 100.0 * jax.random.normal(jax.random.PRNGKey(31), (512, OBS_DIM))  # saturate heads
    for a in (
        agent.policy(state.actor_params, obs),
        agent.act(state, obs, jax.random.PRNGKey(32), True),
        agent.act(state, obs, jax.random.PRNGKey(33), False),
    ):
        assert bool(jnp.all((a[:, 0] >= 0.0) & (a[:, 0] <= v_max)))
        assert bool(jnp.all(jnp.abs(a[:, 1]) <= w_max))
        assert float(a[:, 0].max()) > 0.9 * v_max and float(jnp.abs(a[:, 1]).max()) > 0.9 * w_max
    # Same parameters, default bounds: the actions scale by exactly the bound ratios.
    np.testing.assert_allclose(
        agent.policy(state.actor_params, obs),
        default.policy(state.actor_params, obs) * jnp.array([v_max / V_MAX, w_max / W_MAX]),
        rtol=1e-5,
        atol=1e-6,
    )


# ---------------------------------------------------------------- squashing


def test_squash_matches_spec_formula_and_normalisation():
    z = jnp.array([[-30.0, -30.0], [0.0, 0.0], [1.3, -0.4], [30.0, 30.0]])
    a = squash(z, V_MAX, W_MAX)
    np.testing.assert_allclose(a[:, 0], V_MAX * jax.nn.sigmoid(z[:, 0]), rtol=1e-6)
    np.testing.assert_allclose(a[:, 1], W_MAX * jnp.tanh(z[:, 1]), rtol=1e-6)
    u = squash_normalised(z)
    np.testing.assert_allclose(normalise_action(a, V_MAX, W_MAX), u, atol=1e-6)


def test_log_det_jacobian_matches_jacfwd():
    z = jax.random.normal(jax.random.PRNGKey(0), (64, 2)) * 1.5
    with jax.enable_x64(True):  # the reference in float64: float32 jacfwd loses digits at |z| ~ 4
        jac = jax.vmap(jax.jacfwd(squash_normalised))(jnp.asarray(z, jnp.float64))  # [64, 2, 2]
        ref = np.asarray(jnp.log(jnp.abs(jnp.linalg.det(jac))))
    np.testing.assert_allclose(log_det_jacobian(z), ref, atol=1e-4)
    # Tails (float32 jacfwd loses precision there): float64 closed form, and no underflow.
    zt = np.array([[-12.0, 9.0], [15.0, -7.5], [80.0, -80.0]])
    z0, z1 = zt[:, 0], zt[:, 1]
    log_sig = -np.logaddexp(0.0, -z0)  # log sigmoid(z0)
    log_1m_sig = -np.logaddexp(0.0, z0)  # log(1 - sigmoid(z0))
    ref64 = np.log(2.0) + log_sig + log_1m_sig + np.log(4.0) - 2 * np.logaddexp(z1, -z1)
    np.testing.assert_allclose(log_det_jacobian(jnp.asarray(zt, jnp.float32)), ref64, rtol=1e-5)


def test_sac_log_prob_is_pushforward_density():
    """log p(u) == log N(z) - log|det du/dz| (jacfwd), and log p(a) for physical a likewise."""
    key = jax.random.PRNGKey(1)
    mean = jnp.array([[0.3, -0.7]] * 32)
    log_std = jnp.array([[-0.5, 0.2]] * 32)
    z, u, logp = sample_squashed(key, mean, log_std)
    jac_u = jax.vmap(jax.jacfwd(squash_normalised))(z)
    ref_u = gaussian_log_prob(z, mean, log_std) - jnp.log(jnp.abs(jnp.linalg.det(jac_u)))
    np.testing.assert_allclose(logp, ref_u, atol=1e-4)
    jac_a = jax.vmap(jax.jacfwd(lambda x: squash(x, V_MAX, W_MAX)))(z)
    ref_a = gaussian_log_prob(z, mean, log_std) - jnp.log(jnp.abs(jnp.linalg.det(jac_a)))
    np.testing.assert_allclose(logp + physical_log_prob_offset(V_MAX, W_MAX), ref_a, atol=1e-4)
    np.testing.assert_allclose(squash_normalised(z), u, atol=1e-6)


def test_sac_density_integrates_to_one_and_matches_histogram():
    """exp(log p(u)) integrates to 1 over [-1, 1]^2 and matches a Monte Carlo histogram."""
    mean = jnp.array([0.4, -0.3])
    log_std = jnp.log(jnp.array([0.6, 0.5]))
    n = 200
    edges = np.linspace(-1.0, 1.0, n + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    u0, u1 = np.meshgrid(centres, centres, indexing="ij")
    u = jnp.stack([u0.ravel(), u1.ravel()], axis=-1)
    z = jnp.stack([2.0 * jnp.arctanh(u[:, 0]), jnp.arctanh(u[:, 1])], axis=-1)
    dens = jnp.exp(squashed_log_prob(z, mean, log_std)).reshape(n, n)
    cell = (2.0 / n) ** 2
    assert abs(float(dens.sum()) * cell - 1.0) < 2e-3
    # Monte Carlo on a coarse grid.
    m = 10
    _, samples, _ = sample_squashed(
        jax.random.PRNGKey(2),
        jnp.broadcast_to(mean, (200_000, 2)),
        jnp.broadcast_to(log_std, (200_000, 2)),
    )
    hist, _, _ = np.histogram2d(
        np.asarray(samples[:, 0]), np.asarray(samples[:, 1]), bins=m, range=[[-1, 1], [-1, 1]]
    )
    hist = hist / samples.shape[0]
    coarse = np.asarray(dens).reshape(m, n // m, m, n // m).sum(axis=(1, 3)) * cell
    np.testing.assert_allclose(hist, coarse, atol=3e-3)


def test_double_critic_is_independent_critics_on_a_stacked_axis():
    """Critic i of the stacked pair is a lone `Critic` with the slice i of the parameters."""
    batch = make_batch(jax.random.PRNGKey(3))
    u = normalise_action(batch.action, V_MAX, W_MAX)
    params = DoubleCritic(HIDDEN).init(jax.random.PRNGKey(4), batch.obs, u)
    q = DoubleCritic(HIDDEN).apply(params, batch.obs, u)
    assert q.shape == (2, BATCH)
    for i in range(2):
        lone = {"params": jax.tree.map(lambda leaf, i=i: leaf[i], params["params"]["critics"])}
        np.testing.assert_allclose(q[i], Critic(HIDDEN).apply(lone, batch.obs, u), atol=1e-6)
    assert float(jnp.abs(q[0] - q[1]).max()) > 1e-3  # independently initialised


def test_td_target_does_not_bootstrap_terminals():
    r = jnp.array([1.0, 2.0])
    y = td_target(r, jnp.array([True, False]), jnp.array([10.0, 10.0]), 0.9)
    np.testing.assert_allclose(y, [1.0, 11.0])


# ---------------------------------------------------------------- updates


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_one_update_finite_and_critic_changes(algo):
    agent, update, _ = built(algo)
    state = agent.init(jax.random.PRNGKey(0), OBS_DIM)
    new, metrics = update(state, make_batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2))
    assert all_finite(new)
    assert all(m.shape == () and bool(jnp.isfinite(m)) for m in metrics.values())
    assert {"critic_loss", "actor_loss", "q_mean"} <= set(metrics)
    assert not tree_allclose(new.critic_params, state.critic_params)
    assert int(new.step) == 1
    if algo == "sac":
        assert not tree_allclose(new.actor_params, state.actor_params)
        assert float(new.log_alpha) != float(state.log_alpha)
        assert float(metrics["alpha"]) == pytest.approx(1.0)


def test_critic_loss_formula():
    """0.5 * sum over critics of the mean squared TD error, with the Q values as aux."""
    q = jnp.array([[1.0, 2.0, 3.0], [0.0, 2.0, 5.0]])
    target = jnp.array([1.0, 1.0, 1.0])
    loss, q_out = losses.critic_loss(None, lambda p, o, u: q, None, None, target)
    assert float(loss) == pytest.approx(0.5 * ((0 + 1 + 4) / 3 + (1 + 1 + 16) / 3))
    np.testing.assert_array_equal(q_out, q)


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_critic_loss_is_the_shared_function(algo, monkeypatch):
    """Both algorithms fit their critics with `losses.critic_loss`: the update's critic loss is
    that function's value at the old critic parameters on the update's own inputs."""
    calls = []
    shared = losses.critic_loss

    def spy(critic_params, critic_apply, obs, u, target_q):
        calls.append((critic_apply, obs, u, target_q))
        return shared(critic_params, critic_apply, obs, u, target_q)

    monkeypatch.setattr(losses, "critic_loss", spy)
    agent = make_agent(tiny_cfg(algo))
    monkeypatch.undo()
    state = agent.init(jax.random.PRNGKey(40), OBS_DIM)
    batch = make_batch(jax.random.PRNGKey(41))
    _, metrics = agent.update(state, batch, jax.random.PRNGKey(42))  # eager: concrete inputs
    assert len(calls) == 1
    critic_apply, obs, u, target_q = calls[0]
    np.testing.assert_array_equal(obs, batch.obs)
    np.testing.assert_allclose(u, normalise_action(batch.action, V_MAX, W_MAX), atol=1e-7)
    loss, q = shared(state.critic_params, critic_apply, obs, u, target_q)
    np.testing.assert_allclose(metrics["critic_loss"], loss, rtol=1e-6)
    np.testing.assert_allclose(metrics["q_mean"], jnp.mean(q), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(metrics["target_q_mean"], jnp.mean(target_q), rtol=1e-6)


def polyak_ok(new_target, new_online, old_target, tau: float) -> bool:
    """target_new == tau * online_new + (1 - tau) * target_old within 1e-6."""
    expected = jax.tree_util.tree_map(
        lambda o, t: tau * o + (1.0 - tau) * t, new_online, old_target
    )
    return tree_allclose(new_target, expected, atol=1e-6)


def test_sac_targets_move_by_tau():
    agent, update, _ = built("sac")
    state = agent.init(jax.random.PRNGKey(3), OBS_DIM)
    # Make the target differ from the online critic first, so the check is not trivial.
    state, _ = update(state, make_batch(jax.random.PRNGKey(4)), jax.random.PRNGKey(5))
    new, _ = update(state, make_batch(jax.random.PRNGKey(6)), jax.random.PRNGKey(7))
    tau = agent.config.tau
    assert polyak_ok(new.target_critic_params, new.critic_params, state.target_critic_params, tau)
    assert not tree_allclose(new.target_critic_params, state.target_critic_params)


def test_td3_delayed_policy_and_targets():
    agent, update, _ = built("td3")
    tau = agent.config.tau
    s0 = agent.init(jax.random.PRNGKey(8), OBS_DIM)
    # Step 1 (critic only): actor, its optimiser and both targets untouched.
    s1, m1 = update(s0, make_batch(jax.random.PRNGKey(9)), jax.random.PRNGKey(10))
    assert float(m1["policy_step"]) == 0.0
    assert not tree_allclose(s1.critic_params, s0.critic_params)
    for name in ("actor_params", "target_actor_params", "target_critic_params", "actor_opt_state"):
        assert tree_allclose(getattr(s1, name), getattr(s0, name)), name
    # Step 2 (policy step): actor changes, targets move by exactly tau.
    s2, m2 = update(s1, make_batch(jax.random.PRNGKey(11)), jax.random.PRNGKey(12))
    assert float(m2["policy_step"]) == 1.0
    assert not tree_allclose(s2.actor_params, s1.actor_params)
    assert polyak_ok(s2.target_actor_params, s2.actor_params, s1.target_actor_params, tau)
    assert polyak_ok(s2.target_critic_params, s2.critic_params, s1.target_critic_params, tau)
    assert not tree_allclose(s2.target_critic_params, s1.target_critic_params)
    # Step 3 is again critic-only.
    s3, m3 = update(s2, make_batch(jax.random.PRNGKey(13)), jax.random.PRNGKey(14))
    assert float(m3["policy_step"]) == 0.0
    assert tree_allclose(s3.actor_params, s2.actor_params)
    assert tree_allclose(s3.target_critic_params, s2.target_critic_params)


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_update_jits_inside_scan(algo):
    agent, _, _ = built(algo)
    n = 3
    batches = jax.vmap(make_batch)(jax.random.split(jax.random.PRNGKey(15), n))
    keys = jax.random.split(jax.random.PRNGKey(16), n)

    @jax.jit
    def run(state, batches, keys):
        def body(s, xs):
            return agent.update(s, *xs)

        return jax.lax.scan(body, state, (batches, keys))

    state = agent.init(jax.random.PRNGKey(17), OBS_DIM)
    final, metrics = run(state, batches, keys)
    assert int(final.step) == n
    assert metrics["critic_loss"].shape == (n,)
    assert all_finite(final) and all_finite(metrics)


# ---------------------------------------------------------------- acting


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_actions_within_bounds(algo):
    agent, update, act = built(algo)
    state = agent.init(jax.random.PRNGKey(18), OBS_DIM)
    state, _ = update(state, make_batch(jax.random.PRNGKey(19)), jax.random.PRNGKey(20))
    obs = 100.0 * jax.random.normal(jax.random.PRNGKey(21), (256, OBS_DIM))  # saturate heads
    for deterministic in (True, False):
        a = act(state, obs, jax.random.PRNGKey(22), deterministic)
        assert a.shape == (256, 2)
        assert bool(jnp.all((a[:, 0] >= 0.0) & (a[:, 0] <= V_MAX)))
        assert bool(jnp.all(jnp.abs(a[:, 1]) <= W_MAX))
    a = agent.policy(state.actor_params, obs)
    assert bool(jnp.all((a[:, 0] >= 0.0) & (a[:, 0] <= V_MAX) & (jnp.abs(a[:, 1]) <= W_MAX)))


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_deterministic_act_is_deterministic(algo):
    agent, _, act = built(algo)
    state = agent.init(jax.random.PRNGKey(23), OBS_DIM)
    obs = jax.random.uniform(jax.random.PRNGKey(24), (8, OBS_DIM), minval=-1.0, maxval=1.0)
    a1 = act(state, obs, jax.random.PRNGKey(0), True)
    a2 = act(state, obs, jax.random.PRNGKey(1), True)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_allclose(a1, agent.policy(state.actor_params, obs), atol=1e-6)
    s1 = act(state, obs, jax.random.PRNGKey(0), False)
    s2 = act(state, obs, jax.random.PRNGKey(1), False)
    assert not np.allclose(s1, s2)
    # A traced flag works too (select instead of a Python branch).
    a3 = jax.jit(agent.act)(state, obs, jax.random.PRNGKey(5), jnp.asarray(True))
    np.testing.assert_allclose(a3, a1, atol=1e-6)


def test_td3_exploration_noise_scale():
    """TD3 noise is 0.1 half-range: std 0.025 m/s on v, 0.1 rad/s on omega (away from bounds)."""
    agent, _, act = built("td3")
    state = agent.init(jax.random.PRNGKey(25), OBS_DIM)
    obs = jnp.zeros((1, OBS_DIM))
    greedy = act(state, obs, jax.random.PRNGKey(0), True)
    assert 0.1 < float(greedy[0, 0]) < 0.4 and abs(float(greedy[0, 1])) < 0.6
    keys = jax.random.split(jax.random.PRNGKey(26), 4000)
    noisy = jax.vmap(lambda k: act(state, obs, k, False)[0])(keys)
    std = np.asarray(noisy - greedy).std(axis=0)
    np.testing.assert_allclose(std, [0.1 * V_MAX / 2, 0.1 * W_MAX], rtol=0.1)
    assert math.isclose(agent.config.exploration_noise, 0.1)
