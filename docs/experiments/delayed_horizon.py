"""Experiment: the default train.py with terminal rewards spread over fewer stored transitions
(`TrainConfig.delayed_horizon`, 10 in SPEC §7) -- a shorter reach of the collision penalty
back along the path, i.e. less learned aversion to approaching walls.

    python docs/experiments/delayed_horizon.py HORIZON /tmp/runs/dh5 [--seed 1]

Result in README.
"""

import dataclasses
import sys

import jaxnav.cli_train as T

horizon = int(sys.argv[1])
_build = T.build_config


def build_config(args):
    return dataclasses.replace(_build(args), delayed_horizon=horizon)


T.build_config = build_config
sys.exit(T.main(["--out", sys.argv[2], *sys.argv[3:]]))
