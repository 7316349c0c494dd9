"""Offline processing of recorded stereo bags: the node's synchronizer (ros/pipeline/sync.py)
pairs the frames and its frame pipeline (ros/pipeline/frame.py) runs the backend and builds the
outputs, so a bag gives the messages the live node publishes for it (docs/NODE.md)."""

from __future__ import annotations

import collections
import enum
import glob
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from orstereo_ros import signals
from orstereo_ros.bag.qos import RELIABLE
from orstereo_ros.bag.reader import BagMessage, BagReader, TopicInfo, read_custom_data
from orstereo_ros.bag.writer import TEMPORARY_MARK, BagWriter, Compression
from orstereo_ros.engine import EngineConfig, StereoBackend, create_backend
from orstereo_ros.errors import BagError, InputError, OrstereoError
from orstereo_ros.ros.parameters import table as P
from orstereo_ros.ros.pipeline.colour import COLOUR_INPUT, ColourCache
from orstereo_ros.ros.pipeline.frame import OUTPUTS
from orstereo_ros.ros.pipeline.processor import (
    EventKind,
    FrameEvent,
    FrameProcessor,
    ProcessorSettings,
)
from orstereo_ros.ros.pipeline.sync import StereoSet, StereoSynchronizer, TimeJump
from orstereo_ros.stamps import stamp_ns

__all__ = [
    'DAMAGE_KEY', 'FAILURES_KEY', 'FRAMES_KEY', 'INPUT_KEY', 'OUTPUT_KEY', 'STATUS_KEY',
    'OutputState', 'ProcessOptions', 'ProcessSummary', 'StereoTopics', 'copy_topic',
    'find_stereo_topics', 'is_output_bag', 'make_backend', 'output_state', 'process_bag',
    'remove_output',
]

IMAGE = 'sensor_msgs/msg/Image'
COMPRESSED_IMAGE = 'sensor_msgs/msg/CompressedImage'
COMPRESSED_SUFFIX = '/compressed'  # image_transport: <image topic>/compressed
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'
# Preferred left image names, best first (stereo_image_proc subscribes to image_rect).
_IMAGE_NAMES = ('image_rect', 'image_rect_color', 'image_rect_mono', 'image_raw', 'image')
# Every output bag carries these rosbag2 custom_data keys (metadata.yaml, and the MCAP 'rosbag2'
# record of a bare .mcap): OUTPUT_KEY marks it as ours, so that a rerun over a folder skips it.
OUTPUT_KEY = 'orstereo_ros.output'      # 'process_bag'
STATUS_KEY = 'orstereo_ros.status'  # 'complete' | 'input_damaged' | 'interrupted' | 'partial'
DAMAGE_KEY = 'orstereo_ros.input_damage'  # with 'input_damaged': the first damage
INPUT_KEY = 'orstereo_ros.input'        # the input bag's path
FRAMES_KEY = 'orstereo_ros.frames'      # frames processed
FAILURES_KEY = 'orstereo_ros.failures'  # failures counted (complete outputs only)
_MAX_LISTED_DECODE_ERRORS = 10
# A time window reads this much before and after itself, so that a frame whose left and right
# images (or camera_info) were logged on either side of the boundary is still paired; only the
# frames whose left stamp lies inside the window are processed.
WINDOW_MARGIN_NS = 1_000_000_000


def is_output_bag(path: str | os.PathLike[str]) -> bool:
    """True when `path` is a bag written by process_bag (its custom_data has OUTPUT_KEY).

    A bag whose metadata cannot be read is not ours: False.
    """
    try:
        return read_custom_data(path).get(OUTPUT_KEY) == 'process_bag'
    except OrstereoError:
        return False


class OutputState(enum.Enum):
    """What is at an output path, read back from the disk (output_state)."""

    MISSING = 'missing'        # nothing there
    COMPLETE = 'complete'      # ours, status complete, frame count matching its disparity
    INCOMPLETE = 'incomplete'  # ours, but interrupted, partial, input_damaged, or not matching
    FOREIGN = 'foreign'        # something process_bag did not write (never removed)


