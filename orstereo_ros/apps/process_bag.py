"""process_bag: offline stereo on recorded bags (no DDS): disparity, occlusion, points2, depth.

    python -m orstereo_ros.process_bag flight_bag -o flight_depth --backend sgbm
    python -m orstereo_ros.process_bag flights/ -o depth/      # every bag in a folder
    python -m orstereo_ros.process_bag flights/ --out depth/ --ray [--address auto]
    python -m orstereo_ros.process_bag flight_bag --params-file config/orstereo.yaml

The backend, its settings, the outputs' options and the synchronizer are the node's
parameters, with the node's defaults (backend orstereo): --params-file (the node's YAML) and
-p NAME:=VALUE, then the flags (--backend, --weights, --device, --max-disparity, --stride,
--no-color, --slop, ...), checked as the node checks them. Each frame goes through the node's
frame processor (ros/pipeline/processor.py), so a bag gives what the node publishes for it.
The search range (max_disparity, or min_disparity + disparity_range) is also the
DisparityImage max_disparity.

With --ray each bag (or each --window-seconds window of a bag: the parts '<name>_0.mcap',
'<name>_1.mcap', ... of one rosbag2 split bag, each committed on its own) is a Ray task: a local
Ray on this machine's CPUs, the cluster at --address, or, in a `ray job submit` job, its
cluster (RAY_ADDRESS). Inputs and outputs may be s3:// URIs (with --ray: each task copies its
bag from the store to local scratch, processes it there, uploads the output, then commits it);
credentials and endpoint come the standard way (AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY,
AWS_PROFILE, AWS_ENDPOINT_URL for MinIO or Ceph). A task whose worker dies or raises is retried
--retries times; the other bags go on meanwhile.

Each finished output gets a commit marker beside it ('<output>.commit.json', written last):
the input's identity (each file's size and ETag or mtime), the settings that change outputs,
the backend, the weights' SHA-256 and the package version. A rerun skips an output only when
its marker matches this run and says why it redoes the others (no marker, input changed,
settings changed: max_disparity 16 -> 32, ...); --overwrite redoes them all. An unfinished
output of process_bag (interrupted, partial) is removed and redone. '<output>.lock' claims an
output while a run (in-process or --ray) works on it: a second run leaves it alone.

Bare .mcap files in a folder are separate bags; a folder is one (split) bag when it has a
metadata.yaml, or only rosbag2-named files '<folder>_0.mcap', '<folder>_1.mcap', .... Bags found
inside a folder that are outputs of process_bag (custom_data 'orstereo_ros.output') are
skipped, so a rerun does not process its own outputs.

Exit status: 0 when every frame of every bag was processed (or was already); 1 when any frame
failed, a message could not be decoded, images stayed unpaired, images were recorded twice
(duplicates: each frame is processed once, and they are not counted as failures), an input
topic could not be copied, a bag is damaged (a file its metadata.yaml lists is missing
included) or cannot be written (each is named; the other bags are processed), or the
--summary cannot be written; 2 for bad arguments (an --output that is an input or
holds one, included) or nothing to process; 130 on SIGINT/SIGTERM (orstereo_ros.signals:
the first stops after the frame in flight, a second drops that frame instead; the bag under
way is finished with the frames processed so far, marked 'orstereo_ros.status: interrupted').
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import time
import traceback
from collections.abc import Iterator
from pathlib import Path

from orstereo_ros import signals
from orstereo_ros.apps import store
from orstereo_ros.apps.claims import claim, driver_id, kept
from orstereo_ros.apps.fleet import (
    BagJob,
    BagResult,
    FleetOptions,
    result_of,
    run_fleet,
    summary_table,
    write_summary,
)
from orstereo_ros.apps.marker import (
    CommitMarker,
    Recipe,
    files_of,
    marker_location,
    recipe_for,
    verdict,
    weights_digest,
    write_marker,
)
from orstereo_ros.apps.process import (
    FAILURES_KEY,
    FRAMES_KEY,
    OUTPUT_KEY,
    STATUS_KEY,
    OutputState,
    ProcessOptions,
    ProcessSummary,
    is_output_bag,
    make_backend,
    output_state,
    process_bag,
    remove_output,
)
from orstereo_ros.bag.metadata import METADATA_FILE
from orstereo_ros.bag.reader import read_custom_data, split_bag_files
from orstereo_ros.bag.writer import is_temporary
from orstereo_ros.errors import ConfigError, OrstereoError
from orstereo_ros.ros.parameters import table as params


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface."""
    p = argparse.ArgumentParser(prog='process_bag', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('inputs', nargs='+', help='bags (folder or .mcap), or folders of bags')
    p.add_argument('-o', '--output', '--out', help="output bag (one input) or folder "
                   "(several); default '<input>_depth' beside each input")
    p.add_argument('--backend', help="'orstereo', 'orstereo_phase1' or 'sgbm' (default: the "
                   "--params-file's, else the node's: orstereo)")
    p.add_argument('--max-disparity', type=float, default=None,
                   help='search range in px (backend max_disparity, rounded up, and '
                   'DisparityImage max)')
    p.add_argument('--weights', help='orstereo weights file')
    p.add_argument('--device', help="orstereo device: 'auto', 'cpu', 'cuda', 'cuda:N'")
    params.add_arguments(p)
    p.add_argument('--left-image', help='left image topic (default: found automatically)')
    p.add_argument('--right-image', help='right image topic')
    p.add_argument('--left-info', help='left camera_info topic (default: image sibling)')
    p.add_argument('--right-info', help='right camera_info topic')
    p.add_argument('--slop', type=float, default=0.0,
                   help='pair left/right stamps within this many seconds (default exact)')
    p.add_argument('--inputs-copied', choices=['none', 'stereo', 'all'], default='stereo',
                   dest='copied', help='input topics copied to the output (default stereo)')
    p.add_argument('--no-points', action='store_true', help='do not write points2')
    p.add_argument('--no-depth', action='store_true',
                   help='do not write depth/image_rect and depth/camera_info')
    p.add_argument('--avoid-point-cloud-padding', action='store_true',
                   help='16/12 bytes per point instead of 32/16')
    p.add_argument('--no-color', action='store_true', help='points2 without rgb')
    p.add_argument('--stride', type=int, help='points2 decimation (default 1)')
    p.add_argument('--unorganized', action='store_true', help='points2 with valid points only')
    p.add_argument('--occlusion-threshold', type=float,
                   help='drop cloud points more likely occluded than this (default 0.5)')
    p.add_argument('--compression', choices=['none', 'zstd', 'lz4'], default='zstd')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.add_argument('--overwrite', action='store_true',
                   help='redo bags whose output is already complete (default: skip them)')
    p.add_argument('--summary', type=Path, metavar='PATH',
                   help='write a JSON summary: per bag frames, failures, s/frame, EPE, error')
    ray = p.add_argument_group('Ray (a fleet of bags as tasks)')
    ray.add_argument('--ray', action='store_true', help='run each bag as a Ray task')
    ray.add_argument('--address', help="join this cluster ('auto' or HOST:PORT); default: "
                     'start a local Ray on this machine')
    ray.add_argument('--cpus-per-task', type=float, default=1.0, help='default 1')
    ray.add_argument('--gpus-per-task', type=float, default=0.0, help='default 0')
    ray.add_argument('--retries', type=int, default=2,
                     help='retries of a task whose worker died or raised (default 2)')
    ray.add_argument('--window-seconds', type=float,
                     help='split each bag into time windows of this length, one task each '
                     '(the output: one split bag, <name>_0.mcap, _1.mcap, ..., each window '
                     'committed on its own)')
    ray.add_argument('--memory-per-task', type=_bytes, metavar='BYTES',
                     help="memory Ray reserves for each task, e.g. 4G (default: none)")
    ray.add_argument('--task-timeout', type=float, metavar='S',
                     help='cancel an attempt that runs longer (its bag fails; default: none)')
    ray.add_argument('--max-in-flight', type=int, metavar='N',
                     help='tasks submitted at once (default: 2 per task slot of the cluster)')
    p.add_argument('--claim-seconds', type=float, default=600.0, metavar='S',
                     help="a claim ('<output>.lock') not refreshed for this long is taken over "
                     '(a driver that died; default 600)')
    ray.add_argument('--pid-dir', type=Path, help=argparse.SUPPRESS)  # test hook (fleet.py)
    return p


def _bytes(text: str) -> int:
    """'4G', '512M', '1000000' -> bytes."""
    units = {'K': 2**10, 'M': 2**20, 'G': 2**30, 'T': 2**40}
    text = text.strip().upper().removesuffix('B').removesuffix('I')
    try:
        value = float(text[:-1]) * units[text[-1]] if text[-1:] in units else float(text)
    except (ValueError, IndexError):
        raise argparse.ArgumentTypeError(f'expected bytes such as 4G or 512M, got {text!r}'
                                         ) from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f'expected a positive size, got {text!r}')
    return int(value)


