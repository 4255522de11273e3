"""Train a LiDAR navigation policy with SAC or TD3: `python train.py [--preset ...] [flags]`.

Writes a run folder: config.json, metrics.csv (deterministic content), timing.csv (wall-clock),
checkpoints/, actor.npz, learning_curve.png and summary.json (evaluation on the training maps).
See `python train.py --help`.
"""

from __future__ import annotations

import sys

from jaxnav.cli.train import main

if __name__ == "__main__":
    sys.exit(main())
