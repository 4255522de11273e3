"""`python -m jaxnav.maps inspect MAP [--out PREVIEW.png] [--radius R]`: print what a map file
holds and how it was read, and draw a preview (`jaxnav.maps.inspection`). MAP is a YAML path or
a bundled map name, optionally with `:unknown=obstacle`. Exit status 2 on a bad map."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from jaxnav.config import EnvConfig
from jaxnav.maps import MapError
from jaxnav.maps.inspection import (
    PREVIEW_CLASSES,
    format_report,
    inspect_map,
    write_inspection_preview,
)


def main(argv: Sequence[str] | None = None) -> int:
    """Parse argv, print the report (and the preview's path); returns the exit status."""
    parser = argparse.ArgumentParser(prog="python -m jaxnav.maps", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    inspect = commands.add_parser("inspect", help="report on a map file and draw a preview")
    inspect.add_argument("map", help="map YAML, or a bundled name such as test_3")
    inspect.add_argument("--out", help="preview PNG to write (default: STEM_preview.png here)")
    inspect.add_argument(
        "--radius", type=float, default=EnvConfig().radius, help="robot radius in metres"
    )
    args = parser.parse_args(argv)
    try:
        report, m = inspect_map(args.map, radius=args.radius)
    except (MapError, ValueError) as err:
        print(f"{parser.prog}: error: {err}", file=sys.stderr)
        return 2
    print(format_report(report))
    out = write_inspection_preview(report, m, args.out or f"{report.name}_preview.png")
    print(f"{'preview':<11} {out}")
    print(f"{'colours':<11} " + "; ".join(f"{c}: {what}" for _, _, c, what in PREVIEW_CLASSES))
    return 0


if __name__ == "__main__":
    sys.exit(main())
