"""Train a LiDAR navigation policy with SAC or TD3: `python train.py [--preset ...] [flags]`.

Writes a run folder: config.json, metrics.csv (deterministic content), timing.csv (wall-clock),
checkpoints/, actor.npz, learning_curve.png and summary.json (evaluation on the training maps).
"""

from __future__ import annotations

import sys

from jaxnav.cli_train import main

if __name__ == "__main__":
    sys.exit(main())
