"""Experiment: the default train.py with training starts and goals at another spawn_margin.

    python docs/experiments/near_wall_spawn_margin.py 0.0 /tmp/runs/margin0
    python eval.py --actor /tmp/runs/margin0/actor.npz --map maps/train_small.yaml \
        --map maps/train_medium.yaml --map maps/train_large.yaml --trials 200

(eval.py draws the usual pairs: its EnvConfig keeps the default margin.) Result in README (measured
with the horizon-10 preset of the time: add `--delayed-horizon 10` to repeat it).
"""

import sys

import jaxnav.cli_train as T
import jaxnav.config as C

orig = C.EnvConfig


def patched(*a, **k):
    k.setdefault("spawn_margin", float(sys.argv[1]))
    return orig(*a, **k)


C.EnvConfig = patched
sys.exit(T.main(["--out", sys.argv[2], "--eval-trials", "0"]))
