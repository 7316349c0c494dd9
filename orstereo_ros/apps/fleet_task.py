"""One fleet task on a Ray worker: a bag (or one time window of it) read from its store into
local scratch, processed there by `process_bag`, uploaded, then committed with its marker.

Nothing of the task depends on the driver's disk: a node that shares no file system with the
driver reads its input from the store and writes its output there (a local path is a store
too: the local disk of a local Ray). Its log lines come back in its result, not on the
worker's stderr.
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from orstereo_ros.apps.marker import CommitMarker, Recipe, marker_location, write_marker
from orstereo_ros.apps.process import (
    STATUS_KEY,
    ProcessOptions,
    make_backend,
    process_bag,
)
from orstereo_ros.apps.store import Location, StoredBag, download, remove, upload
from orstereo_ros.bag.metadata import METADATA_FILE, BagMetadata, FileInfo, TopicMetadata
from orstereo_ros.bag.reader import BagReader, read_custom_data
from orstereo_ros.engine.placement import ray_assignment
from orstereo_ros.errors import OrstereoError

__all__ = ['PART_STATUS', 'TaskSpec', 'Tracker', 'evaluate_epe', 'part_name', 'run_task']

PID_FILE_SUFFIX = '.pid'
HOLD_FILE_SUFFIX = '.hold'
_HOLD_SECONDS = 60.0  # the pid hook's pause (see FleetOptions.pid_dir)
# A window part is marked so in its own MCAP record: alone it is no complete bag (the bag's
# metadata.yaml, written when every part is in, says 'complete').
PART_STATUS = 'window_complete'
MAX_LOG_LINES = 40   # a task's log lines sent back (the rest counted)
SCRATCH_ENV = 'ORSTEREO_SCRATCH'  # where tasks stage bags (default: the system temp dir)


def evaluate_epe(output: Path, input_bag: Path) -> float | None:
    """Mean non-occluded EPE (px) of `output` against the GT beside `input_bag`; None without
    GT."""
    import math

    from orstereo_ros.apps.evaluate_bag import evaluate_output_bag
    from orstereo_ros.apps.sample import load_ground_truth

    if load_ground_truth(input_bag) is None:
        return None
    accuracy = evaluate_output_bag(output, input_bag)
    epe = accuracy.mean('epe_noc')
    return None if math.isnan(epe) else epe


def part_name(folder: Location, index: int) -> str:
    """rosbag2's name of file `index` of the split bag `folder`: '<folder>_<index>.mcap'."""
    return f'{folder.name}_{index}.mcap'


@dataclass(frozen=True)
class TaskSpec:
    """What one task does: `bag` (or its `window`, part `index`) to `output`.

    output: the bag's output (file or folder) for a whole bag; the part's file for a window.
    """

    name: str
    bag: StoredBag
    output: Location
    recipe: Recipe
    window: tuple[int, int] | None = None
    index: int | None = None
    evaluate: bool = False


class Tracker:
    """A Ray actor: per task, its attempts, when the latest began (epoch s) and its frames;
    the driver polls it for progress, attempts and timeouts."""

    def __init__(self) -> None:
        self.tasks: dict[str, list[float]] = {}  # name -> [attempts, started, frames]

    def start(self, name: str) -> int:
        entry = self.tasks.setdefault(name, [0, 0.0, 0])
        entry[0] += 1
        entry[1] = time.time()
        entry[2] = 0
        return int(entry[0])

    def add(self, name: str, n: int) -> None:
        self.tasks.setdefault(name, [1, time.time(), 0])[2] += n

    def state(self) -> dict[str, list[float]]:
        return self.tasks


_ENGINES: dict[str, Any] = {}  # one engine per worker process and configuration


def _materialize_weights(data: bytes) -> Path:
    """The weights bytes as a file named by their hash (written once per node)."""
    digest = hashlib.sha256(data).hexdigest()[:16]
    folder = Path(tempfile.gettempdir()) / 'orstereo_ros-weights'
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f'{digest}.safetensors'
    if not path.is_file():
        tmp = folder / f'{digest}.{os.getpid()}-{secrets.token_hex(3)}.tmp'
        tmp.write_bytes(data)
        os.replace(tmp, path)
    return path


def _engine(options: ProcessOptions, weights: bytes | None) -> tuple[Any, bool]:
    """This worker's engine for `options` (built on first use, then reused), and whether this
    call built it. The engine follows this task's Ray assignment (engine.placement: device
    auto on the GPUs Ray gave it, the CPU when none, also on a GPU node; threads = its
    num_cpus), which is part of the key: a worker reused for a task given other resources
    builds another."""
    if weights is not None:
        options = options.with_params(weights=str(_materialize_weights(weights)))
    key = json.dumps([options.backend, options.engine_config().settings(), ray_assignment()],
                     sort_keys=True, default=str)
    built = key not in _ENGINES
    if built:
        _ENGINES[key] = make_backend(options)
    return _ENGINES[key], built


def _fetch(bag: StoredBag, scratch: Path) -> Path:
    """The bag as a local path: itself when local, else its files downloaded into scratch."""
    if bag.location.is_local:
        return bag.location.local_path
    if not bag.is_folder:
        target = scratch / bag.location.name
        download(bag.location, target)
        return target
    folder = scratch / bag.location.name
    for file in bag.files:
        download(bag.location.child(file.name), folder / file.name)
    return folder