def output_state(path: str | os.PathLike[str]) -> OutputState:
    """Read back what is at `path`: COMPLETE only when the marker says 'complete' and its
    FRAMES_KEY equals the number of DisparityImage messages the bag holds."""
    path = Path(path)
    if not (path.exists() or path.is_symlink()):
        return OutputState.MISSING
    try:
        data = read_custom_data(path)
    except OrstereoError:
        return OutputState.FOREIGN
    if data.get(OUTPUT_KEY) != 'process_bag':
        return OutputState.FOREIGN
    if data.get(STATUS_KEY) != 'complete':
        return OutputState.INCOMPLETE
    try:
        with BagReader(path, on_error='stop') as reader:
            if reader.damage:
                return OutputState.INCOMPLETE
            written = sum(t.message_count for t in reader.topics.values()
                          if t.type == 'stereo_msgs/msg/DisparityImage')
    except OrstereoError:
        return OutputState.INCOMPLETE
    return OutputState.COMPLETE if data.get(FRAMES_KEY) == str(written) else \
        OutputState.INCOMPLETE


def remove_output(path: str | os.PathLike[str]) -> None:
    """Remove an output of process_bag (file or bag folder) and the temporaries a killed
    writer left beside it ('<name>.incomplete-*').

    Raises:
        BagError: `path` holds something process_bag did not write.
    """
    path = Path(path)
    if output_state(path) is OutputState.FOREIGN:
        raise BagError(f'refusing to remove {path}: it is not an output of process_bag')
    for victim in [path, *path.parent.glob(f'{glob.escape(path.name)}{TEMPORARY_MARK}*')]:
        if victim.is_dir() and not victim.is_symlink():
            shutil.rmtree(victim, ignore_errors=True)
        elif victim.exists() or victim.is_symlink():
            victim.unlink(missing_ok=True)


def make_backend(options: ProcessOptions) -> StereoBackend:
    """The backend the options' parameters name, with their EngineConfig.

    Raises:
        OrstereoError: unknown backend, or one that cannot be built (see create_backend).
    """
    return create_backend(options.backend, options.engine_config())


class StereoTopics(NamedTuple):
    """The four input topics of a stereo pair, and the namespace outputs go in."""

    left_image: str
    right_image: str
    left_info: str | None  # None only from find_stereo_topics(require_info=False)
    right_info: str | None
    namespace: str

    def output(self, name: str) -> str:
        """'/ns' + '/' + name, e.g. '/stereo/disparity'."""
        return f'{self.namespace.rstrip("/")}/{name}' if self.namespace.strip('/') else f'/{name}'


def _base_topic(image_topic: str) -> str:
    """The image topic a transport topic belongs to ('.../image_rect/compressed' ->
    '.../image_rect'); a raw topic is its own base."""
    if image_topic.endswith(COMPRESSED_SUFFIX):
        return image_topic[:-len(COMPRESSED_SUFFIX)]
    return image_topic


def info_topic(image_topic: str) -> str:
    """Sibling camera_info of an image topic (image_transport's getCameraInfoTopic)."""
    return _base_topic(image_topic).rsplit('/', 1)[0] + '/camera_info'


