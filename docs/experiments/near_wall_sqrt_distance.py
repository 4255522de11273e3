"""Experiment: the default preset with the goal distance observed as sqrt(min(d, 20) / 20)
(more resolution near the goal) instead of min(d, 20) / 20, and with `--lidar-too` the 57 LiDAR
minima as their square roots as well (more resolution near walls); evaluated at the end of the
same process (an exported actor.npz would be fed the unchanged observation by eval.py).

    python docs/experiments/near_wall_sqrt_distance.py /tmp/runs/sqrtd [--seed 1]
    python docs/experiments/near_wall_sqrt_distance.py /tmp/runs/sqrtall --lidar-too

Another observation is no setting, so this replaces the env's `_observe` before training
through the Python API. Results in docs/results.md (measured with the horizon-10 preset of the
time: pass `delayed_horizon=10` to repeat them).
"""

import sys

import jax.numpy as jnp

from jaxnav import env as E
from jaxnav.config import PRESETS
from jaxnav.run.loop import start
from jaxnav.sim.kinematics import wrap_angle

LIDAR_TOO = "--lidar-too" in sys.argv
SEED = int(sys.argv[sys.argv.index("--seed") + 1]) if "--seed" in sys.argv else 0


def _observe(self, pose, goal, velocity, lidar_min, params):
    rng = self.cfg.max_range
    delta = goal - pose[:2]
    dist = jnp.linalg.norm(delta)
    bearing = wrap_angle(jnp.arctan2(delta[1], delta[0]) - pose[2])
    head = jnp.stack(
        [
            jnp.sqrt(jnp.minimum(dist, rng) / rng),
            bearing / jnp.pi,
            velocity[0] / params.v_max,
            velocity[1] / params.w_max,
        ]
    )
    return jnp.concatenate([head, jnp.sqrt(lidar_min) if LIDAR_TOO else lidar_min]).astype(
        jnp.float32
    )


E.NavEnv._observe = _observe
default = PRESETS["default"]
sys.exit(start(default.train.replace(seed=SEED), default.run.replace(out=sys.argv[1])))
