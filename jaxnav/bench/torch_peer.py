"""The PyTorch peer of the learner benchmark: the same SAC update as `jaxnav.agents.sac` in plain
PyTorch, its runners, and the check that it computes jaxnav's update.

torch is optional: `torch_status` says why it cannot run where it is missing.
"""

from __future__ import annotations

import math
import os
import sys
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.bench.timing import Runner
from jaxnav.config import EnvConfig

ACTION_DIM = 2


def torch_sac(cfg, env_cfg: EnvConfig, obs_dim: int, threads: int):
    """A plain PyTorch SAC learner with jaxnav's networks, losses and Adam settings (`cfg`, an
    `AgentConfig`; the action bounds of `env_cfg`): returns (modules dict, `update(batch, eps) ->
    losses tensor [3]`).

    Same as `jaxnav.agents.sac`: actor `obs_dim -> hidden (ReLU) -> mean, log_std` heads with
    log_std squashed into [log_std_min, log_std_max] by tanh; two independent critics
    `[obs, u] -> hidden (ReLU) -> 1` and their Polyak targets; the normalised-box squashing
    (u0 = tanh(z0 / 2), u1 = tanh(z1)) with its exact log-det; critic step, Polyak step, actor
    step against the updated critics, temperature step from the pre-update log-probabilities;
    Adam (betas 0.9/0.999, eps 1e-8) for all three. The Gaussian noise `eps` [2, B, 2] (next
    action, policy action) is passed in, so the update is a deterministic function of its
    inputs. Made fair: `torch.set_num_threads(threads)`; the target under `torch.no_grad`; the
    critics' parameters frozen during the actor step (so no critic weight gradients are
    computed there); fused (else foreach) Adam; Polyak by `torch._foreach_lerp_`; the
    temperature's one-number gradient written directly (it is -mean(logp + target_entropy)).
    """
    import copy

    import torch
    from torch import nn

    torch.set_num_threads(threads)
    log2 = math.log(2.0)
    half_log_2pi = 0.5 * math.log(2.0 * math.pi)

    def mlp(d_in: int) -> nn.Sequential:
        layers: list[nn.Module] = []
        for width in cfg.hidden:
            layers += [nn.Linear(d_in, width), nn.ReLU()]
            d_in = width
        return nn.Sequential(*layers)

    class Actor(nn.Module):
        def __init__(self):
            super().__init__()
            self.torso = mlp(obs_dim)
            self.mean = nn.Linear(cfg.hidden[-1], ACTION_DIM)
            self.log_std = nn.Linear(cfg.hidden[-1], ACTION_DIM)

        def forward(self, obs):
            x = self.torso(obs)
            span = cfg.log_std_max - cfg.log_std_min
            log_std = cfg.log_std_min + 0.5 * span * (torch.tanh(self.log_std(x)) + 1.0)
            return self.mean(x), log_std

    class Critic(nn.Module):
        def __init__(self):
            super().__init__()
            self.torso = mlp(obs_dim + ACTION_DIM)
            self.out = nn.Linear(cfg.hidden[-1], 1)

        def forward(self, obs, u):
            return self.out(self.torso(torch.cat([obs, u], dim=-1)))[..., 0]

    def sample(mean, log_std, eps):
        """(u, log p(u)) of the squashed reparameterised Gaussian sample."""
        z = mean + torch.exp(log_std) * eps
        u = torch.stack([torch.tanh(0.5 * z[..., 0]), torch.tanh(z[..., 1])], dim=-1)
        logn = (-0.5 * eps.square() - log_std - half_log_2pi).sum(-1)  # (z - mean) / std = eps
        z0, z1 = z[..., 0], z[..., 1]
        ld0 = log2 - nn.functional.softplus(-z0) - nn.functional.softplus(z0)
        ld1 = 2.0 * (log2 - z1 - nn.functional.softplus(-2.0 * z1))
        return u, logn - (ld0 + ld1)

    actor, q1, q2 = Actor(), Critic(), Critic()
    q1_t, q2_t = copy.deepcopy(q1), copy.deepcopy(q2)
    for p in [*q1_t.parameters(), *q2_t.parameters()]:
        p.requires_grad_(False)
    log_alpha = torch.tensor(math.log(cfg.init_temperature), requires_grad=True)
    critic_params = [*q1.parameters(), *q2.parameters()]
    target_params = [*q1_t.parameters(), *q2_t.parameters()]

    adam_kind = []

    def adam(params, lr):
        for kind in ("fused", "foreach"):
            try:
                opt = torch.optim.Adam(params, lr=lr, betas=(0.9, 0.999), eps=1e-8, **{kind: True})
            except (RuntimeError, TypeError, ValueError):
                continue
            adam_kind.append(kind)
            return opt
        adam_kind.append("for-loop")
        return torch.optim.Adam(params, lr=lr, betas=(0.9, 0.999), eps=1e-8)

    actor_opt = adam(actor.parameters(), cfg.actor_lr)
    critic_opt = adam(critic_params, cfg.critic_lr)
    alpha_opt = adam([log_alpha], cfg.alpha_lr)
    scale = torch.tensor([0.5 * env_cfg.v_max, env_cfg.w_max])
    shift = torch.tensor([1.0, 0.0])

    def update(obs, action, reward, next_obs, terminated, eps):
        """One SAC update; returns the losses (critic, actor, alpha) as a tensor [3]."""
        alpha = log_alpha.detach().exp()
        u_batch = (action / scale - shift).clamp(-1.0, 1.0)
        with torch.no_grad():
            next_mean, next_log_std = actor(next_obs)
            next_u, next_logp = sample(next_mean, next_log_std, eps[0])
            next_q = torch.minimum(q1_t(next_obs, next_u), q2_t(next_obs, next_u))
            target = reward + cfg.gamma * (1.0 - terminated) * (next_q - alpha * next_logp)
        critic_loss = 0.5 * (
            (q1(obs, u_batch) - target).square().mean()
            + (q2(obs, u_batch) - target).square().mean()
        )
        critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        critic_opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(target_params, critic_params, cfg.tau)

        for p in critic_params:
            p.requires_grad_(False)
        mean, log_std = actor(obs)
        u, logp = sample(mean, log_std, eps[1])
        actor_loss = (alpha * logp - torch.minimum(q1(obs, u), q2(obs, u))).mean()
        actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        actor_opt.step()
        for p in critic_params:
            p.requires_grad_(True)

        logp = logp.detach()
        alpha_loss = -(log_alpha.detach() * (logp + cfg.target_entropy)).mean()
        log_alpha.grad = -(logp + cfg.target_entropy).mean()
        alpha_opt.step()
        return torch.stack([critic_loss.detach(), actor_loss.detach(), alpha_loss])

    modules = {
        **{"actor": actor, "q1": q1, "q2": q2, "q1_t": q1_t, "q2_t": q2_t},
        **{"log_alpha": log_alpha, "adam": "/".join(sorted(set(adam_kind)))},
    }
    return modules, update


