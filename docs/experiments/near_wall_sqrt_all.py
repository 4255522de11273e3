"""Experiment: the default train.py with the goal distance observed as sqrt(min(d, 20) / 20)
and the 57 LiDAR minima as their square roots (more resolution near the goal and the walls);
evaluated at the end of the same process (an exported actor.npz would be fed the unchanged
observation by eval.py).

    python docs/experiments/near_wall_sqrt_all.py /tmp/runs/sqrtall [--seed 1]

Result in README.
"""

import sys

import jax.numpy as jnp

import jaxnav.cli_train as T
from jaxnav import env as E
from jaxnav.sim.kinematics import wrap_angle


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
    return jnp.concatenate([head, jnp.sqrt(lidar_min)]).astype(jnp.float32)


E.NavEnv._observe = _observe
sys.exit(T.main(["--out", sys.argv[1], *sys.argv[2:]]))
