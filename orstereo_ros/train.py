"""Train ORStereo (rendered scenes, optionally real pairs with proxy labels): `python -m
orstereo_ros.train` (orstereo_ros.apps.train)."""

from __future__ import annotations

# First: apps.train sets OMP_WAIT_POLICY before torch loads.
from orstereo_ros.apps.train import build_parser, resolve_options, run_cli


def main(argv: list[str] | None = None) -> None:
    """Entry point: options from argv, then the saved run, then the defaults."""
    parser = build_parser()
    run_cli(parser, resolve_options(parser, argv))


if __name__ == '__main__':
    main()