def torch_load_jax_params(modules, actor_params, critic_params) -> None:
    """Copy flax parameters (kernels [in, out], critics stacked on axis 0) into the modules."""
    import torch

    t = lambda a: torch.from_numpy(np.array(a, np.float32))

    def load(linear, p):
        with torch.no_grad():
            linear.weight.copy_(t(p["kernel"]).T)
            linear.bias.copy_(t(p["bias"]))

    a = actor_params["params"]
    actor = modules["actor"]
    for i, layer in enumerate(actor.torso[::2]):
        load(layer, a["torso"][f"hidden_{i}"])
    load(actor.mean, a["mean"])
    load(actor.log_std, a["log_std"])
    c = critic_params["params"]["critics"]
    for j, (q, q_t) in enumerate([("q1", "q1_t"), ("q2", "q2_t")]):
        pick = jax.tree.map(lambda x, j=j: x[j], c)
        for name in (q, q_t):
            for i, layer in enumerate(modules[name].torso[::2]):
                load(layer, pick["torso"][f"hidden_{i}"])
            load(modules[name].out, pick["out"])


def torch_noise(keys: jax.Array, batch: int) -> np.ndarray:
    """The standard-normal draws jaxnav's `update(state, batch, key)` makes for each key:
    [k, 2 (next action, policy action), batch, 2]."""

    def one(key):
        return jnp.stack([jax.random.normal(k, (batch, ACTION_DIM)) for k in jax.random.split(key)])

    return np.asarray(jax.vmap(one)(keys))


def torch_inputs(data, keys) -> tuple:
    """The pre-sampled batches and noise as float32 torch tensors, each [k, ...]."""
    import torch

    t = lambda a: torch.from_numpy(np.array(a, np.float32))
    noise = torch_noise(keys, data.obs.shape[1])
    return (
        t(data.obs),
        t(data.action),
        t(data.reward),
        t(data.next_obs),
        t(data.terminated),
        t(noise),
    )