def find_stereo_topics(topics: dict[str, TopicInfo], *, left_image: str | None = None,
                       right_image: str | None = None, left_info: str | None = None,
                       right_info: str | None = None, source: str = 'bag',
                       require_info: bool = True) -> StereoTopics:
    """Find '<ns>/left/<image>' + '<ns>/right/<image>' Image topics and their camera_info
    (with require_info False, a camera_info that is not there is None instead of an error).

    Names given explicitly win; the rest are derived (camera_info as a sibling of the image,
    the right image by replacing 'left' with 'right'). A pair recorded compressed
    ('<ns>/left/<image>/compressed', sensor_msgs/CompressedImage, image_transport's naming)
    is found too; raw images win when a bag holds both.

    Raises:
        BagError: nothing found, several candidate pairs, missing or mistyped topics.
    """
    def norm(name: str | None) -> str | None:
        if name is None:
            return None
        for cand in (name, '/' + name.lstrip('/'), name.lstrip('/')):
            if cand in topics:
                return cand
        raise BagError(f'topic {name!r} is not in {source}; it has {sorted(topics)}')

    left_image, right_image = norm(left_image), norm(right_image)
    left_info, right_info = norm(left_info), norm(right_info)
    if left_image is None:
        images = [t for t, info in topics.items() if info.type == IMAGE]
        compressed = [t for t, info in topics.items() if info.type == COMPRESSED_IMAGE
                      and t.endswith(COMPRESSED_SUFFIX)]
        pairs = []
        for name in _IMAGE_NAMES:
            for candidates, suffix in ((images, ''), (compressed, COMPRESSED_SUFFIX)):
                for topic in candidates:
                    head, _, leaf = _base_topic(topic).rpartition('/')
                    if leaf == name and head.endswith('left'):
                        right = head[:-len('left')] + 'right/' + leaf + suffix
                        if right in topics:
                            pairs.append((topic, right))
                if pairs:
                    break
            if pairs:
                break
        if not pairs:
            msg = (f'no stereo pair found in {source}: expected Image topics <ns>/left/image_rect '
                   f'and <ns>/right/image_rect (or image_rect_color, image_raw; or their '
                   f'/compressed CompressedImage topics); Image and CompressedImage topics are '
                   f'{sorted(images + compressed)}. Name them with --left-image/--right-image')
            raise BagError(msg)
        if len(pairs) > 1 and right_image is None:
            msg = (f'several stereo pairs in {source}: {pairs}; choose one with --left-image '
                   f'(and --right-image)')
            raise BagError(msg)
        left_image = pairs[0][0]
        right_image = right_image or pairs[0][1]
    if right_image is None:
        head, _, leaf = left_image.rpartition('/')
        guess = head.replace('left', 'right') + '/' + leaf
        if guess not in topics:
            raise BagError(f'no right image topic {guess!r} in {source}; name it --right-image')
        right_image = guess
    if left_info is None and info_topic(left_image) in topics:
        left_info = info_topic(left_image)
    if right_info is None and info_topic(right_image) in topics:
        right_info = info_topic(right_image)
    for what, name in (('left camera_info', left_info), ('right camera_info', right_info)):
        if name is None and require_info:
            msg = (f'no {what} topic in {source} (looked for a camera_info sibling of the '
                   f'images); name it with --left-info/--right-info')
            raise BagError(msg)
    for name, expected in ((left_image, (IMAGE, COMPRESSED_IMAGE)),
                           (right_image, (IMAGE, COMPRESSED_IMAGE)),
                           (left_info, (CAMERA_INFO,)), (right_info, (CAMERA_INFO,))):
        if name is not None and topics[name].type not in expected:
            raise BagError(f'topic {name} in {source} has type {topics[name].type}, '
                           f'expected {" or ".join(expected)}')
    head = _base_topic(left_image).rpartition('/')[0]
    namespace = head[:-len('left')].rstrip('/') if head.endswith('left') else head
    return StereoTopics(left_image, right_image, left_info, right_info, namespace)


def node_defaults() -> dict[str, Any]:
    """The node's parameter values at their defaults (ros/parameters/table.py PARAMS)."""
    return {spec.name: spec.default for spec in P.PARAMS}


