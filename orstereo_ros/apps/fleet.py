"""A fleet of bags on Ray: one task per bag (or time window), retried, resumable, reported.

Inputs and outputs are local paths or object-store URIs (store.py: fsspec, s3fs for s3://),
so the nodes need share no disk: each task (fleet_task.py) reads its bag from the store into
local scratch, processes it there with `process_bag` (the in-process outputs, message for
message), uploads the output and commits it with a marker (marker.py). The driver plans from
the store's listing and the bags' metadata (metadata.yaml, or the MCAP summary read by range),
never from their messages, and claims each output (claims.py) so that two drivers never
write the same one. A long bag's windows are the parts `<name>_<i>.mcap` of one rosbag2 split
bag, each committed on its own: the driver only writes the metadata.yaml that lists them, and
a rerun redoes the windows not committed. Tasks are submitted with back-pressure (a bounded
number in flight), each with its CPUs, GPUs, memory and a timeout; their log lines, failures
and attempts come back into the summary. Ray is imported only by `run_fleet`: the rest (results,
the summary table and JSON) serves the in-process path too.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import json
import os
import secrets
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from orstereo_ros.apps import store
from orstereo_ros.apps.claims import DEFAULT_TTL_S, Claim, claim, driver_id
from orstereo_ros.apps.fleet_task import TaskSpec, Tracker, evaluate_epe, part_name, run_task
from orstereo_ros.apps.marker import (
    MARKER_SUFFIX,
    CommitMarker,
    marker_location,
    recipe_for,
    verdict,
    weights_digest,
    write_marker,
)
from orstereo_ros.apps.process import (
    FAILURES_KEY,
    FRAMES_KEY,
    INPUT_KEY,
    OUTPUT_KEY,
    STATUS_KEY,
    OutputState,
    ProcessOptions,
    ProcessSummary,
    find_stereo_topics,
    is_output_bag,
    output_state,
    progress_bar,
    remove_output,
    stereo_topics_of,
)
from orstereo_ros.apps.store import Location, StoredBag
from orstereo_ros.bag.metadata import METADATA_FILE, BagMetadata
from orstereo_ros.bag.reader import BagReader, TopicInfo
from orstereo_ros.bag.writer import TEMPORARY_MARK
from orstereo_ros.errors import BagError, OrstereoError

__all__ = [
    'BagJob', 'BagResult', 'FleetOptions', 'evaluate_epe', 'plan_stored', 'plan_windows',
    'remove_stray_ray_agents', 'result_of', 'run_fleet', 'start_local_ray', 'stray_ray_agents',
    'summary_table', 'write_summary',
]

_POLL_S = 0.5


@dataclass(frozen=True)
class FleetOptions:
    """How the bags are spread over Ray."""

    address: str | None = None       # None: start a local Ray; 'auto' or HOST:PORT: join
    cpus_per_task: float = 1.0
    gpus_per_task: float = 0.0
    memory_per_task: int | None = None   # bytes Ray reserves per task (None: none)
    task_timeout_s: float | None = None  # an attempt running longer is cancelled: failed
    max_in_flight: int | None = None     # tasks submitted at once (None: 2 per task slot)
    retries: int = 2                 # more attempts of a task whose worker died or raised
    window_seconds: float | None = None  # split each bag into windows of this length
    overwrite: bool = False
    progress: bool = True
    claim_ttl_s: float = DEFAULT_TTL_S   # a claim not refreshed for this long is taken over
    # Test hook: each task ('bag<i>', or 'bag<i>-w<j>' for a window) writes its worker's pid
    # to '<pid_dir>/<task>.pid' at its first frame, and waits there while '<task>.hold' exists
    # (taking it away first), so that a test can kill the worker mid-task.
    pid_dir: Path | None = None


@dataclass(frozen=True)
class BagJob:
    """One input bag and where its output goes (local paths or store Locations); `bag` is
    the input as the store's listing gave it (None: looked up)."""

    input: Path | Location
    output: Path | Location
    bag: StoredBag | None = None