def torch_runner(update, inputs, repeats: int, flops: int, threads: int, extra: dict) -> Runner:
    """`k` calls of the torch `update` on the pre-sampled batches per timed call, in a plain
    Python loop under `torch` eager (or compiled) execution, with `threads` intra-op threads."""
    import torch

    k = inputs[0].shape[0]

    def call(acc):
        torch.set_num_threads(threads)  # the peers share one process
        for i in range(k):
            losses = update(*(x[i] for x in inputs))
        return acc + float(losses.sum())

    return Runner(
        n=int(inputs[0].shape[1]),
        steps=k,
        call=call,
        carry=0.0,
        repeats=repeats,
        report=lambda c: {"checksum_finite": math.isfinite(c)},
        extra={"flops_per_update": flops, **extra},
        may_fail=True,
    )


def torch_matmul_runner(batch: int, width: int, dots: int, repeats: int, threads: int) -> Runner:
    """torch's own float32 GEMM rate at the same shape, timed like `matmul_runner`: `dots`
    chained `torch.mm(x, w, out=...)` (two ping-pong buffers, no allocation), `threads`
    threads. It tells how fast the torch peer's matmuls could be, hence the most any
    implementation can gain over it by matmul speed alone."""
    import torch

    rng = np.random.default_rng(0)
    w = torch.from_numpy(np.linalg.qr(rng.normal(size=(width, width)))[0].astype(np.float32))
    bufs = [torch.from_numpy(rng.normal(size=(batch, width)).astype(np.float32)), None]
    bufs[1] = torch.empty_like(bufs[0])

    def call(acc):
        torch.set_num_threads(threads)
        with torch.no_grad():
            for i in range(dots):
                torch.mm(bufs[i % 2], w, out=bufs[(i + 1) % 2])
        return acc + float(bufs[dots % 2][0, 0])

    return Runner(
        n=batch,
        steps=dots,
        call=call,
        carry=0.0,
        repeats=repeats,
        report=lambda c: {"checksum_finite": math.isfinite(c)},
        extra={
            "shape": [[batch, width], [width, width]],
            "flops_per_dot": 2 * batch * width * width,
            "dots_per_call": dots,
            "threads": threads,
        },
        may_fail=True,
    )


def torch_equivalence(
    agent, cfg, env_cfg: EnvConfig, obs_dim: int, data, keys, threads: int
) -> dict:
    """One update from the same parameters, batch and noise in jaxnav and in the torch peer:
    the largest differences of the losses and of the updated parameters, beside the largest
    parameter change (evidence that the torch peer computes the same update)."""
    state = agent.init(jax.random.PRNGKey(0), obs_dim)
    names = ("actor", "q1", "q2")
    params = lambda mods: [p.detach().numpy().copy() for n in names for p in mods[n].parameters()]
    modules, update = torch_sac(cfg, env_cfg, obs_dim, threads)
    torch_load_jax_params(modules, state.actor_params, state.critic_params)
    before = params(modules)
    first = jax.tree.map(lambda x: x[:1], data), keys[:1]
    losses = update(*(x[0] for x in torch_inputs(*first))).double().numpy()
    new, m = jax.jit(agent.update)(state, jax.tree.map(lambda x: x[0], data), keys[0])
    ref_modules, _ = torch_sac(cfg, env_cfg, obs_dim, threads)
    torch_load_jax_params(ref_modules, new.actor_params, new.critic_params)
    got, ref = params(modules), params(ref_modules)
    jl = np.array([m["critic_loss"], m["actor_loss"], m["alpha_loss"]], np.float64)
    return {
        "losses": ["critic", "actor", "alpha"],
        "losses_jaxnav": jl.tolist(),
        "losses_torch": losses.tolist(),
        "max_abs_loss_diff": float(np.max(np.abs(jl - losses))),
        "max_abs_param_diff_after_update": max(
            float(np.max(np.abs(a - b))) for a, b in zip(got, ref, strict=True)
        ),
        "max_abs_param_change": max(
            float(np.max(np.abs(a - b))) for a, b in zip(ref, before, strict=True)
        ),
        "log_alpha_jaxnav": float(new.log_alpha),
        "log_alpha_torch": modules["log_alpha"].item(),
    }


def torch_status() -> tuple[Any, str | None, dict]:
    """(the torch module, None, settings), or (None, why the torch peer cannot run, settings).

    Before importing torch, OMP_WAIT_POLICY defaults to PASSIVE: torch's OpenMP threads
    otherwise spin at every barrier, and on a shared machine (more runnable threads than cores)
    that made 2-thread torch updates up to 100x slower here; set it yourself to override."""
    already = "torch" in sys.modules
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    settings = {
        "omp_wait_policy": os.environ["OMP_WAIT_POLICY"],
        "imported_before_bench": already,  # then the wait policy above may not apply
    }
    try:
        import torch
    except Exception as e:  # not installed (an optional peer) or broken
        reason = f"torch unavailable: {type(e).__name__}: {e} (optional: pip install torch)"
        return None, reason, settings
    return torch, None, {"version": torch.__version__, **settings}
