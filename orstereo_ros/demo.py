"""The README's demo: the sample bag through the live stereo_node (orstereo_ros.apps.demo)."""

from __future__ import annotations

import sys

from orstereo_ros.apps.demo import build_parser, run_cli


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    return run_cli(build_parser().parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
