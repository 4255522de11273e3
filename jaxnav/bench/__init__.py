"""Benchmarks of jaxnav, run as ``python -m jaxnav.bench NAME [flags]``; each prints ONE JSON
document on stdout (progress and library chatter go to stderr).

- ``env`` (`jaxnav.bench.env`): robot-steps/s of the full env step, jaxnav beside the NumPy
  reference and JaxMARL's JaxNav, plus compile time and memory;
- ``learner`` (`jaxnav.bench.learner`): SAC gradient updates/s and GFLOP/s, beside the
  same-shape matmul rate and PyTorch (`jaxnav.bench.torch_peer`);
- ``eval`` (`jaxnav.bench.eval`): wall-clock of the evaluation protocol in its worst case;
- ``gpu`` (`jaxnav.bench.gpu`): the accelerator check, env speed and time to 90 % on test_1;
- ``scaling`` (`jaxnav.bench.scaling`): training throughput against devices and robots;
- ``soak`` (`jaxnav.bench.soak`): a random-action soak over every bundled map, counting broken
  invariants (exit status 1 when any).

Each module has `main(argv) -> int`; `jaxnav.bench.__main__` dispatches to them.
`jaxnav.bench.common` (provenance, output, parser) and `jaxnav.bench.timing` (round-robin
timing) are what they share. The library never imports this package.

    python -m jaxnav.bench --help        # the names, one line each
    python -m jaxnav.bench env --help    # one benchmark's flags
"""