def is_bag(path: Path) -> bool:
    """One bag: a .mcap file, or a folder with metadata.yaml or rosbag2-named split files."""
    if is_temporary(path):
        return False
    if path.is_file():
        return path.suffix == '.mcap'
    return path.is_dir() and ((path / METADATA_FILE).is_file() or
                              split_bag_files(path) is not None)


def expand_inputs(inputs: list[str]) -> tuple[list[Path], list[Path]]:
    """(bags, skipped): bags named directly, plus the bags one level inside folders that are
    not bags; skipped are those found inside folders that are outputs of process_bag.

    Bare .mcap files in a folder are separate bags (a split bag has a metadata.yaml, or the
    rosbag2 names '<folder>_0.mcap', ...). Unfinished outputs ('*.incomplete-*') are ignored.

    Raises:
        OrstereoError: an input does not exist, or is neither a bag nor a folder of bags.
    """
    found: list[Path] = []
    skipped: list[Path] = []
    for name in inputs:
        path = Path(name)
        if is_bag(path):
            found.append(path)
        elif path.is_dir():
            inner = sorted(p for p in path.iterdir() if is_bag(p))
            if not inner:
                raise OrstereoError(f'{path} is neither a bag nor a folder of bags')
            for bag in inner:
                (skipped if is_output_bag(bag) else found).append(bag)
        else:
            raise OrstereoError(f'no such bag: {path}')
    return found, skipped


