"""`python -m jaxnav.experiments ...` (see `jaxnav.experiments.cli`)."""

import sys

from jaxnav.experiments.cli import main
from jaxnav.experiments.runner import use_fast_compile

if __name__ == "__main__":
    # The command line only: in-process callers of main() keep their XLA settings.
    if {"tiny", "--scale=tiny"} & set(sys.argv[1:]):
        use_fast_compile()
    sys.exit(main())