@dataclass
class BagResult:
    """What happened to one bag: status 'done', 'skipped' (committed output matches),
    'claimed' (another run holds its output) or 'failed'."""

    input: Path | str
    output: Path | str
    status: str = 'done'
    frames: int = 0
    failures: int = 0
    seconds_per_frame: float | None = None
    epe: float | None = None   # mean non-occluded EPE (px) where the bag carries ground truth
    error: str | None = None
    windows: int = 1
    seconds: float = 0.0       # wall time of the bag's tasks
    workers: list[int] = field(default_factory=list)  # pids of the Ray workers (--ray)
    engine_builds: int = 0     # engines its tasks built (0: the workers' engines reused)
    # where its tasks' backends ran, 'DEVICE: RUNTIME' each (--ray; device auto follows the
    # task's Ray assignment, threads its num_cpus)
    runtimes: list[str] = field(default_factory=list)
    attempts: int = 0          # most attempts any of its tasks took (--ray)
    reason: str | None = None  # why it was processed (or skipped): the marker's verdict
    windows_skipped: int = 0   # window parts already committed, not redone
    warnings: list[str] = field(default_factory=list)  # its tasks' log lines
    download_s: float = 0.0    # time its tasks spent reading from / writing to the store
    upload_s: float = 0.0
    task_s: float = 0.0        # its tasks' own wall time (the last attempt of each)

    @property
    def failed(self) -> bool:
        """True when the bag failed, lost frames or was left to another run."""
        return self.status in ('failed', 'claimed') or self.failures > 0 or \
            self.error is not None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: paths as strings."""
        out = asdict(self)
        out['input'], out['output'] = str(self.input), str(self.output)
        return out


def result_of(summary: ProcessSummary, epe: float | None = None) -> BagResult:
    """The BagResult of one process_bag summary."""
    seconds = sum(summary.seconds)
    return BagResult(summary.input, summary.output, 'done', summary.frames, summary.failures,
                     summary.mean_seconds if summary.seconds else None, epe,
                     '; '.join(summary.errors) or None, seconds=seconds)


def summary_table(results: Sequence[BagResult]) -> str:
    """A Markdown table: one row per bag (with --ray its attempts and windows redone), then the
    totals."""
    rows = ['| bag | status | frames | failures | attempts | s/frame | EPE px | output | error |',
            '|---|---|---|---|---|---|---|---|---|']
    for r in results:
        spf = '-' if r.seconds_per_frame is None else f'{r.seconds_per_frame:.3f}'
        epe = '-' if r.epe is None else f'{r.epe:.2f}'
        error = (r.error or '').replace('|', '/')[:120]
        rows.append(f'| {r.input} | {r.status} | {r.frames} | {r.failures} | '
                    f'{r.attempts or "-"} | {spf} | {epe} | {r.output} | {error} |')
    failed = sum(r.failed for r in results)
    rows.append(f'| total: {len(results)} bags | {failed} failed | '
                f'{sum(r.frames for r in results)} | {sum(r.failures for r in results)} | '
                f'{sum(r.attempts for r in results)} | | | | |')
    return '\n'.join(rows)


def write_summary(path: str | os.PathLike[str], results: Sequence[BagResult],
                  extra: dict[str, Any] | None = None) -> None:
    """The --summary JSON: {'bags': [BagResult.to_dict(), ...], 'failed': n, ...extra}.

    Raises:
        OrstereoError: the file cannot be written (its temporary is removed).
    """
    doc = {'bags': [r.to_dict() for r in results], 'failed': sum(r.failed for r in results),
           **(extra or {})}
    path = Path(path)
    tmp = path.with_name(f'{path.name}.{secrets.token_hex(3)}.tmp')
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps(doc, indent=2) + '\n')
        os.replace(tmp, path)
    except OSError as err:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise OrstereoError(f'cannot write the summary {path}: {err}') from err


def _windows(first: int, last: int, seconds: float | None) -> list[tuple[int, int]] | None:
    """[start, stop) ns windows of `seconds` covering [first, last]; None for one task."""
    if not seconds or seconds <= 0:
        return None
    step = max(round(seconds * 1e9), 1)
    count = (last - first) // step + 1
    if count <= 1:
        return None
    bounds = [first + i * step for i in range(count)] + [2**63 - 1]
    bounds[0] = 0  # a frame stamped before its log time still falls in the first window
    return list(zip(bounds[:-1], bounds[1:], strict=True))


def plan_windows(bag: Path, seconds: float | None, topics: dict[str, str | None] | None = None
                 ) -> tuple[int, list[tuple[int, int]] | None]:
    """(frames expected, windows) of a local bag, from its summary: the left image count and
    [start, stop) ns windows of `seconds` covering the bag (None: one task for the whole bag,
    or a bag too short to split).

    Raises:
        BagError: the bag cannot be opened or holds no stereo pair.
    """
    with BagReader(bag, on_error='stop') as reader:
        stereo = stereo_topics_of(reader, bag, topics)
        frames = min(reader.topics[stereo.left_image].message_count,
                     reader.topics[stereo.right_image].message_count)
        if not seconds or seconds <= 0:
            return frames, None
        first, last = reader.time_range()
    return frames, _windows(first, last, seconds)


def _stored_topics(bag: StoredBag) -> tuple[dict[str, TopicInfo], int, int]:
    """Topics (type, count) and [first, last] log time of a stored bag, from its metadata.yaml
    or else its MCAP files' summaries (read by range: footer and summary only)."""
    names = {f.name for f in bag.files}
    if bag.is_folder and METADATA_FILE in names:
        meta = BagMetadata.from_yaml(store.read_bytes(bag.location.child(METADATA_FILE))
                                     .decode(), str(bag.location))
        infos = {t.name: TopicInfo(t.name, t.type, t.message_count, [], '', '', '')
                 for t in meta.topics}
        return infos, meta.starting_time_ns, meta.starting_time_ns + meta.duration_ns
    from mcap.reader import make_reader

    counts: collections.Counter[str] = collections.Counter()
    types: dict[str, str] = {}
    first, last = 2**63, 0
    files = [bag.location] if not bag.is_folder else \
        [bag.location.child(f.name) for f in bag.files if f.name.endswith('.mcap')]
    for loc in files:
        with store.translated(loc, 'cannot open'):
            f = store.filesystem(loc).open(loc.path, 'rb')
        try:
            summary = make_reader(f).get_summary()
        except Exception as err:  # noqa: BLE001  (a damaged file: its task names the damage)
            raise BagError(f'{loc}: cannot read its summary: {err}') from err
        finally:
            f.close()
        if summary is None or summary.statistics is None:
            raise BagError(f'{loc}: no summary')
        stats = summary.statistics
        for cid, channel in summary.channels.items():
            schema = summary.schemas.get(channel.schema_id)
            types.setdefault(channel.topic, schema.name if schema else '')
            counts[channel.topic] += stats.channel_message_counts.get(cid, 0)
        if stats.message_count:
            first, last = min(first, stats.message_start_time), max(last, stats.message_end_time)
    infos = {t: TopicInfo(t, types[t], counts[t], [], '', '', '') for t in types}
    return infos, (first if first <= last else 0), last


