"""process_bag: offline stereo on recorded bags (no DDS); writes disparity, occlusion, points2.

    python -m orstereo_ros.process_bag flight_bag -o flight_depth --backend sgbm
    python -m orstereo_ros.process_bag flights/ -o depth/      # every bag in a folder

Exit status: 0 when every frame of every bag was processed, 1 when any frame failed, images
stayed unpaired or a bag is damaged (its readable part is still processed and written),
2 for bad arguments.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path
from typing import Any

from orstereo_ros.bag.metadata import METADATA_FILE
from orstereo_ros.bag.process import ProcessOptions, ProcessSummary, process_bag
from orstereo_ros.errors import OrstereoError


def _option(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition('=')
    if not sep or not key:
        raise argparse.ArgumentTypeError(f'expected KEY=VALUE, got {text!r}')
    for cast in (int, float):
        try:
            return key, cast(value)
        except ValueError:
            pass
    return key, {'true': True, 'false': False}.get(value.lower(), value)


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface."""
    p = argparse.ArgumentParser(prog='process_bag', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('inputs', nargs='+', help='bags (folder or .mcap), or folders of bags')
    p.add_argument('-o', '--output', help="output bag (one input) or folder (several); default "
                   "'<input>_depth' beside each input")
    p.add_argument('--backend', default='sgbm', help="'sgbm', 'orstereo', ... (default sgbm)")
    p.add_argument('--max-disparity', type=float, default=None,
                   help='search range in px (backend option and DisparityImage max)')
    p.add_argument('--weights', help='orstereo weights file')
    p.add_argument('--device', help="orstereo device: 'auto', 'cpu', 'cuda'")
    p.add_argument('--option', type=_option, action='append', default=[], metavar='KEY=VALUE',
                   help='extra backend option, e.g. patch_size=512 (repeatable)')
    p.add_argument('--left-image', help='left image topic (default: found automatically)')
    p.add_argument('--right-image', help='right image topic')
    p.add_argument('--left-info', help='left camera_info topic (default: image sibling)')
    p.add_argument('--right-info', help='right camera_info topic')
    p.add_argument('--slop', type=float, default=0.0,
                   help='pair left/right stamps within this many seconds (default exact)')
    p.add_argument('--inputs-copied', choices=['none', 'stereo', 'all'], default='stereo',
                   dest='copied', help='input topics copied to the output (default stereo)')
    p.add_argument('--no-points', action='store_true', help='do not write points2')
    p.add_argument('--avoid-point-cloud-padding', action='store_true',
                   help='16/12 bytes per point instead of 32/16')
    p.add_argument('--no-color', action='store_true', help='points2 without rgb')
    p.add_argument('--stride', type=int, default=1, help='points2 decimation (default 1)')
    p.add_argument('--unorganized', action='store_true', help='points2 with valid points only')
    p.add_argument('--occlusion-threshold', type=float, default=0.5,
                   help='drop cloud points more likely occluded than this (default 0.5)')
    p.add_argument('--compression', choices=['none', 'zstd', 'lz4'], default='zstd')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    return p


def _is_bag(path: Path) -> bool:
    return path.suffix == '.mcap' and path.is_file() or (path / METADATA_FILE).is_file() or (
        path.is_dir() and any(path.glob('*.mcap')))


def expand_inputs(inputs: list[str]) -> list[Path]:
    """Bags named directly, plus the bags one level inside folders that are not bags."""
    found: list[Path] = []
    for name in inputs:
        path = Path(name)
        if _is_bag(path):
            found.append(path)
        elif path.is_dir():
            inner = sorted(p for p in path.iterdir() if _is_bag(p))
            if not inner:
                raise OrstereoError(f'{path} is neither a bag nor a folder of bags')
            found.extend(inner)
        else:
            raise OrstereoError(f'no such bag: {path}')
    return found


def _output_for(bag: Path, output: str | None, several: bool) -> Path:
    name = bag.stem if bag.suffix == '.mcap' else bag.name
    if output is None:
        return bag.with_name(f'{name}_depth{".mcap" if bag.suffix == ".mcap" else ""}')
    return Path(output) / f'{name}_depth' if several else Path(output)


def _terminate(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f'signal {signum}')


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = build_parser().parse_args(argv)
    backend_options = dict(args.option)
    for key in ('weights', 'device'):
        if getattr(args, key) is not None:
            backend_options[key] = getattr(args, key)
    options = ProcessOptions(
        backend=args.backend, backend_options=backend_options,
        max_disparity=args.max_disparity, inputs=args.copied, point_cloud=not args.no_points,
        padded=not args.avoid_point_cloud_padding, use_color=not args.no_color,
        stride=args.stride, organized=not args.unorganized,
        occlusion_threshold=args.occlusion_threshold, slop_ns=round(args.slop * 1e9),
        compression=args.compression, progress=not args.no_progress)
    topics = {'left_image': args.left_image, 'right_image': args.right_image,
              'left_info': args.left_info, 'right_info': args.right_info}
    # SIGTERM unwinds like Ctrl-C, so that output bags are finished, not left without summary.
    signal.signal(signal.SIGTERM, _terminate)
    try:
        bags = expand_inputs(args.inputs)
    except OrstereoError as err:
        print(f'process_bag: {err}', file=sys.stderr)
        return 2
    several = len(bags) > 1
    summaries: list[ProcessSummary] = []
    status = 0
    backend = None
    for bag in bags:
        out = _output_for(bag, args.output, several)
        try:
            if backend is None:
                from orstereo_ros.engine import create_backend

                opts = dict(backend_options)
                if args.max_disparity is not None:
                    opts.setdefault('max_disparity', int(-(-args.max_disparity // 1)))
                backend = create_backend(args.backend, **opts)
            summary = process_bag(bag, out, options, backend=backend, topics=topics,
                                  log=lambda text: print(text, file=sys.stderr))
        except OrstereoError as err:
            print(f'process_bag: {bag}: {err}', file=sys.stderr)
            status = 1
            continue
        except KeyboardInterrupt:
            print(f'process_bag: interrupted; {out} was closed with what was written',
                  file=sys.stderr)
            return 130
        summaries.append(summary)
        for error in summary.errors:
            print(f'process_bag: {bag}: {error}', file=sys.stderr)
        print(summary.line())
        if not summary.ok:
            status = 1
    if several:
        frames = sum(s.frames for s in summaries)
        failures = sum(s.failures for s in summaries)
        seconds = [t for s in summaries for t in s.seconds]
        mean = sum(seconds) / len(seconds) if seconds else 0.0
        print(f'total: {len(summaries)}/{len(bags)} bags, {frames} frames, {failures} failures, '
              f'{mean:.3f} s/frame')
    return status


if __name__ == '__main__':
    sys.exit(main())