def _holds(out: Path, bag: Path) -> bool:
    """True when `out` is `bag` or a folder above it (links resolved)."""
    out, bag = out.resolve(), bag.resolve()
    return out == bag or out in bag.parents


def _output_for(bag: Path, output: str | None, several: bool) -> Path:
    name = bag.stem if bag.suffix == '.mcap' else bag.name
    if output is None:
        return bag.with_name(f'{name}_depth{".mcap" if bag.suffix == ".mcap" else ""}')
    return Path(output) / f'{name}_depth' if several else Path(output)


_ANNOUNCE = ('process_bag: {signal}: stopping after the frame in flight; the bag under way is '
             'finished with the frames done so far (a second signal drops the frame in flight)\n')


@contextlib.contextmanager
def _signals_unwind() -> Iterator[None]:
    """SIGINT/SIGTERM (orstereo_ros.signals): the first asks the frame loop to stop between
    frames (it raises Stopped, a KeyboardInterrupt, so that the current bag is closed with what
    was written); a second one cuts the frame in flight or the backend's start-up, never a
    write or the closing (BagWriter holds signals while it closes). Once the block ends,
    further signals are ignored after one came (nothing can change the exit status), and have
    their default action otherwise: a signal after the work is done ends the process quietly,
    not with a KeyboardInterrupt raised inside the interpreter's exit."""
    stop = signals.install(announce=_ANNOUNCE)
    try:
        yield
    finally:
        stop.release()


def _interrupted_message(out: Path) -> str:
    """What the interruption left at `out`, read back from the disk (never assumed)."""
    if not (out.exists() or out.is_symlink()):
        return f'interrupted before {out} was finished; nothing was left at {out}'
    try:
        data = read_custom_data(out)
    except OrstereoError as err:
        return f'interrupted; {out} cannot be read back: {err}'
    if data.get(OUTPUT_KEY) != 'process_bag':
        return f'interrupted; {out} was not written by this run'
    status, frames = data.get(STATUS_KEY, '?'), data.get(FRAMES_KEY, '?')
    if status == 'complete':
        return f'interrupted after {out} was finished (complete, {frames} frames)'
    return (f'interrupted; {out} is a finished bag with the {frames} frames processed before '
            f'the signal (marked {STATUS_KEY}: {status})')


