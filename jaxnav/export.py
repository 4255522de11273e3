"""Export a trained actor to `actor.npz` for `jaxnav.policy_numpy.NumpyPolicy` (robots without JAX).

The format (key names, `FORMAT_VERSION`) is defined in `jaxnav.policy_numpy`; this module writes
it from flax actor parameters (`jaxnav.agents.networks`: `params/torso/hidden_i`, then
`params/mean` for SAC or `params/out` for TD3) and computes the run's `param_checksum`.
"""

from __future__ import annotations

import hashlib
import math
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jaxnav.config import AgentConfig, EnvConfig
from jaxnav.fileio import atomic_write
from jaxnav.policy_numpy import FORMAT_VERSION, METADATA_KEYS, beam_angles, layer_keys
from jaxnav.policy_numpy import weights_checksum as _weights_checksum
from jaxnav.types import Params

HEADS = {"sac": "mean", "td3": "out"}
"""The actor head exported per algorithm (SAC's `log_std` head is not: the policy is greedy)."""

OPTIONAL_KEYS = (
    "goal_radius",
    "control_dt",
    "robot_radius",
    "obs_description",
    "obs_history",
    "history_stride",
    "obs_clearance",
)
"""Metadata also written but not required by the loader (`obs_history` and `history_stride`
read as 1 when absent, `obs_clearance` as 0)."""

OBS_DESCRIPTION = (
    "[min(d,R)/R, bearing/pi, v/v_max, omega/w_max, group minima of range/R]; "
    "bearing = goal angle in the robot frame wrapped to (-pi, pi]"
)
CLEARANCE_DESCRIPTION = OBS_DESCRIPTION.replace(
    "group minima of range/R", "group minima of max(range - robot_radius, 0)/R"
)
HISTORY_DESCRIPTION = (
    "; then the observations history_stride, 2 history_stride, ... control steps before, "
    "obs_history in all, the episode's first one before its start"
)

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def param_checksum(params: Params) -> str:
    """SHA-256 hex of the leaves in `jax.tree_util.tree_leaves` order as little-endian float32."""
    digest = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(params):
        digest.update(np.ascontiguousarray(np.asarray(leaf), dtype="<f4").tobytes())
    return digest.hexdigest()