@dataclass
class ProcessOptions:
    """What process_bag computes and writes: the node's parameter values (backend, engine,
    outputs, synchronizer: the same settings, defaults and frame processor as the live node)
    and what only offline processing has.

    Attributes:
        params: the node's parameter values (node_defaults, a --params-file, -p, flags).
        inputs: input topics copied to the output: 'none', 'stereo' or 'all'.
        left_out: outputs (keys of OUTPUTS) not written although switched on (--no-depth).
        compression, metadata_yaml: how the output bag is written.
        progress: show a progress bar.
    """

    params: dict[str, Any] = field(default_factory=node_defaults)
    inputs: str = 'stereo'
    left_out: frozenset[str] = frozenset()
    compression: Compression | str = Compression.ZSTD
    metadata_yaml: bool = True
    progress: bool = True

    @property
    def backend(self) -> str:
        """The backend's name."""
        return str(self.params['backend'])

    def engine_config(self) -> EngineConfig:
        """The EngineConfig the node runs with these parameters."""
        return P.engine_config(self.params)

    def settings(self) -> ProcessorSettings:
        """The frame processor's settings (as the node builds them)."""
        return ProcessorSettings.from_params(self.params)

    def wanted(self) -> set[str]:
        """The outputs to write (keys of OUTPUTS): the switched-on ones, less left_out."""
        return self.settings().wanted() - self.left_out

    def with_params(self, **changes: Any) -> ProcessOptions:
        """A copy with some parameter values changed."""
        return replace(self, params={**self.params, **changes})


@dataclass
class ProcessSummary:
    """What happened to one bag."""

    input: Path
    output: Path
    frames: int = 0
    failures: int = 0
    seconds: list[float] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    # frames written with a warned event, by its reason (FrameEvent.reason): float_rescaled,
    # camera_info_missing (no depth, no cloud), non_finite_output (written invalid), ...
    warned: collections.Counter[str] = field(default_factory=collections.Counter)
    duplicates: int = 0  # images ignored: their stamp came on their topic already (not failures)

    def record(self, event: FrameEvent, stamp_ns: int, warn_once: Callable[[str, str], None],
               log: Callable[[str], None]) -> None:
        """One event of the frame processor, counted as the node counts it on /diagnostics: a
        dropped or failed frame is a failure (logged), a warned one is warned once per bag."""
        if event.kind is not EventKind.WARNED:
            self.failures += 1
            log(f'frame at stamp {stamp_ns} ns failed: {event.message}')
            return
        self.warned[event.reason] += 1
        warn_once(event.reason, f'frame at stamp {stamp_ns} ns: {event.message} (and every '
                  f'such frame after it)')

    @property
    def mean_seconds(self) -> float:
        """Mean wall time per processed frame (backend + message building)."""
        return float(np.mean(self.seconds)) if self.seconds else 0.0

    @property
    def ok(self) -> bool:
        """True when every frame was processed and nothing was named in errors (damage, a
        mismatch, duplicate images: those are no failures, but the recording had them)."""
        return self.failures == 0 and not self.errors

    def line(self) -> str:
        """The one-line summary printed at the end."""
        rescaled = (f', {self.warned["float_rescaled"]} float pairs rescaled to [0, 1]'
                    if self.warned['float_rescaled'] else '')
        no_info = (f', {self.warned["camera_info_missing"]} without camera_info'
                   if self.warned['camera_info_missing'] else '')
        duplicates = (f', {self.duplicates} duplicate images ignored' if self.duplicates
                      else '')
        return (f'{self.input}: {self.frames} frames, {self.failures} failures{rescaled}'
                f'{no_info}{duplicates}, {self.mean_seconds:.3f} s/frame -> {self.output}')


def copy_topic(writer: BagWriter, info: TopicInfo) -> None:
    """Add a topic to `writer` as `info` describes it (type, QoS, schema, type hash)."""
    writer.add_topic(info.name, info.type, info.qos_profiles or [RELIABLE],
                     definition=info.schema_text or None,
                     encoding=info.schema_encoding or 'ros2msg',
                     topic_type_hash=info.type_hash or None)



def _colour_topic(stereo: StereoTopics, topics: dict[str, TopicInfo]) -> str | None:
    """The bag's colour image for the cloud (ros/pipeline/colour.py COLOUR_INPUT, raw or
    compressed as the left image), or None."""
    name = stereo.output(COLOUR_INPUT)
    if stereo.left_image.endswith(COMPRESSED_SUFFIX):
        name += COMPRESSED_SUFFIX
    return name if name in topics else None