def plan_stored(bag: StoredBag, seconds: float | None,
                topics: dict[str, str | None] | None = None
                ) -> tuple[int, list[tuple[int, int]] | None]:
    """plan_windows of a bag in a store, from its metadata only. A bag whose metadata cannot
    be read (damaged, no summary) or names no stereo pair is one task: the task reads it and
    names the damage.

    Raises:
        StoreError: the store fails.
    """
    try:
        infos, first, last = _stored_topics(bag)
        stereo = find_stereo_topics(infos, source=str(bag.location), require_info=False,
                                    **(topics or {}))
    except store.StoreError:
        raise
    except Exception:  # noqa: BLE001  (anything unreadable: the task finds and names it)
        return 0, None
    frames = min(infos[stereo.left_image].message_count,
                 infos[stereo.right_image].message_count)
    return frames, _windows(first, last, seconds)


def stray_ray_agents() -> list[int]:
    """Pids of this user's Ray processes ('ray::...', e.g. ray::DashboardAgent and
    ray::RuntimeEnvAgent) whose parent is no raylet: what a local Ray leaves when its driver is
    killed with SIGKILL (the raylet and the servers share its fate; these agents, children of
    the raylet, live on for a minute or more and ignore SIGTERM). Empty where there is no
    /proc."""
    found = []
    for proc in Path('/proc').glob('[0-9]*'):
        try:
            if proc.stat().st_uid != os.getuid() or \
                    not (proc / 'cmdline').read_bytes().startswith(b'ray::'):
                continue
            parent = int((proc / 'stat').read_text().rsplit(')', 1)[1].split()[1])
        except (OSError, ValueError, IndexError):  # gone meanwhile
            continue
        if not _is_raylet(parent):
            found.append(int(proc.name))
    return sorted(found)