def actor_layers(actor_params: Params, algo: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """The actor's (kernel [in, out], bias [out]) float32 layers: hidden in order, then the head."""
    if algo not in HEADS:
        raise ValueError(f"algo must be one of {tuple(HEADS)}, got {algo!r}")
    p = actor_params["params"] if "params" in actor_params else actor_params
    head = HEADS[algo]
    if "torso" not in p or head not in p:
        raise ValueError(
            f"actor params for {algo!r} need 'torso' and {head!r} entries, got {sorted(p)}"
        )
    torso = p["torso"]
    indices = []
    for name in torso:
        m = re.fullmatch(r"hidden_(\d+)", name)
        if m is None:
            raise ValueError(f"unexpected torso entry {name!r} (expected hidden_0, hidden_1, ...)")
        indices.append(int(m.group(1)))
    if sorted(indices) != list(range(len(indices))):
        raise ValueError(f"torso layers must be hidden_0..hidden_{len(indices) - 1}, got {indices}")
    dense = [torso[f"hidden_{i}"] for i in sorted(indices)] + [p[head]]
    layers = []
    for i, d in enumerate(dense):
        kernel = np.asarray(jax.device_get(d["kernel"]), dtype=np.float32)
        bias = np.asarray(jax.device_get(d["bias"]), dtype=np.float32)
        if kernel.ndim != 2 or bias.shape != (kernel.shape[1],):
            raise ValueError(f"layer {i}: kernel {kernel.shape} and bias {bias.shape} do not match")
        if i and kernel.shape[0] != layers[-1][0].shape[1]:
            raise ValueError(f"layer {i}: kernel {kernel.shape} does not follow the layer before")
        if not (np.all(np.isfinite(kernel)) and np.all(np.isfinite(bias))):
            raise ValueError(f"layer {i} holds non-finite weights; refusing to export")
        layers.append((kernel, bias))
    return layers


def _extra_arrays(extra: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """User metadata as plain arrays; rejects reserved or odd names and object data."""
    reserved = set(METADATA_KEYS) | set(OPTIONAL_KEYS) | {"file", "allow_pickle"}
    out = {}
    for key, value in extra.items():
        if not isinstance(key, str) or not _NAME.match(key) or key in reserved:
            raise ValueError(f"extra_metadata key {key!r} is reserved or not an identifier")
        if re.match(r"^layer\d+_", key):
            raise ValueError(f"extra_metadata key {key!r} collides with the layer names")
        arr = np.asarray(value)
        if arr.dtype.kind not in "biufcSU":
            raise ValueError(
                f"extra_metadata[{key!r}] must be numeric or text, got dtype {arr.dtype}"
            )
        out[key] = arr
    return out


def export_arrays(
    actor_params: Params,
    agent_cfg: AgentConfig,
    env_cfg: EnvConfig,
    extra_metadata: Mapping[str, Any] | None = None,
) -> dict[str, np.ndarray]:
    """Everything `export_actor` writes, as a dict of plain arrays."""
    layers = actor_layers(actor_params, agent_cfg.algo)
    hidden = [k.shape[1] for k, _ in layers[:-1]]
    if tuple(hidden) != tuple(agent_cfg.hidden):
        raise ValueError(f"actor hidden widths {hidden} differ from agent_cfg {agent_cfg.hidden}")
    if layers[0][0].shape[0] != env_cfg.obs_dim:
        raise ValueError(
            f"actor reads {layers[0][0].shape[0]} inputs but env_cfg.obs_dim is {env_cfg.obs_dim}"
        )
    if layers[-1][0].shape[1] != 2:
        raise ValueError(f"actor head has {layers[-1][0].shape[1]} outputs, expected 2")
    f64 = lambda x: np.asarray(x, np.float64)
    i64 = lambda x: np.asarray(x, np.int64)
    v_max, w_max, rng = float(env_cfg.v_max), float(env_cfg.w_max), float(env_cfg.max_range)
    arrays: dict[str, np.ndarray] = {}
    for i, (kernel, bias) in enumerate(layers):
        k_key, b_key = layer_keys(i)
        arrays[k_key], arrays[b_key] = kernel, bias
    arrays.update(
        format_version=i64(FORMAT_VERSION),
        algo=np.asarray(agent_cfg.algo, dtype="<U8"),
        obs_dim=i64(env_cfg.obs_dim),
        hidden=i64(hidden),
        v_max=f64(v_max),
        w_max=f64(w_max),
        obs_max_range=f64(rng),
        obs_head_divisors=f64([rng, math.pi, v_max, w_max]),
        action_low=f64([0.0, -w_max]),
        action_high=f64([v_max, w_max]),
        num_beams=i64(env_cfg.num_beams),
        fov_deg=f64(env_cfg.fov_deg),
        beam_group=i64(env_cfg.beam_group),
        beam_angles_rad=beam_angles(env_cfg.num_beams, env_cfg.fov_deg),
        param_checksum=np.asarray(param_checksum(actor_params).encode("ascii"), dtype="S64"),
        weights_checksum=np.asarray(
            _weights_checksum(a for layer in layers for a in layer).encode("ascii"), dtype="S64"
        ),
        goal_radius=f64(env_cfg.goal_radius),
        control_dt=f64(env_cfg.control_dt),
        robot_radius=f64(env_cfg.radius),
        obs_history=i64(env_cfg.obs_history),
        history_stride=i64(env_cfg.history_stride),
        obs_clearance=i64(env_cfg.obs_clearance),
        obs_description=np.asarray(
            (CLEARANCE_DESCRIPTION if env_cfg.obs_clearance else OBS_DESCRIPTION)
            + (HISTORY_DESCRIPTION if env_cfg.obs_history > 1 else "")
        ),
    )
    arrays.update(_extra_arrays(extra_metadata or {}))
    return arrays


def export_actor(
    actor_params: Params,
    agent_cfg: AgentConfig,
    env_cfg: EnvConfig,
    path: str | Path,
    extra_metadata: Mapping[str, Any] | None = None,
) -> Path:
    """Write `actor.npz` (weights + metadata arrays) atomically; returns the file's path.

    `path` is the file, or an existing directory (then `path / "actor.npz"`). The algorithm and
    layer widths come from `agent_cfg`; the action bounds (those `Agent.policy` was built with),
    observation scaling and beam layout from `env_cfg`. `extra_metadata` adds plain numeric/text
    arrays under their own names.
    """
    arrays = export_arrays(actor_params, agent_cfg, env_cfg, extra_metadata)
    path = Path(path)
    if path.is_dir():
        path = path / "actor.npz"
    return atomic_write(path, lambda f: np.savez(f, allow_pickle=False, **arrays), binary=True)


def layers_params(layers: Sequence[tuple[np.ndarray, np.ndarray]]) -> dict:
    """Dense layers (kernel [in, out], bias [out]; hidden ones, then the 2-output head) as the
    flax variables of `jaxnav.agents.networks.DeterministicActor`."""
    import jax.numpy as jnp

    dense = lambda k, b: {
        "kernel": jnp.asarray(k, jnp.float32),
        "bias": jnp.asarray(b, jnp.float32),
    }
    torso = {f"hidden_{i}": dense(k, b) for i, (k, b) in enumerate(layers[:-1])}
    return {"params": {"torso": torso, "out": dense(*layers[-1])}}


def layers_policy(hidden: Sequence[int], v_max: float, w_max: float) -> Callable:
    """`policy(params, obs [B, obs_dim]) -> actions [B, 2]` for `layers_params` weights.

    The one forward pass behind both sources: the agents' actor network followed by the squash
    v = v_max sigmoid(z0), omega = w_max tanh(z1), i.e. `Agent.policy` of TD3 and, on the
    exported mean head, of SAC (what `NumpyPolicy` computes in NumPy).
    """
    from jaxnav.agents.networks import DeterministicActor, squash

    net = DeterministicActor(tuple(int(h) for h in hidden))

    def policy(params, obs):
        return squash(net.apply(params, obs), v_max, w_max)

    return policy


def exported_env_config(policy: Any, max_steps: int) -> EnvConfig:
    """The simulator an exported actor (a `NumpyPolicy`) was trained for, from its metadata:
    action bounds, LiDAR range and beam layout, goal radius and control period; the other
    fields are EnvConfig's defaults. ValueError naming the field when the metadata gives an
    invalid simulator or one whose observation scaling or beam spread differs from the file's."""
    spec, meta = policy.spec, policy.metadata
    layout = dict(
        v_max=spec.v_max,
        w_max=spec.w_max,
        max_range=spec.max_range,
        num_beams=spec.num_beams,
        beam_group=spec.beam_group,
        fov_deg=float(meta["fov_deg"]),
        obs_history=spec.obs_history,
        history_stride=spec.history_stride,
        obs_clearance=spec.clearance_radius > 0,
    )
    for key in ("goal_radius", "control_dt"):
        if key in meta and np.asarray(meta[key]).shape == ():
            layout[key] = float(meta[key])
    try:
        cfg = EnvConfig(max_steps=max_steps, **layout)
    except ValueError as err:
        raise ValueError(f"metadata gives an invalid simulator: {err}") from err
    want = np.array([cfg.max_range, math.pi, cfg.v_max, cfg.w_max])
    if not np.allclose(spec.head_divisors, want, rtol=1e-6):
        raise ValueError(
            f"obs_head_divisors {spec.head_divisors.tolist()} differ from the simulator's "
            f"observation scaling {want.tolist()}"
        )
    if not np.allclose(spec.beam_angles, beam_angles(cfg.num_beams, cfg.fov_deg), atol=1e-6):
        raise ValueError("beam_angles_rad are not the simulator's even spread")
    return cfg
