"""`python -m jaxnav.bench NAME [flags]`: run benchmark NAME's `main` with the flags."""

from __future__ import annotations

import sys
from collections.abc import Callable

from jaxnav.bench import env, gpu, learner, parallelism, parts, scaling, seeds, soak
from jaxnav.bench import eval as eval_bench

BENCHMARKS: dict[str, Callable[[list[str]], int]] = {
    "env": env.main,
    "learner": learner.main,
    "eval": eval_bench.main,
    "gpu": gpu.main,
    "parallelism": parallelism.main,
    "parts": parts.main,
    "scaling": scaling.main,
    "seeds": seeds.main,
    "soak": soak.main,
}
"""Benchmark name -> its `main(argv) -> exit status`."""


def usage() -> str:
    """The names, each with the first line of its module's docstring."""
    width = max(map(len, BENCHMARKS))
    lines = [
        f"  {name:<{width}}  {sys.modules[main.__module__].__doc__.splitlines()[0]}"
        for name, main in BENCHMARKS.items()
    ]
    return "\n".join(
        [
            "usage: python -m jaxnav.bench NAME [flags]   (python -m jaxnav.bench NAME --help)",
            "",
            "Each benchmark prints one JSON document on stdout. Benchmarks:",
            *lines,
        ]
    )


def main(argv: list[str]) -> int:
    """Dispatch `NAME [flags]` to the benchmark's `main`; usage on -h/--help, status 2 on a
    missing or unknown name."""
    if argv and argv[0] in ("-h", "--help"):
        print(usage())
        return 0
    if not argv or argv[0] not in BENCHMARKS:
        problem = f"unknown benchmark {argv[0]!r}" if argv else "no benchmark named"
        print(f"{usage()}\n\npython -m jaxnav.bench: error: {problem}", file=sys.stderr)
        return 2
    return BENCHMARKS[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