def _publish(local: Path, dest: Location) -> list[list[Any]]:
    """Upload a finished output (a file, or a bag folder: its .mcap files, metadata.yaml last)
    to `dest`; its files as [[name, size], ...] (names inside a folder)."""
    if local.is_file():
        upload(local, dest)
        return [[dest.name, local.stat().st_size]]
    files = sorted(local.iterdir(), key=lambda p: (p.name == METADATA_FILE, p.name))
    if dest.is_local:  # a whole folder appears at once: copied beside, renamed into place
        tmp = dest.local_path.with_name(
            f'{dest.name}.incomplete-{os.getpid()}-{secrets.token_hex(3)}')
        shutil.copytree(local, tmp)
        try:
            os.rename(tmp, dest.local_path)
        except OSError:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    else:
        for file in files:
            upload(file, dest.child(file.name))
    return [[f.name, f.stat().st_size] for f in files]


def _part_metadata(part: Path) -> dict[str, Any]:
    """The metadata of one part's file (topics with counts, times), for the bag's
    metadata.yaml."""
    with BagReader(part, on_error='stop') as reader:
        topics = [TopicMetadata(t.name, t.type, 'cdr', list(t.qos_profiles), t.type_hash,
                                t.message_count) for t in reader.topics.values()]
        count = reader.message_count
        start, end = reader.time_range() if count else (0, 0)
    meta = BagMetadata(topics, [part.name], [FileInfo(part.name, start, end - start, count)],
                       start, end - start, count)
    return meta.to_dict()


def _announce_pid(pid_dir: Path, name: str) -> None:
    """Test hook: write this worker's pid to '<name>.pid'; when '<name>.hold' exists, take it
    away and wait (to be killed)."""
    tmp = pid_dir / f'{name}.{os.getpid()}.tmp'
    tmp.write_text(str(os.getpid()))
    os.replace(tmp, pid_dir / f'{name}{PID_FILE_SUFFIX}')
    hold = pid_dir / f'{name}{HOLD_FILE_SUFFIX}'
    if hold.exists():
        hold.unlink(missing_ok=True)
        time.sleep(_HOLD_SECONDS)


def run_task(spec: TaskSpec, options: ProcessOptions, topics: dict[str, str | None] | None,
             weights: bytes | None, tracker: Any, pid_dir: Path | None) -> dict[str, Any]:
    """Run one task; returns its result as a dict (frames, failures, seconds, error, log,
    committed, marker, pid, runtime, attempt).

    Every attempt starts from nothing in a scratch folder of its own, removed at the end; the
    output appears at its destination whole (one object per file, a folder renamed in) and
    its marker after it. An OrstereoError (a damaged or unusable bag) is returned as
    {'error': ...}: it would fail again. Anything else raises, and Ray retries the task.
    """
    attempt = 1
    if tracker is not None:
        import ray

        attempt = ray.get(tracker.start.remote(spec.name))
    lines: list[str] = []
    dropped = [0]

    def log(text: str) -> None:
        if len(lines) < MAX_LOG_LINES:
            lines.append(text)
        else:
            dropped[0] += 1

    first = [True]

    def on_frame() -> None:
        if first[0] and pid_dir is not None:
            _announce_pid(pid_dir, spec.name)
        first[0] = False
        if tracker is not None:
            tracker.add.remote(spec.name, 1)

    start = time.perf_counter()
    worker: dict[str, Any] = {'pid': os.getpid(), 'built': False, 'attempt': attempt}
    base = os.environ.get(SCRATCH_ENV) or None
    scratch = Path(tempfile.mkdtemp(prefix='orstereo-task-', dir=base))
    try:
        # A retry starts from nothing: what an earlier attempt left at the destination (the
        # driver claimed it and removed what it did not mean to keep) goes, marker first.
        remove(marker_location(spec.output))
        remove(spec.output)
        backend, worker['built'] = _engine(options, weights)
        worker['runtime'] = f'{backend.device}: {backend.runtime}'
        fetch_start = time.perf_counter()
        bag = _fetch(spec.bag, scratch / 'in')
        worker['download_s'] = time.perf_counter() - fetch_start
        local_out = scratch / 'out' / spec.output.name
        local_out.parent.mkdir(parents=True)
        summary = process_bag(bag, local_out, options, backend=backend, topics=topics,
                              log=log, window=spec.window, on_frame=on_frame,
                              done_status=PART_STATUS if spec.window else 'complete')
        status = read_custom_data(local_out).get(STATUS_KEY)
        epe = None
        if spec.evaluate and summary.frames and spec.bag.location.is_local:
            epe = evaluate_epe(local_out, bag)
        put_start = time.perf_counter()
        outputs = _publish(local_out, spec.output)
        committed = status in ('complete', PART_STATUS)
        marker = None
        if committed:
            marker = CommitMarker(spec.recipe, outputs, summary.frames, summary.failures,
                                  _part_metadata(local_out) if spec.window else None)
            write_marker(spec.output, marker)
        worker['upload_s'] = time.perf_counter() - put_start
    except OrstereoError as err:
        return {'error': str(err), 'frames': 0, 'failures': 0, 'seconds': [],
                'wall': time.perf_counter() - start, 'log': lines, 'committed': False,
                **worker}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    if dropped[0]:
        lines.append(f'... and {dropped[0]} more lines')
    return {'error': '; '.join(summary.errors) or None, 'frames': summary.frames,
            'failures': summary.failures, 'seconds': summary.seconds, 'epe': epe,
            'wall': time.perf_counter() - start, 'log': lines, 'committed': committed,
            'status': status, 'marker': None if marker is None else marker.to_json(),
            **worker}