def stereo_topics_of(reader: BagReader, path: str | Path, topics: dict[str, str] | None = None,
                     require_info: bool = True) -> StereoTopics:
    """The stereo topics of an open bag; a damaged bag without them names its damage."""
    try:
        return find_stereo_topics(reader.topics, source=str(path), require_info=require_info,
                                  **(topics or {}))
    except BagError as err:
        if not reader.damage:
            raise
        msg = (f'{reader.damage[0]}; the part before the damage holds no usable stereo '
               f'pair ({len(reader.topics)} topics)')
        raise BagError(msg) from err


def process_bag(input_path: str | os.PathLike[str], output_path: str | os.PathLike[str],
                options: ProcessOptions | None = None, *, backend: StereoBackend | None = None,
                topics: dict[str, str | None] | None = None,
                log: Callable[[str], None] = print,
                window: tuple[int, int] | None = None,
                on_frame: Callable[[], None] | None = None,
                done_status: str = 'complete') -> ProcessSummary:
    """Process every stereo frame of a bag into a new bag.

    The output holds the copied inputs (options.inputs) plus the outputs the live node
    publishes for the same frames, under the same names and built by the same code
    (ros/pipeline/frame.py, OUTPUTS): `<ns>/disparity` (stereo_msgs/DisparityImage),
    `<ns>/occlusion` (mono8 mask, 255 = occluded), `<ns>/confidence` (32FC1), `<ns>/points2`
    (PointCloud2) and `<ns>/depth/image_rect` (32FC1 m, NaN invalid) with
    `<ns>/depth/camera_info` (options.depth), each with the left image's stamp and the left
    optical frame. Frames are paired by the node's synchronizer (ros/pipeline/sync.py,
    camera_info cached). The images may be raw or compressed. Its custom_data marks it as ours
    (OUTPUT_KEY) with STATUS_KEY 'complete', or 'interrupted' (Ctrl-C, SIGTERM) / 'partial'
    (an exception) with the frames processed until then; it is a finished, valid bag in every
    case (see BagWriter), also when the input is damaged part way: everything readable is
    processed (a corrupt chunk costs its own messages), the damage is in summary.errors, and
    STATUS_KEY is 'input_damaged' with the first damage under DAMAGE_KEY.
    A message that cannot be decoded, or of another type than its topic, is a counted
    failure, named in summary.errors, and the frames after it are processed; so is a frame
    stamped before 1970. An input topic that cannot be copied is named in summary.errors. An
    image recorded twice (its topic's last stamp again) is processed once: the duplicates are
    named in summary.errors and counted in summary.duplicates, not as failures (the copied
    inputs keep them, as recorded).

    Args:
        topics: optional explicit names: left_image, right_image, left_info, right_info.
        backend: a ready backend (else built from options.backend / backend_options).
        log: where per-frame failures are reported.
        window: (start, stop) ns: only the frames whose left stamp is in [start, stop), and
            the copied messages logged in it (the messages within WINDOW_MARGIN_NS outside
            it are read, to pair frames across the boundary). None: the whole bag.
        on_frame: called after each frame is processed or counted as failed.
        done_status: STATUS_KEY of a finished output ('window_complete' for a window part of
            a split bag, fleet_task.PART_STATUS: alone it is no complete bag).

    Raises:
        BagError: the input cannot be opened, holds no stereo pair, or the output cannot be
            written (disk full: the unfinished output is removed).
    """
    options = options or ProcessOptions()
    summary = ProcessSummary(Path(input_path), Path(output_path))
    # 'skip': a corrupt chunk costs its own messages; the chunks after it are still read.
    with BagReader(input_path, on_error='skip') as reader:
        stereo = stereo_topics_of(reader, input_path, topics)
        if backend is None:
            backend = make_backend(options)
        all_topics = reader.topics
        copied = {'none': [], 'stereo': list(stereo[:4]), 'all': list(all_topics)}.get(
            options.inputs)
        if copied is None:
            raise BagError(f"inputs must be 'none', 'stereo' or 'all', got {options.inputs!r}")
        copied = _not_shadowed(copied, stereo, options, log)
        counts = (all_topics[stereo.left_image].message_count,
                  all_topics[stereo.right_image].message_count)
        if counts[0] != counts[1] and window is None:
            log(f'warning: {input_path}: {counts[0]} left images but {counts[1]} right images; '
                f'unpaired and duplicate images will be reported')
        colour_topic = _colour_topic(stereo, all_topics)
        read_topics = set(copied) | set(stereo[:4]) | ({colour_topic} - {None})
        marker = {OUTPUT_KEY: 'process_bag', STATUS_KEY: 'partial',
                  INPUT_KEY: str(input_path), FRAMES_KEY: '0'}
        inside = _Window(window)
        with BagWriter(output_path, compression=options.compression,
                       metadata_yaml=options.metadata_yaml, custom_data=marker) as writer:
            bar: Any = None  # made inside the try, so a signal there is labelled 'interrupted'
            try:
                copied = _copy_topics(writer, [all_topics[name] for name in copied], summary,
                                      log)
                bar = progress_bar(min(counts) if window is None else None,
                                str(summary.input.name), options.progress)
                if on_frame is not None:
                    bar = _Tee(bar, on_frame)
                run = _BagRun(backend, options, stereo, writer, summary, log, inside, bar,
                              colour=colour_topic is not None)
                # Raw payloads: copied topics are written as recorded, and the stereo topics
                # are decoded one message at a time, so that a bad payload costs one message.
                for item in reader.messages(read_topics, *inside.read_range(), decode=False):
                    # A first signal stops here, between frames: the bag holds whole frames.
                    signals.raise_if_stopped()
                    if item.type != all_topics[item.topic].type:
                        # Another type under the same name (another file of a split bag):
                        # neither copied under the topic's schema nor decoded as it.
                        if inside.holds(item.log_time_ns):
                            run.skip(BagError(f'{input_path}: a {item.type} message on '
                                              f'{item.topic} at log time {item.log_time_ns} '
                                              f'ns, a {all_topics[item.topic].type} topic'))
                        continue
                    if item.topic in copied and inside.holds(item.log_time_ns):
                        writer.write_serialized(item.topic, item.data, item.log_time_ns,
                                                item.publish_time_ns)
                    if item.topic in stereo[:4]:
                        run.feed(reader, item)
                    elif item.topic == colour_topic:
                        run.keep_colour(reader, item)
                signals.raise_if_stopped()
                run.finish()
                # Everything readable was processed; a damaged input is said so, and is not
                # 'complete': a rerun (over a repaired or re-copied input) does it again.
                damage = reader.errors or reader.damage
                writer.custom_data[STATUS_KEY] = 'input_damaged' if damage else done_status
                if damage:
                    writer.custom_data[DAMAGE_KEY] = str(damage[0])[:500]
            except KeyboardInterrupt:
                writer.custom_data[STATUS_KEY] = 'interrupted'
                raise
            finally:
                writer.custom_data[FRAMES_KEY] = str(summary.frames)
                if bar is not None:
                    bar.close()
            _add_failures(summary, run, reader.errors or reader.damage, inside)
            writer.custom_data[FAILURES_KEY] = str(summary.failures)
    return summary


