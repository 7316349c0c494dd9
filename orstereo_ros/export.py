"""export: ONNX models of a checkpoint for runtime onnxruntime (orstereo_ros.apps.export)."""

from __future__ import annotations

import sys

from orstereo_ros.apps.export import build_parser, run_cli


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (2: bad arguments, 1: failed or too far off)."""
    return run_cli(build_parser().parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