def _is_raylet(pid: int) -> bool:
    try:
        return Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')[0].endswith(b'/raylet')
    except OSError:
        return False


def remove_stray_ray_agents(log: Callable[[str], None] | None = None) -> list[int]:
    """SIGKILL the stray_ray_agents (an earlier run's driver killed with SIGKILL); their pids."""
    pids = stray_ray_agents()
    for pid in pids:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    if pids and log is not None:
        log(f'process_bag: removed {len(pids)} Ray processes left by a local Ray whose driver '
            f'was killed (pids {", ".join(map(str, pids))})')
    return pids


def _init_ray(ray: Any, **kwargs: Any) -> None:
    """ray.init(**kwargs), with the SIGINT/SIGTERM handlers from before it put back: Ray sets
    SIGTERM to sys.exit(15) and its core worker adds a handler that prints a stack dump, so a
    SIGTERM would exit 1 or 15 without the tool's 'interrupted'. A SIGTERM while it starts (its
    sys.exit) is a KeyboardInterrupt, as the tool's own handlers make it; what was started then
    is shut down."""
    main = threading.current_thread() is threading.main_thread()
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)} \
        if main else {}
    try:
        ray.init(**kwargs)
    except BaseException as err:
        ray.shutdown()
        if isinstance(err, SystemExit) and err.code == signal.SIGTERM:
            raise KeyboardInterrupt('SIGTERM') from None
        raise
    finally:
        for sig, handler in before.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)


def start_local_ray(num_cpus: int | None = None, log: Callable[[str], None] | None = None
                    ) -> Any:
    """Start a Ray on this machine only and return the `ray` module: every server on
    127.0.0.1, no dashboard, no usage stats; num_cpus defaults to os.cpu_count(). What an
    earlier local Ray left when its driver was killed (remove_stray_ray_agents) goes first
    (named on `log`); SIGINT/SIGTERM keep the handlers they had (_init_ray).

    Ray listens on the host's address unless it runs as a single-machine (Windows/macOS
    style) Ray; RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 asks for that, and Ray reads it when it
    is first imported, so call this before anything else imports ray.
    """
    os.environ['RAY_USAGE_STATS_ENABLED'] = '0'
    os.environ['RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER'] = '0'
    import ray

    remove_stray_ray_agents(log)
    _init_ray(ray, num_cpus=num_cpus or os.cpu_count(), include_dashboard=False,
              _node_ip_address='127.0.0.1', logging_level='WARNING', log_to_driver=False)
    return ray


@contextlib.contextmanager
def _ray_session(address: str | None, log: Callable[[str], None] | None = None) -> Any:
    """Join `address` (default RAY_ADDRESS: a driver sent with `ray job submit` joins its
    cluster), or start a local Ray (start_local_ray) and shut it down at the end; a Ray this
    process already runs is used and left running."""
    if 'ray' in sys.modules and sys.modules['ray'].is_initialized():
        yield sys.modules['ray']
        return
    address = address or os.environ.get('RAY_ADDRESS') or None  # set inside a Ray job
    if address is None:
        ray = start_local_ray(log=log)
    else:
        os.environ['RAY_USAGE_STATS_ENABLED'] = '0'
        import ray

        _init_ray(ray, address=address, logging_level='WARNING', log_to_driver=False)
    try:
        yield ray
    finally:
        ray.shutdown()


def _weights_bytes(options: ProcessOptions) -> bytes | None:
    """The learned backend's weights file, read once to go into the object store."""
    if not options.backend.startswith('orstereo'):
        return None
    path = options.params.get('weights')
    if not path:
        from orstereo_ros.engine.engine import default_weights_path

        path = default_weights_path()
    try:
        return Path(path).read_bytes()
    except OSError as err:
        raise BagError(f'cannot read the weights {path}: {err}') from err