def _not_shadowed(copied: list[str], stereo: StereoTopics, options: ProcessOptions,
                  log: Callable[[str], None]) -> list[str]:
    """The input topics to copy, less those named like an output this run writes (an input
    recorded from the live node, say): both under one name would mix, or clash in type."""
    outputs = {stereo.output(OUTPUTS[key][0]) for key in options.wanted()}
    for name in copied:
        if name in outputs:
            log(f'warning: input topic {name} is not copied: process_bag writes its own {name}')
    return [name for name in copied if name not in outputs]


def _copy_topics(writer: BagWriter, infos: list[TopicInfo], summary: ProcessSummary,
                 log: Callable[[str], None]) -> list[str]:
    """Register the input topics to copy; returns those registered. A topic the output cannot
    describe (no schema, a type neither installed nor defined by the bag) is named in
    summary.errors and left out; the others and the frames go on.

    Raises:
        BagError: the output cannot be written (the writer is closed then).
    """
    done = []
    for info in infos:
        try:
            copy_topic(writer, info)
        except BagError as err:
            if writer.closed:
                raise
            why = f'input topic {info.name} ({info.message_count} messages) not copied: {err}'
            log(f'warning: {why}')
            summary.errors.append(why)
            continue
        done.append(info.name)
    return done


class _Window:
    """A time window [start, stop) ns of a bag, or the whole bag (None)."""

    def __init__(self, window: tuple[int, int] | None) -> None:
        self.window = window

    def holds(self, stamp_ns: int) -> bool:
        """True when `stamp_ns` is inside the window (always, for the whole bag)."""
        return self.window is None or self.window[0] <= stamp_ns < self.window[1]

    def read_range(self) -> tuple[int | None, int | None]:
        """(start, stop) log times to read: the window and its margin; (None, None) for all."""
        if self.window is None:
            return None, None
        return max(self.window[0] - WINDOW_MARGIN_NS, 0), self.window[1] + WINDOW_MARGIN_NS


