"""Evaluate a trained policy by the §8 protocol: `python eval.py --run RUN_DIR` or
`python eval.py --actor actor.npz --map MAP.yaml [--map ...]`; see `python eval.py --help`.

Writes {"maps": {stem: EvalRecord}, "provenance": {...}} as JSON (RUN_DIR/eval.json by default)
and prints a Markdown table; bad input exits with status 2. The work is `jaxnav.cli.eval`.
"""

from __future__ import annotations

import sys

from jaxnav.cli.eval import main

if __name__ == "__main__":
    sys.exit(main())
