"""process_bag: offline stereo on recorded bags (orstereo_ros.apps.process_bag; see --help)."""

from __future__ import annotations

import sys

from orstereo_ros.apps.process_bag import build_parser, options_from_args, run_cli
from orstereo_ros.errors import ConfigError


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (2: bad arguments)."""
    args = build_parser().parse_args(argv)
    try:
        options = options_from_args(args)
    except ConfigError as err:
        print(f'process_bag: {err}', file=sys.stderr)
        return 2
    return run_cli(args, options)


if __name__ == '__main__':
    sys.exit(main())