class _Tee:
    """A progress bar that also calls `on_frame` once per frame."""

    def __init__(self, bar: Any, on_frame: Callable[[], None]) -> None:
        self.bar, self.on_frame = bar, on_frame

    def update(self, n: int = 1) -> None:
        self.bar.update(n)
        for _ in range(n):
            self.on_frame()

    def close(self) -> None:
        self.bar.close()


class _BagRun:
    """The stereo messages of one bag, in log order: decoded, synchronized (the node's
    StereoSynchronizer, camera_info cached) and each frame inside the window processed."""

    def __init__(self, backend: StereoBackend, options: ProcessOptions, stereo: StereoTopics,
                 writer: BagWriter, summary: ProcessSummary, log: Callable[[str], None],
                 inside: _Window, bar: Any, colour: bool = False) -> None:
        self.options, self.stereo, self.writer = options, stereo, writer
        self.summary, self.log, self.inside, self.bar = summary, log, inside, bar
        settings = options.settings()
        self.processor = FrameProcessor(backend, settings)
        self.wanted = options.wanted()
        self.streams = {stereo.left_image: 'left_image', stereo.right_image: 'right_image',
                        stereo.left_info: 'left_info', stereo.right_info: 'right_info'}
        self.unmatched: dict[str, list[int]] = {'left_image': [], 'right_image': []}
        self.duplicates: dict[str, list[int]] = {'left_image': [], 'right_image': []}
        self.decode_errors: list[BagError] = []
        # The cloud's colour: the bag's left/image_rect_color of the set's stamp, as the node
        # takes it while that topic is published (None: the left image).
        self.colours = ColourCache(self._warn_once) if colour else None
        self.sync = StereoSynchronizer(
            queue_size=settings.sync.queue_size, approximate=settings.sync.approximate,
            slop=settings.sync.slop_s, on_time_jump=self._on_time_jump,
            cache_camera_info=settings.sync.cache_camera_info,
            on_discard=lambda stream, stamp: self.unmatched[stream].append(stamp),
            on_duplicate=lambda stream, stamp: self.duplicates[stream].append(stamp))
        self._warned: set[str] = set()

    def feed(self, reader: BagReader, item: BagMessage) -> None:
        """One raw message of a stereo topic; processes the frames it completes."""
        try:
            msg = reader.decode(item)
        except BagError as err:
            self.skip(err)
            return
        # The bag's log time is the clock of the camera_info hold (sync.py, camera_info.py).
        self._frames(self.sync.feed(self.streams[item.topic], msg, stamp_ns(msg),
                                    item.log_time_ns))

    def keep_colour(self, reader: BagReader, item: BagMessage) -> None:
        """One colour image for the cloud, kept by stamp (one that cannot be decoded is
        skipped, counted)."""
        try:
            msg = reader.decode(item)
            self.colours.put(msg, stamp_ns(msg))
        except (BagError, InputError) as err:
            self.skip(err if isinstance(err, BagError) else BagError(f'{item.topic}: {err}'))

    def skip(self, err: BagError) -> None:
        """A message that cannot be used (undecodable, mistyped): counted and named."""
        self.decode_errors.append(err)
        if len(self.decode_errors) <= _MAX_LISTED_DECODE_ERRORS:
            self.log(f'skipped: {err}')

    def finish(self) -> None:
        """End of the bag: the frames still waiting for camera_info; leftovers unmatched."""
        self._frames(self.sync.drain())

    def _frames(self, sets: list[StereoSet]) -> None:
        for found in sets:
            if self.inside.holds(found.stamp_ns):
                self._process(found)
                self.bar.update(1)

    def _process(self, found: StereoSet) -> None:
        """Run the frame processor on one set; write its outputs (all or none) and take its
        events into the summary."""
        if found.stamp_ns < 0:  # MCAP log times are unsigned: its outputs cannot be written
            self.summary.failures += 1
            self.log(f'frame at stamp {found.stamp_ns} ns failed: a stamp before 1970 cannot '
                     f'be the log time of its outputs')
            return
        colour = None if self.colours is None else \
            (lambda frame: self.colours.colour_for(frame.stamp_ns, frame.left, wait=0.0))
        with signals.interruptible():  # a second signal drops the frame in flight
            done = self.processor.process(found, self.wanted, colour)
        for event in done.events:
            self.summary.record(event, found.stamp_ns, self._warn_once, self.log)
        if not done.made:
            return
        # All outputs of a frame, and the count with them: a signal only sets the event that
        # the loop reading the bag checks between frames (orstereo_ros.signals).
        for key, msg in done.messages.items():
            self.writer.write(self.stereo.output(OUTPUTS[key][0]), msg, found.stamp_ns)
        self.summary.seconds.append(done.seconds)
        self.summary.frames += 1
        self.writer.custom_data[FRAMES_KEY] = str(self.summary.frames)

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.log(f'warning: {message}')

    def _on_time_jump(self, jump: TimeJump) -> None:
        self.log(f'warning: stamps jump back {jump.seconds:.3f} s on {jump.stream} '
                 f'({jump.from_ns} -> {jump.to_ns} ns): pairing starts over there')