def options_from_args(args: argparse.Namespace) -> ProcessOptions:
    """ProcessOptions of a command line: the node's parameter values as the node would run
    with the same parameters (its defaults, --params-file, -p, then the flags, which are
    parameters too: --stride is point_cloud_stride, --no-color use_color false, --slop S
    approximate_sync with tolerance S, ...), and the offline-only options.

    Raises:
        ConfigError: a value the node's check rejects (or an unreadable --params-file), a
            negative or non-finite --slop, a non-finite --max-disparity.
    """
    def off(flag: bool) -> bool | None:
        return False if flag else None

    if not (math.isfinite(args.slop) and args.slop >= 0):
        raise ConfigError(f'--slop: expected seconds >= 0, got {args.slop}')
    if args.max_disparity is not None and not math.isfinite(args.max_disparity):
        raise ConfigError(f'--max-disparity: expected a finite number of pixels, got '
                          f'{args.max_disparity}')
    top = None if args.max_disparity is None else int(math.ceil(args.max_disparity))
    approximate = args.slop > 0 or None
    values = params.values_from_args(
        args, backend=args.backend, weights=args.weights, device=args.device,
        max_disparity=top, point_cloud_stride=args.stride,
        occlusion_threshold=args.occlusion_threshold, publish_point_cloud=off(args.no_points),
        use_color=off(args.no_color), point_cloud_organized=off(args.unorganized),
        avoid_point_cloud_padding=args.avoid_point_cloud_padding or None,
        approximate_sync=approximate,
        approximate_sync_tolerance_seconds=args.slop if approximate else None)
    return ProcessOptions(
        params=values, inputs=args.copied,
        left_out=frozenset(('depth', 'depth_info') if args.no_depth else ()),
        compression=args.compression, progress=not args.no_progress)


def run_cli(args: argparse.Namespace, options: ProcessOptions) -> int:
    """Process the bags of a parsed command line (options: options_from_args); returns the
    exit status."""
    topics = {'left_image': args.left_image, 'right_image': args.right_image,
              'left_info': args.left_info, 'right_info': args.right_info}
    # SIGTERM unwinds like Ctrl-C, so that output bags are finished, not left without summary.
    with _signals_unwind():
        return _run_cli(args, options, topics)


def _run_cli(args: argparse.Namespace, options: ProcessOptions, topics: dict[str, str | None]
             ) -> int:
    if any(store.is_uri(name) for name in [*args.inputs, args.output] if name):
        return _run_with_store(args, options, topics)
    try:
        bags, skipped = expand_inputs(args.inputs)
    except OrstereoError as err:
        print(f'process_bag: {err}', file=sys.stderr)
        return 2
    for bag in skipped:
        print(f'process_bag: skipping {bag}: it is an output of process_bag ({OUTPUT_KEY} in '
              f'its metadata)', file=sys.stderr)
    if not bags:
        print('process_bag: nothing to process: every bag found is an output of process_bag',
              file=sys.stderr)
        return 2
    several = len(bags) > 1
    if not args.ray and (args.address or args.window_seconds):
        print('process_bag: --address and --window-seconds need --ray', file=sys.stderr)
        return 2
    for bag in bags:
        out = _output_for(bag, args.output, several)
        if _holds(out, bag):
            print(f'process_bag: the output {out} is the input {bag} or holds it (writing or '
                  f'--overwrite would replace the input); choose another --output',
                  file=sys.stderr)
            return 2
    if args.ray:
        return _run_on_ray(bags, args, options, topics)
    summaries: list[ProcessSummary] = []
    results: list[BagResult] = []
    out: Path | None = None
    try:
        status = _process_all(bags, args, options, topics, summaries, results)
    except KeyboardInterrupt as interrupt:
        out = interrupt.args[1] if len(interrupt.args) == 2 else None
        where = _interrupted_message(out) if isinstance(out, Path) else 'interrupted'
        print(f'process_bag: {where}', file=sys.stderr)
        return 130
    if several:
        frames = sum(s.frames for s in summaries)
        failures = sum(s.failures for s in summaries)
        seconds = [t for s in summaries for t in s.seconds]
        mean = sum(seconds) / len(seconds) if seconds else 0.0
        print(f'total: {len(summaries)}/{len(bags)} bags, {frames} frames, {failures} failures, '
              f'{mean:.3f} s/frame')
    return _summary_written(args, results, status)


def _store_output(bag: store.StoredBag, output: str | None, several: bool) -> store.Location:
    """_output_for in a store: '<name>_depth' (a .mcap input: '<name>_depth.mcap') beside the
    input, '<name>_depth' inside --output for several bags, or --output itself."""
    if output is None:
        return bag.location.sibling(f'{bag.name}_depth' + ('' if bag.is_folder else '.mcap'))
    out = store.parse(output)
    return out.child(f'{bag.name}_depth') if several else out


