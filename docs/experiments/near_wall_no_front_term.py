"""Experiment: the default train.py with `ours` minus its forward-clearance term (G/d + v - |w|).

    python docs/experiments/near_wall_no_front_term.py /tmp/runs/nofront
    python eval.py --actor /tmp/runs/nofront/actor.npz --map maps/train_small.yaml \
        --map maps/train_medium.yaml --map maps/train_large.yaml --trials 200

Result in README (measured
with the horizon-10 preset of the time: add `--delayed-horizon 10` to repeat it).
"""

import sys

import jax.numpy as jnp

import jaxnav.cli_train as T
from jaxnav import rewards as R


def ours_nofront(inputs, c):
    d = jnp.maximum(inputs.distance, R.D_EPS)
    otherwise = inputs.gain / d + R._speed_term(inputs)
    return R.outcome_reward(
        inputs,
        otherwise,
        r_arrive=c["r_arrive"],
        r_collision=c["r_collision"],
        r_timeout=c["r_timeout"],
    )


OURS = R.get_reward("ours")  # its terminal rewards, without the front-beam indices
R.register_reward(
    "ours_nofront",
    ours_nofront,
    timeout_is_terminal=OURS.timeout_is_terminal,
    constants={k: OURS.constants[k] for k in ("r_arrive", "r_collision", "r_timeout")},
)
sys.exit(T.main(["--reward", "ours_nofront", "--out", sys.argv[1], "--eval-trials", "0"]))