def _add_failures(summary: ProcessSummary, run: _BagRun, damage: list[BagError],
                  inside: _Window) -> None:
    """Count and name what was lost: unpaired images, frames without camera_info, undecodable
    messages (the first few named), damage; and name the duplicate images ignored (no
    failures: their frame was processed once). In a window, only the images stamped inside it."""
    for stream, name in (('left_image', 'left'), ('right_image', 'right')):
        unmatched = sorted(s for s in run.unmatched[stream] if inside.holds(s))
        duplicates = sorted(s for s in run.duplicates[stream] if inside.holds(s))
        summary.failures += len(unmatched)
        summary.duplicates += len(duplicates)
        if unmatched:
            summary.errors.append(
                f'{len(unmatched)} {name} images had no partner with a matching stamp '
                f'(first at {unmatched[0]} ns); use --slop to pair approximately')
        if duplicates:
            summary.errors.append(
                f'{len(duplicates)} duplicate {name} images (same stamp) ignored (first at '
                f'{duplicates[0]} ns): each frame was processed once')
    no_info = summary.warned['camera_info_missing']
    if no_info:
        summary.errors.append(f'{no_info} frames had no camera_info: written without depth and '
                              f'cloud (f = t = 0)')
    decode_errors = run.decode_errors
    summary.failures += len(decode_errors)
    summary.errors.extend(str(err) for err in decode_errors[:_MAX_LISTED_DECODE_ERRORS])
    if len(decode_errors) > _MAX_LISTED_DECODE_ERRORS:
        summary.errors.append(f'{len(decode_errors) - _MAX_LISTED_DECODE_ERRORS} more '
                              f'messages could not be decoded')
    summary.errors.extend(str(err) for err in damage)


def progress_bar(total: int | None, name: str, enabled: bool) -> Any:
    """A tqdm bar over frames; a disabled (silent, no-op) one unless `enabled`."""
    from tqdm import tqdm

    return tqdm(total=total, desc=name, unit='frame', dynamic_ncols=True, disable=not enabled)