def _store_jobs(args: argparse.Namespace) -> list[BagJob]:
    """The jobs of inputs and outputs some of which are store URIs: the bags from the
    store's listing (a bag, or the bags one level inside a prefix), local ones as
    expand_inputs finds them.

    Raises:
        OrstereoError: a bad URI, a store that cannot be reached or read, no bag, or an
            output that is an input or holds one.
    """
    bags: list[store.StoredBag] = []
    for name in args.inputs:
        if store.is_uri(name):
            bags.extend(store.find_bags(store.parse(name)))
            continue
        found, skipped = expand_inputs([name])
        for bag in skipped:
            print(f'process_bag: skipping {bag}: it is an output of process_bag',
                  file=sys.stderr)
        bags.extend(b for b in (store.stored_bag(store.parse(str(p))) for p in found) if b)
    several = len(bags) > 1
    jobs = []
    for bag in bags:
        out = _store_output(bag, args.output, several)
        if out == bag.location or str(bag.location).startswith(str(out).rstrip('/') + '/'):
            raise OrstereoError(f'the output {out} is the input {bag.location} or holds it; '
                                f'choose another --output')
        jobs.append(BagJob(bag.location, out, bag))
    return jobs


def _run_with_store(args: argparse.Namespace, options: ProcessOptions,
                    topics: dict[str, str | None]) -> int:
    """Inputs or outputs in an object store: Ray tasks that stage each bag through local
    scratch (fleet.py)."""
    if not args.ray:
        print('process_bag: s3:// inputs and outputs need --ray (each task stages its bag '
              'through local scratch)', file=sys.stderr)
        return 2
    try:
        jobs = _store_jobs(args)
    except OrstereoError as err:
        print(f'process_bag: {err}', file=sys.stderr)
        return 2
    return _run_jobs(jobs, args, options, topics)


def _run_on_ray(bags: list[Path], args: argparse.Namespace, options: ProcessOptions,
                topics: dict[str, str | None]) -> int:
    """--ray over local bags."""
    several = len(bags) > 1
    jobs = [BagJob(bag, _output_for(bag, args.output, several)) for bag in bags]
    return _run_jobs(jobs, args, options, topics)


def _run_jobs(jobs: list[BagJob], args: argparse.Namespace, options: ProcessOptions,
              topics: dict[str, str | None]) -> int:
    """--ray: every bag as Ray tasks; the summary table, and the JSON with --summary."""
    fleet = FleetOptions(address=args.address, cpus_per_task=args.cpus_per_task,
                         gpus_per_task=args.gpus_per_task, retries=args.retries,
                         window_seconds=args.window_seconds, overwrite=args.overwrite,
                         progress=not args.no_progress, pid_dir=args.pid_dir,
                         memory_per_task=args.memory_per_task,
                         task_timeout_s=args.task_timeout, max_in_flight=args.max_in_flight,
                         claim_ttl_s=args.claim_seconds)
    start = time.perf_counter()
    try:
        with signals.interruptible(after=1):  # Ray's waits check no event: the first signal
            results = run_fleet(jobs, options, fleet, topics,  # ends them
                                log=lambda text: print(text, file=sys.stderr))
    except OrstereoError as err:
        print(f'process_bag: {err}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('process_bag: interrupted; finished bags stay, unfinished ones are redone by a '
              'rerun', file=sys.stderr)
        return 130
    print(summary_table(results))
    return _summary_written(args, results, 1 if any(r.failed for r in results) else 0,
                            {'wall_s': time.perf_counter() - start})


def _summary_written(args: argparse.Namespace, results: list[BagResult], status: int,
                     extra: dict | None = None) -> int:
    """Write the --summary JSON (if asked for); the exit status, 1 when it cannot be written."""
    if args.summary is None:
        return status
    try:
        write_summary(args.summary, results, extra)
    except OrstereoError as err:
        print(f'process_bag: {err}', file=sys.stderr)
        return 1
    return status