# -- on the driver -------------------------------------------------------------------------------
@dataclass
class _BagRun:
    job: BagJob
    input: Location
    output: Location
    bag: StoredBag | None = None
    expected: int = 0
    windows: list[tuple[int, int]] | None = None
    tasks: list[TaskSpec] = field(default_factory=list)
    done_parts: dict[int, CommitMarker] = field(default_factory=dict)
    results: dict[int, dict[str, Any]] = field(default_factory=dict)
    claim: Claim | None = None
    reason: str | None = None
    result: BagResult | None = None
    started: float = 0.0

    def bag_result(self, status: str, **kwargs: Any) -> BagResult:
        return BagResult(_shown(self.input), _shown(self.output), status, **kwargs)


def _shown(loc: Location) -> Path | str:
    """A Location as the summary shows it: a Path, or the URI."""
    return loc.local_path if loc.is_local else str(loc)


def _location(path: Path | Location) -> Location:
    return path if isinstance(path, Location) else store.parse(path)


def _ours(output: Location) -> bool:
    """True when what is at `output` was written by process_bag (or nothing is there)."""
    found = store.info(output)
    if found is None or store.info(marker_location(output)) is not None:
        return True
    if output.is_local:
        return output_state(output.local_path) is not OutputState.FOREIGN
    with tempfile.TemporaryDirectory(prefix='orstereo-check-') as tmp:
        if found.get('type') != 'directory':
            store.download(output, Path(tmp) / output.name)
            return is_output_bag(Path(tmp) / output.name)
        names = [str(e['name']).rsplit('/', 1)[-1] for e in store.listing(output)]
        if any(n.endswith(MARKER_SUFFIX) for n in names):
            return True
        if METADATA_FILE not in names:  # an upload cut before its metadata.yaml?
            first = sorted(n for n in names if n.endswith('.mcap'))[:1]
            if not first:
                return False
            store.download(output.child(first[0]), Path(tmp) / first[0])
            return is_output_bag(Path(tmp) / first[0])
        local = Path(tmp) / output.name
        store.download(output.child(METADATA_FILE), local / METADATA_FILE)
        return yaml.safe_load((local / METADATA_FILE).read_text()).get(
            'rosbag2_bagfile_information', {}).get('custom_data', {}).get(OUTPUT_KEY) == \
            'process_bag'


def _remove(output: Location) -> None:
    """Remove an output of ours (and, locally, what a killed writer left beside it)."""
    store.remove(marker_location(output))
    if output.is_local:
        if output_state(output.local_path) is not OutputState.MISSING:
            remove_output(output.local_path)
        _remove_temporaries(output.local_path)
    else:
        store.remove(output)


def _remove_temporaries(path: Path) -> None:
    """What a killed writer of `path` left beside it ('<name>.incomplete-*')."""
    for leftover in path.parent.glob(f'{path.name}{TEMPORARY_MARK}*'):
        store.remove(Location('file', str(leftover)))


