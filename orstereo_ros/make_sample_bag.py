"""make_sample_bag: a bag of rectified stereo pairs with GT (orstereo_ros.apps.make_sample_bag)."""

from __future__ import annotations

import sys

from orstereo_ros.apps.make_sample_bag import build_parser, run_cli


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    return run_cli(build_parser().parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