def _process_all(bags: list[Path], args: argparse.Namespace, options: ProcessOptions,
                 topics: dict[str, str | None], summaries: list[ProcessSummary],
                 results: list[BagResult]) -> int:
    """Process each bag in turn; one bag's failure is reported and the next one goes on. A
    complete output is skipped (unless --overwrite); an unfinished one of ours is redone.

    Raises:
        KeyboardInterrupt: (message, output path of the bag under way) on SIGINT/SIGTERM.
    """
    several = len(bags) > 1
    status = 0
    backend = None
    owner = driver_id()
    digest: list[str | None] = []  # the weights' SHA-256, read once
    for bag in bags:
        out = _output_for(bag, args.output, several)
        try:
            signals.raise_if_stopped()  # no further bag after a signal
            if not digest:
                digest.append(weights_digest(options))
            recipe = _recipe(bag, options, digest[0])
            state = output_state(out)
            _, why = verdict(store.parse(str(out)), recipe)
            if state is OutputState.COMPLETE and not why and not args.overwrite:
                data = read_custom_data(out)
                print(f'process_bag: skipping {bag}: {out} is complete and committed with the '
                      f'same input, settings, backend, weights and version', file=sys.stderr)
                results.append(BagResult(bag, out, 'skipped', int(data.get(FRAMES_KEY, 0)),
                                         int(data.get(FAILURES_KEY, 0)),
                                         reason='committed output matches'))
                continue
            held = claim(store.parse(str(out)), owner, args.claim_seconds)
            if isinstance(held, str):
                print(f'process_bag: {bag}: {out} is claimed by another run ({held}); left '
                      'alone', file=sys.stderr)
                results.append(BagResult(bag, out, 'claimed',
                                         error=f'{out} is claimed by another run ({held})'))
                status = 1
                continue
            with kept(held):
                if state in (OutputState.COMPLETE, OutputState.INCOMPLETE):
                    reason = '; '.join(why) if state is OutputState.COMPLETE and why else \
                        '--overwrite' if state is OutputState.COMPLETE else 'unfinished'
                    print(f'process_bag: processing {bag} again: {reason}', file=sys.stderr)
                    store.remove(marker_location(store.parse(str(out))))
                    remove_output(out)
                if backend is None:
                    with signals.interruptible():  # loading weights: a second signal leaves it
                        backend = make_backend(options)
                    signals.raise_if_stopped()  # a signal while it loaded: no output
                summary = process_bag(bag, out, options, backend=backend, topics=topics,
                                      log=lambda text: print(text, file=sys.stderr))
                _commit(out, recipe, summary)
            summaries.append(summary)
            results.append(result_of(summary, _epe_if_wanted(args, summary)))
            for error in summary.errors:
                print(f'process_bag: {bag}: {error}', file=sys.stderr)
            print(summary.line())
            if not summary.ok:
                status = 1
        except OrstereoError as err:
            print(f'process_bag: {bag}: {err}', file=sys.stderr)
            results.append(BagResult(bag, out, 'failed', error=str(err)))
            status = 1
        except KeyboardInterrupt as err:
            raise KeyboardInterrupt(str(err), out) from None
        except Exception as err:  # noqa: BLE001  (one bag's bug must not stop the batch)
            traceback.print_exc()
            print(f'process_bag: {bag}: unexpected {type(err).__name__}: {err}; going on with '
                  f'the next bag', file=sys.stderr)
            results.append(BagResult(bag, out, 'failed',
                                     error=f'unexpected {type(err).__name__}: {err}'))
            status = 1
    if signals.stop_requested():  # after the last frame: all was done, and the exit says 130
        raise KeyboardInterrupt('stop', out)
    return status


def _recipe(bag: Path, options: ProcessOptions, digest: str | None) -> Recipe:
    """What this run makes of `bag` (marker.py)."""
    found = store.stored_bag(store.parse(str(bag)))
    return recipe_for(found.identity() if found else [], options, digest)


def _commit(out: Path, recipe: Recipe, summary: ProcessSummary) -> None:
    """Write the commit marker of a complete output (last, beside it)."""
    if read_custom_data(out).get(STATUS_KEY) != 'complete':
        return
    loc = store.parse(str(out))
    write_marker(loc, CommitMarker(recipe, files_of(loc), summary.frames, summary.failures))


def _epe_if_wanted(args: argparse.Namespace, summary: ProcessSummary) -> float | None:
    """EPE against the bag's GT, only for the --summary JSON (it reads the output again)."""
    if args.summary is None or not summary.frames:
        return None
    from orstereo_ros.apps.fleet import evaluate_epe

    return evaluate_epe(summary.output, summary.input)