def _prepare(b: int, run: _BagRun, options: ProcessOptions, fleet: FleetOptions,
             topics: dict[str, str | None] | None, digest: str | None, owner: str,
             log: Callable[[str], None]) -> None:
    """Plan one bag, read its marker: skip it, or claim its output and list its tasks.

    Raises:
        OrstereoError: the bag cannot be planned, or the store fails.
    """
    bag = run.job.bag or store.stored_bag(run.input)
    if bag is None:
        raise BagError(f'no such bag: {run.input}')
    run.bag = bag
    if run.input.is_local:
        run.expected, run.windows = plan_windows(run.input.local_path, fleet.window_seconds,
                                                 topics)
    else:
        run.expected, run.windows = plan_stored(bag, fleet.window_seconds, topics)
    if run.windows and run.output.name.endswith('.mcap'):  # parts of a split bag: a folder
        run.output = run.output.sibling(run.output.name[:-len('.mcap')])
    out = run.output
    count = len(run.windows) if run.windows else 1
    recipe = recipe_for(bag.identity(), options, digest, count)
    marker, why = verdict(out, recipe)
    if not why and not fleet.overwrite:
        run.result = run.bag_result('skipped', frames=marker.frames, failures=marker.failures,
                                    windows=count, reason='committed output matches')
        log(f'process_bag: skipping {run.input}: {out} is complete and committed with the same '
            f'input, settings, backend, weights and version')
        return
    if not _ours(out):
        raise BagError(f'refusing to overwrite {out}: it is not an output of process_bag')
    held = claim(out, owner, fleet.claim_ttl_s)
    if isinstance(held, str):
        run.result = run.bag_result('claimed', windows=count,
                                    error=f'{out} is claimed by another run ({held}); left '
                                          f'as it is')
        log(f'process_bag: {run.input}: {run.result.error}')
        return
    run.claim = held
    run.reason = '; '.join(why or ['--overwrite'])
    store.remove(marker_location(out))  # from here on the output is not committed
    if run.windows is None:
        _remove(out)
        run.tasks = [TaskSpec(f'bag{b}', bag, out, recipe, evaluate=True)]
        log(f'process_bag: processing {run.input} -> {out}: {run.reason}')
        return
    if out.is_local and out.local_path.is_file():  # another layout's bare file: not a folder
        _remove(out)
    store.remove(out.child(METADATA_FILE))
    keep: set[str] = set()
    for i, window in enumerate(run.windows):
        part = out.child(part_name(out, i))
        wanted = recipe.part(i, window, count)
        done, why_part = verdict(part, wanted)
        if not fleet.overwrite and not why_part:
            run.done_parts[i] = done
            keep |= {part.name, marker_location(part).name}
            continue
        run.tasks.append(TaskSpec(f'bag{b}-w{i}', bag, part, wanted, window, i))
    for entry in store.listing(out):  # other parts, another layout's files: not this plan's
        name = str(entry['name']).rstrip('/').rsplit('/', 1)[-1]
        if name not in keep:
            store.remove(out.child(name))
    redo = ', '.join(str(t.index) for t in run.tasks)
    log(f'process_bag: processing {run.input} -> {out}: {run.reason}; windows {redo} of '
        f'{count}' + (f' ({len(run.done_parts)} committed before)' if run.done_parts else ''))


def run_fleet(jobs: Sequence[BagJob], options: ProcessOptions, fleet: FleetOptions,
              topics: dict[str, str | None] | None = None,
              log: Callable[[str], None] = print) -> list[BagResult]:
    """Process `jobs` as Ray tasks; return one BagResult per job, in the order given.

    A bag whose committed output matches (marker.py) is skipped (unless fleet.overwrite); the
    others are processed, and the reason said. A task whose worker dies or raises is retried
    fleet.retries times; then its bag is reported failed with its attempts, its uncommitted
    output removed (committed window parts stay for a rerun), and the others go on.

    Raises:
        BagError: the weights cannot be read.
    """
    weights = _weights_bytes(options)
    digest = weights_digest(options, weights)
    owner = driver_id()
    runs = [_BagRun(job, _location(job.input), _location(job.output)) for job in jobs]
    try:
        for b, run in enumerate(runs):
            try:
                _prepare(b, run, options, fleet, topics, digest, owner, log)
            except OrstereoError as err:
                run.result = run.bag_result('failed', error=str(err))
        pending = [run for run in runs if run.result is None]
        for run in [r for r in pending if not r.tasks]:  # every window committed before
            _finish(run, options)
        pending = [run for run in pending if run.tasks]
        if pending:
            with _ray_session(fleet.address, log) as ray:
                _submit_and_wait(ray, pending, options, fleet, topics, weights, log)
    finally:
        for run in runs:
            if run.claim is not None:
                with contextlib.suppress(OrstereoError):
                    run.claim.release()
    return [run.result for run in runs if run.result is not None]


def _max_in_flight(ray: Any, fleet: FleetOptions) -> int:
    """fleet.max_in_flight, else two tasks per slot the cluster has for them."""
    if fleet.max_in_flight:
        return max(1, fleet.max_in_flight)
    cpus = float(ray.cluster_resources().get('CPU', 1))
    return max(2, int(2 * cpus / max(fleet.cpus_per_task, 0.01)))


