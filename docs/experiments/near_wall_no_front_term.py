"""Experiment: the default preset with `ours` minus its forward-clearance term (G/d + v - |w|).

    python docs/experiments/near_wall_no_front_term.py /tmp/runs/nofront
    python eval.py --actor /tmp/runs/nofront/actor.npz --map maps/train_small.yaml \
        --map maps/train_medium.yaml --map maps/train_large.yaml --trials 200

A reward of one's own: registered under a new name, then trained through the Python API with
every other setting of the default preset. Results in docs/results.md (measured with the
horizon-10 preset of the time: pass `delayed_horizon=10` to repeat them).
"""

import sys

import jax.numpy as jnp

from jaxnav import rewards as R
from jaxnav.config import PRESETS
from jaxnav.run.loop import start


def ours_nofront(inputs, c):
    d = jnp.maximum(inputs.distance, R.D_EPS)
    otherwise = inputs.gain / d + inputs.v - jnp.abs(inputs.omega)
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
default = PRESETS["default"]
cfg = default.train.replace(env=default.train.env.replace(reward="ours_nofront"))
sys.exit(start(cfg, default.run.replace(out=sys.argv[1], eval_trials=0), preset="default"))
