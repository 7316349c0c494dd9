"""evaluate: stereo backends side by side on scenes with GT (orstereo_ros.apps.evaluate)."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from orstereo_ros.apps.evaluate import build_parser, engine_settings, run_cli
from orstereo_ros.errors import OrstereoError


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; prints the Markdown table, returns the exit status (2: bad arguments)."""
    args = build_parser().parse_args(argv)
    try:
        backends, options = engine_settings(args)
    except OrstereoError as err:
        print(f'error: {err}', file=sys.stderr)
        return 2
    return run_cli(args, backends, options)


if __name__ == '__main__':
    sys.exit(main())