def _submit_and_wait(ray: Any, runs: list[_BagRun], options: ProcessOptions,
                     fleet: FleetOptions, topics: dict[str, str | None] | None,
                     weights: bytes | None, log: Callable[[str], None]) -> None:
    from ray.exceptions import RayError

    weights_ref = ray.put(weights) if weights is not None else None  # once, not per task
    resources: dict[str, Any] = {'num_cpus': fleet.cpus_per_task,
                                 'num_gpus': fleet.gpus_per_task}
    if fleet.memory_per_task:
        resources['memory'] = int(fleet.memory_per_task)
    task = ray.remote(run_task).options(max_retries=fleet.retries, retry_exceptions=True,
                                        **resources)
    tracker = ray.remote(Tracker).options(num_cpus=0).remote()
    task_options = dataclasses.replace(options, progress=False)
    queue = collections.deque((run, spec) for run in runs for spec in run.tasks)
    limit = _max_in_flight(ray, fleet)
    in_flight: dict[Any, tuple[_BagRun, TaskSpec]] = {}
    cancelled: dict[Any, str] = {}
    state: dict[str, list[float]] = {}
    bar = progress_bar(sum(r.expected for r in runs), f'{len(runs)} bags', fleet.progress)
    done_bags = failed_bags = 0
    polled = refreshed = time.monotonic()
    try:
        while queue or in_flight:
            while queue and len(in_flight) < limit:  # back-pressure: a bounded window
                run, spec = queue.popleft()
                if not run.started:
                    run.started = time.perf_counter()
                ref = task.remote(spec, task_options, topics, weights_ref, tracker,
                                  fleet.pid_dir)
                in_flight[ref] = (run, spec)
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=_POLL_S)
            for ref in ready:
                run, spec = in_flight.pop(ref)
                try:
                    result = ray.get(ref)
                except RayError as err:
                    result = {'error': cancelled.get(ref) or _first_line(err), 'frames': 0,
                              'failures': 0, 'seconds': [], 'crashed': True, 'log': []}
                run.results[spec.index or 0] = result
                if len(run.results) == len(run.tasks):
                    with contextlib.suppress(RayError):
                        state = ray.get(tracker.state.remote(), timeout=10)
                    _finish(run, options, state)
                    done_bags += 1
                    failed_bags += run.result.failed
                    _report(run, log)
            now = time.monotonic()
            if now - polled >= 1.0:
                polled = now
                with contextlib.suppress(RayError):
                    state = ray.get(tracker.state.remote(), timeout=10)
                    bar.n = int(sum(entry[2] for entry in state.values()))
                _cancel_overdue(ray, in_flight, cancelled, state, fleet)
            if now - refreshed >= fleet.claim_ttl_s / 3:
                refreshed = now
                for run in runs:
                    if run.claim is not None and run.result is None:
                        run.claim.refresh()
            bar.set_postfix_str(f'bags {done_bags}/{len(runs)}, failed {failed_bags}')
            bar.refresh()
    finally:
        bar.close()
        for ref in in_flight:  # an interrupted driver: its tasks go too
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)


def _cancel_overdue(ray: Any, in_flight: dict[Any, tuple[_BagRun, TaskSpec]],
                    cancelled: dict[Any, str], state: dict[str, list[float]],
                    fleet: FleetOptions) -> None:
    """Cancel (force: its worker is killed) each attempt running past fleet.task_timeout_s."""
    if not fleet.task_timeout_s:
        return
    for ref, (_, spec) in in_flight.items():
        entry = state.get(spec.name)
        if ref in cancelled or entry is None:
            continue
        if time.time() - entry[1] > fleet.task_timeout_s:
            cancelled[ref] = (f'timed out: attempt {int(entry[0])} ran past '
                              f'{fleet.task_timeout_s:g} s and was cancelled')
            ray.cancel(ref, force=True)


def _report(run: _BagRun, log: Callable[[str], None]) -> None:
    result = run.result
    for line in result.warnings:
        log(f'process_bag: {result.input}: {line}')
    if result.status == 'failed':
        log(f'process_bag: {result.input}: failed after {result.attempts} attempts: '
            f'{result.error}')


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    cause = [line for line in text if line.strip()][-1:] or [type(err).__name__]
    return f'{type(err).__name__}: {cause[0].strip()}'


