"""Adapt the network to your own flights without ground truth: `python -m orstereo_ros.adapt`
(orstereo_ros.apps.adapt)."""

from __future__ import annotations

import sys

# First: apps.adapt sets OMP_WAIT_POLICY before torch loads.
from orstereo_ros.apps.adapt import main as _main


def main(argv: list[str] | None = None) -> int:
    """Entry point: exit status 0 adapted, 1 rejected by the guard, 2 bad input."""
    return _main(argv)


if __name__ == '__main__':
    sys.exit(main())