def _split_metadata(run: _BagRun, parts: list[CommitMarker], frames: int,
                    failures: int) -> BagMetadata:
    """The metadata.yaml of a split bag, from its parts' markers (their files, in order)."""
    metas = [BagMetadata.from_yaml(yaml.safe_dump(p.part_metadata), str(run.output))
             for p in parts]
    topics: dict[str, Any] = {}
    for meta in metas:
        for topic in meta.topics:
            if topic.name in topics:
                topics[topic.name].message_count += topic.message_count
            else:
                topics[topic.name] = dataclasses.replace(topic)
    files = [f for meta in metas for f in meta.files]
    starts = [f.starting_time_ns for f in files if f.message_count]
    ends = [f.starting_time_ns + f.duration_ns for f in files if f.message_count]
    start = min(starts) if starts else 0
    custom = {OUTPUT_KEY: 'process_bag', STATUS_KEY: 'complete', INPUT_KEY: str(run.input),
              FRAMES_KEY: str(frames), FAILURES_KEY: str(failures)}
    return BagMetadata(list(topics.values()), [f.path for f in files], files, start,
                       (max(ends) - start) if ends else 0, sum(f.message_count for f in files),
                       custom_data=custom)


def _finish(run: _BagRun, options: ProcessOptions,
            state: dict[str, list[float]] | None = None) -> None:
    """Collect a bag's tasks into its BagResult; commit a split bag whose parts are all in
    (its metadata.yaml, then its marker)."""
    state = state or {}
    results = [run.results[i] for i in sorted(run.results)]
    seconds = [s for r in results for s in r.get('seconds', [])]
    errors = [(f'window {i}: ' if run.windows else '') + r['error']
              for i, r in sorted(run.results.items()) if r.get('error')]
    count = len(run.windows) if run.windows else 1
    result = run.bag_result(
        'done', frames=sum(r['frames'] for r in results) +
        sum(m.frames for m in run.done_parts.values()),
        failures=sum(r['failures'] for r in results) +
        sum(m.failures for m in run.done_parts.values()),
        seconds_per_frame=sum(seconds) / len(seconds) if seconds else None,
        epe=results[0].get('epe') if results and run.windows is None else None,
        error='; '.join(errors) or None, windows=count,
        workers=sorted({r['pid'] for r in results if 'pid' in r}),
        engine_builds=sum(bool(r.get('built')) for r in results),
        runtimes=sorted({r['runtime'] for r in results if 'runtime' in r}),
        attempts=max([int(state.get(t.name, [r.get('attempt', 1)])[0])
                      for t, r in zip(run.tasks, results, strict=False)] or [0]),
        reason=run.reason, windows_skipped=len(run.done_parts),
        warnings=[(f'window {i}: ' if run.windows else '') + line
                  for i, r in sorted(run.results.items()) for line in r.get('log', [])],
        download_s=sum(r.get('download_s', 0.0) for r in results),
        upload_s=sum(r.get('upload_s', 0.0) for r in results),
        task_s=sum(r.get('wall', 0.0) for r in results))
    crashed = any(r.get('crashed') for r in results)
    try:
        if run.windows is None:
            if crashed or 'status' not in results[0]:
                result.status = 'failed'
        else:
            parts = dict(run.done_parts)
            for i, r in run.results.items():
                if r.get('committed') and r.get('marker'):
                    parts[i] = CommitMarker.from_json(r['marker'])
            if len(parts) < count:
                result.status = 'failed'
            else:
                ordered = [parts[i] for i in range(count)]
                meta = _split_metadata(run, ordered, result.frames, result.failures)
                text = meta.to_yaml().encode()
                store.write_bytes(run.output.child(METADATA_FILE), text)
                outputs = [o for p in ordered for o in p.outputs] + [[METADATA_FILE, len(text)]]
                recipe = recipe_for(run.bag.identity(), options, ordered[0].recipe.weights_sha256,
                                    count)
                write_marker(run.output, CommitMarker(recipe, outputs, result.frames,
                                                      result.failures))
                if run.output.is_local and result.frames:
                    result.epe = evaluate_epe(run.output.local_path, run.input.local_path) \
                        if run.input.is_local else None
    except OrstereoError as err:
        result.status, result.error = 'failed', str(err)
    if run.output.is_local:
        _remove_temporaries(run.output.local_path)
    if result.status == 'failed' and run.windows is None:
        with contextlib.suppress(OrstereoError):
            _remove(run.output)  # never left looking complete
    result.seconds = time.perf_counter() - run.started if run.started else 0.0
    run.result = result
    if run.claim is not None:
        with contextlib.suppress(OrstereoError):
            run.claim.release()
        run.claim = None
