"""Offline processing of recorded stereo bags: pair frames, run a backend, write outputs."""

from __future__ import annotations

import enum
import glob
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from orstereo_ros.bag.qos import RELIABLE
from orstereo_ros.bag.reader import BagMessage, BagReader, TopicInfo, read_custom_data
from orstereo_ros.bag.signals import signals_held
from orstereo_ros.bag.writer import TEMPORARY_MARK, BagWriter, Compression
from orstereo_ros.errors import BagError, OrstereoError

__all__ = [
    'FAILURES_KEY', 'FRAMES_KEY', 'INPUT_KEY', 'OUTPUT_KEY', 'OUTPUT_TOPICS', 'STATUS_KEY', 'Frame',
    'FramePairer', 'OutputState', 'ProcessOptions', 'ProcessSummary', 'StereoTopics',
    'copy_topic', 'find_stereo_topics', 'is_output_bag', 'make_backend', 'output_state',
    'process_bag', 'remove_output',
]

IMAGE = 'sensor_msgs/msg/Image'
COMPRESSED_IMAGE = 'sensor_msgs/msg/CompressedImage'
COMPRESSED_SUFFIX = '/compressed'  # image_transport: <image topic>/compressed
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'
# Preferred left image names, best first (stereo_image_proc subscribes to image_rect).
_IMAGE_NAMES = ('image_rect', 'image_rect_color', 'image_rect_mono', 'image_raw', 'image')
# As the live node names them; depth/image_rect + depth/camera_info are a REP 118 pair.
OUTPUT_TOPICS = ('disparity', 'occlusion', 'points2', 'depth/image_rect', 'depth/camera_info')
# Every output bag carries these rosbag2 custom_data keys (metadata.yaml, and the MCAP 'rosbag2'
# record of a bare .mcap): OUTPUT_KEY marks it as ours, so that a rerun over a folder skips it.
OUTPUT_KEY = 'orstereo_ros.output'      # 'process_bag'
STATUS_KEY = 'orstereo_ros.status'      # 'complete' | 'interrupted' | 'partial'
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
    INCOMPLETE = 'incomplete'  # ours, but interrupted, partial, or not matching its marker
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


def make_backend(options: ProcessOptions) -> Any:
    """The backend options.backend with its options; a max_disparity (px) is rounded up.

    Raises:
        OrstereoError: unknown backend, or one that cannot be built (see create_backend).
    """
    from orstereo_ros.engine import create_backend

    backend_options = dict(options.backend_options)
    if options.max_disparity is not None:
        backend_options.setdefault('max_disparity', int(np.ceil(options.max_disparity)))
    return create_backend(options.backend, **backend_options)


class StereoTopics(NamedTuple):
    """The four input topics of a stereo pair, and the namespace outputs go in."""

    left_image: str
    right_image: str
    left_info: str
    right_info: str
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


def _info_topic(image_topic: str) -> str:
    """Sibling camera_info of an image topic (image_transport's getCameraInfoTopic)."""
    return _base_topic(image_topic).rsplit('/', 1)[0] + '/camera_info'


def find_stereo_topics(topics: dict[str, TopicInfo], *, left_image: str | None = None,
                       right_image: str | None = None, left_info: str | None = None,
                       right_info: str | None = None, source: str = 'bag') -> StereoTopics:
    """Find '<ns>/left/<image>' + '<ns>/right/<image>' Image topics and their camera_info.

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
    if left_info is None and _info_topic(left_image) in topics:
        left_info = _info_topic(left_image)
    if right_info is None and _info_topic(right_image) in topics:
        right_info = _info_topic(right_image)
    for what, name in (('left camera_info', left_info), ('right camera_info', right_info)):
        if name is None:
            msg = (f'no {what} topic in {source} (looked for a camera_info sibling of the '
                   f'images); name it with --left-info/--right-info')
            raise BagError(msg)
    for name, expected in ((left_image, (IMAGE, COMPRESSED_IMAGE)),
                           (right_image, (IMAGE, COMPRESSED_IMAGE)),
                           (left_info, (CAMERA_INFO,)), (right_info, (CAMERA_INFO,))):
        if topics[name].type not in expected:
            raise BagError(f'topic {name} in {source} has type {topics[name].type}, '
                           f'expected {" or ".join(expected)}')
    head = _base_topic(left_image).rpartition('/')[0]
    namespace = head[:-len('left')].rstrip('/') if head.endswith('left') else head
    return StereoTopics(left_image, right_image, left_info, right_info, namespace)


class Frame(NamedTuple):
    """A synchronised stereo frame (header stamp of the images, integer ns)."""

    stamp_ns: int
    left: Any
    right: Any
    left_info: Any
    right_info: Any


def _stamp(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


@dataclass
class FramePairer:
    """Pairs left/right images by header stamp (exact, or nearest within slop_ns) and attaches
    the camera_info with the same stamp (or the latest one before it).

    A frame waits for the camera_info of its own stamp until `info_wait` later frames are
    paired; then it takes the latest camera_info before it (the first one when all are later),
    so that a camera_info recorded once or sparsely (latched) does not hold every frame back.
    Unpaired images are counted, never dropped silently: see `unmatched()`.
    """

    topics: StereoTopics
    slop_ns: int = 0
    queue_size: int = 100
    info_wait: int = 2
    _pending: dict[str, dict[int, Any]] = field(default_factory=lambda: {'l': {}, 'r': {}})
    _infos: dict[str, dict[int, Any]] = field(default_factory=lambda: {'l': {}, 'r': {}})
    _ready: list[tuple[int, Any, Any]] = field(default_factory=list)
    unmatched_stamps: dict[str, list[int]] = field(default_factory=lambda: {'l': [], 'r': []})
    errors: list[str] = field(default_factory=list)
    frames: int = 0

    def feed(self, item: BagMessage) -> list[Frame]:
        """Take one bag message; return the frames it completes."""
        t = self.topics
        side = {t.left_image: 'l', t.right_image: 'r'}.get(item.topic)
        if side is not None:
            self._add_image(side, item.msg)
        else:
            info_side = {t.left_info: 'l', t.right_info: 'r'}.get(item.topic)
            if info_side is None:
                return []
            infos = self._infos[info_side]
            infos[_stamp(item.msg)] = item.msg
            if len(infos) > self.queue_size:
                del infos[min(infos)]
        return self._resolve(final=False)

    def finish(self) -> list[Frame]:
        """End of input: resolve what is left; unpaired images become unmatched."""
        frames = self._resolve(final=True)
        for side in ('l', 'r'):
            self.unmatched_stamps[side].extend(sorted(self._pending[side]))
            self._pending[side].clear()
        return frames

    def unmatched(self) -> dict[str, list[int]]:
        """Stamps (ns) of left ('l') and right ('r') images that never found a partner."""
        return self.unmatched_stamps

    def _add_image(self, side: str, msg: Any) -> None:
        other = 'r' if side == 'l' else 'l'
        stamp = _stamp(msg)
        candidates = self._pending[other]
        match = stamp if stamp in candidates else None
        if match is None and self.slop_ns > 0 and candidates:
            nearest = min(candidates, key=lambda s: abs(s - stamp))
            if abs(nearest - stamp) <= self.slop_ns:
                match = nearest
        if match is None:
            self._pending[side][stamp] = msg
            if len(self._pending[side]) > self.queue_size:
                oldest = min(self._pending[side])
                del self._pending[side][oldest]
                self.unmatched_stamps[side].append(oldest)
            return
        partner = candidates.pop(match)
        left, right = (msg, partner) if side == 'l' else (partner, msg)
        # Older unpaired images on either side can no longer pair (stamps arrive in order).
        for s in ('l', 'r'):
            stale = [k for k in self._pending[s] if k < min(stamp, match) - self.slop_ns]
            for k in stale:
                del self._pending[s][k]
                self.unmatched_stamps[s].append(k)
        self._ready.append((_stamp(left), left, right))

    def _info_for(self, side: str, stamp: int, final: bool) -> Any | None:
        infos = self._infos[side]
        if stamp in infos:
            return infos[stamp]
        later = any(s > stamp for s in infos)
        if not (later or final):
            return None  # the info of this stamp may still come
        before = [s for s in infos if s <= stamp]
        if before:
            return infos[max(before)]
        return infos[min(infos)] if infos else None

    def _resolve(self, final: bool) -> list[Frame]:
        out = []
        while self._ready:
            stamp, left, right = self._ready[0]
            li, ri = self._info_for('l', stamp, final), self._info_for('r', stamp, final)
            if not final and len(self._ready) > self.info_wait:
                li = self._info_for('l', stamp, True) if li is None else li
                ri = self._info_for('r', stamp, True) if ri is None else ri
            if li is None or ri is None:
                if not final:
                    break
                self._ready.pop(0)
                missing = 'left' if li is None else 'right'
                self.errors.append(f'no {missing} camera_info for the frame at stamp {stamp} ns')
                continue
            self._ready.pop(0)
            out.append(Frame(stamp, left, right, li, ri))
        self.frames += len(out)
        return out


@dataclass
class ProcessOptions:
    """What process_bag computes and writes."""

    backend: str = 'sgbm'
    backend_options: dict[str, Any] = field(default_factory=dict)
    max_disparity: float | None = None
    inputs: str = 'stereo'  # 'none' | 'stereo' | 'all': input topics copied to the output
    point_cloud: bool = True
    depth: bool = True  # depth/image_rect (32FC1 m, NaN invalid) + depth/camera_info
    padded: bool = True
    use_color: bool = True
    stride: int = 1
    organized: bool = True
    occlusion_threshold: float = 0.5  # cloud keeps points with occlusion <= threshold
    slop_ns: int = 0
    compression: Compression | str = Compression.ZSTD
    metadata_yaml: bool = True
    progress: bool = True


@dataclass
class ProcessSummary:
    """What happened to one bag."""

    input: Path
    output: Path
    frames: int = 0
    failures: int = 0
    seconds: list[float] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    float_rescaled: int = 0  # frames whose float images were scaled into [0, 1]

    @property
    def mean_seconds(self) -> float:
        """Mean wall time per processed frame (backend + message building)."""
        return float(np.mean(self.seconds)) if self.seconds else 0.0

    @property
    def ok(self) -> bool:
        """True when every frame was processed and no damage or mismatch was found."""
        return self.failures == 0 and not self.errors

    def line(self) -> str:
        """The one-line summary printed at the end."""
        rescaled = (f', {self.float_rescaled} float pairs rescaled to [0, 1]'
                    if self.float_rescaled else '')
        return (f'{self.input}: {self.frames} frames, {self.failures} failures{rescaled}, '
                f'{self.mean_seconds:.3f} s/frame -> {self.output}')


def _occlusion_image(occlusion: np.ndarray, header: Any) -> Any:
    """mono8 Image: occlusion probability x 255 (255 = occluded in the right view)."""
    from orstereo_ros.ros.image_codec import numpy_to_image

    mono = np.clip(np.nan_to_num(occlusion) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return numpy_to_image(mono, 'mono8', header=header)


def decode_pair(frame: Frame, warn: Callable[[str], None] | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """The frame's images for the engine, decoded as the live node does: Image or
    CompressedImage (image_codec.stereo_image_to_array), and a float pair outside [0, 1]
    scaled to [0, 1] with one gain (image_codec.scale_float_pair), reported to `warn`.

    Raises:
        InputError: an image cannot be decoded, holds NaN/inf, or the two differ in size.
    """
    from orstereo_ros.errors import InputError
    from orstereo_ros.ros.image_codec import scale_float_pair, stereo_image_to_array

    images = []
    for side, msg in (('left', frame.left), ('right', frame.right)):
        try:
            img = stereo_image_to_array(msg)
        except InputError as err:
            raise InputError(f'{side} image: {err}') from err
        if img.dtype.kind == 'f' and not np.isfinite(img).all():
            bad = int(np.count_nonzero(~np.isfinite(img)))
            raise InputError(f'{side} image: {bad} NaN/inf pixels')
        images.append(img)
    if images[0].shape[:2] != images[1].shape[:2]:
        raise InputError(f'left and right images differ in size: {images[0].shape[:2]} and '
                         f'{images[1].shape[:2]}')
    left, right, observed = scale_float_pair(images[0], images[1])
    if observed is not None and warn is not None:
        enc = getattr(frame.left, 'encoding', 'float')
        warn(f'{enc} images hold values in [{observed[0]:.6g}, {observed[1]:.6g}], outside '
             f'[0, 1]: both scaled to [0, 1] with one gain')
    return left, right


def process_frame(backend: Any, frame: Frame, options: ProcessOptions,
                  warn: Callable[[str], None] | None = None
                  ) -> tuple[dict[str, Any], dict[str, float]]:
    """Run the backend on one frame; return {output name: message} and the timings.

    Args:
        warn: told when the frame's float images were rescaled (see decode_pair).
    Raises:
        OrstereoError: bad input (calibration, encoding, sizes) or a backend failure.
    """
    from orstereo_ros.geometry import StereoGeometry
    from orstereo_ros.ros.image_codec import make_header
    from orstereo_ros.ros.messages import (
        camera_info_with_header,
        make_depth_image,
        make_disparity_image,
        make_point_cloud,
    )

    geometry = StereoGeometry.from_camera_info(frame.left_info, frame.right_info)
    left, right = decode_pair(frame, warn)
    result = backend.infer(left, right)
    # The left image's stamp and frame_id (as the live node): a camera_info recorded once, or
    # sparsely, has a stamp of its own that is not the frame's.
    header = make_header(frame.left.header)
    out = {'disparity': make_disparity_image(result.disparity, geometry, header,
                                             max_disparity=options.max_disparity),
           'occlusion': _occlusion_image(result.occlusion, header)}
    if options.point_cloud:
        mask = result.occlusion <= options.occlusion_threshold
        out['points2'] = make_point_cloud(
            result.disparity, geometry, header, colour=left if options.use_color else None,
            organized=options.organized, padded=options.padded, stride=options.stride,
            mask=mask)
    if options.depth:
        disparity = np.asarray(result.disparity, dtype=np.float32)
        out['depth/image_rect'] = make_depth_image(geometry.depth_from_disparity(disparity),
                                                   header)
        out['depth/camera_info'] = camera_info_with_header(frame.left_info, header)
    return out, dict(result.timings)


def copy_topic(writer: BagWriter, info: TopicInfo) -> None:
    """Add a topic to `writer` as `info` describes it (type, QoS, schema, type hash)."""
    writer.add_topic(info.name, info.type, info.qos_profiles or [RELIABLE],
                     definition=info.schema_text or None,
                     encoding=info.schema_encoding or 'ros2msg',
                     topic_type_hash=info.type_hash or None)



def stereo_topics_of(reader: BagReader, path: str | Path, topics: dict[str, str] | None = None
                     ) -> StereoTopics:
    """The stereo topics of an open bag; a damaged bag without them names its damage."""
    try:
        return find_stereo_topics(reader.topics, source=str(path), **(topics or {}))
    except BagError as err:
        if not reader.damage:
            raise
        msg = (f'{reader.damage[0]}; the part before the damage holds no usable stereo '
               f'pair ({len(reader.topics)} topics)')
        raise BagError(msg) from err

def process_bag(input_path: str | os.PathLike[str], output_path: str | os.PathLike[str],
                options: ProcessOptions | None = None, *, backend: Any = None,
                topics: dict[str, str | None] | None = None,
                log: Callable[[str], None] = print,
                window: tuple[int, int] | None = None,
                on_frame: Callable[[], None] | None = None) -> ProcessSummary:
    """Process every stereo frame of a bag into a new bag.

    The output holds the copied inputs (options.inputs) plus `<ns>/disparity`
    (stereo_msgs/DisparityImage), `<ns>/occlusion` (mono8 Image), `<ns>/points2` (PointCloud2)
    and `<ns>/depth/image_rect` (32FC1 m, NaN invalid) with `<ns>/depth/camera_info` (the left
    camera's; options.depth), each with the header (stamp, frame_id) of its left image. The
    images may be raw or compressed (decode_pair). Its custom_data marks it as ours
    (OUTPUT_KEY) with STATUS_KEY 'complete', or 'interrupted' (Ctrl-C, SIGTERM) / 'partial'
    (an exception) with the frames processed until then; it is a finished, valid bag in every
    case (see BagWriter), also when the input is damaged part way (everything readable before
    the damage is processed; the damage is in summary.errors).
    A message that cannot be decoded is a counted failure, named in summary.errors, and the
    frames after it are processed.

    Args:
        topics: optional explicit names: left_image, right_image, left_info, right_info.
        backend: a ready backend (else built from options.backend / backend_options).
        log: where per-frame failures are reported.
        window: (start, stop) ns: only the frames whose left stamp is in [start, stop), and
            the copied messages logged in it (the messages within WINDOW_MARGIN_NS outside
            it are read, to pair frames across the boundary). None: the whole bag.
        on_frame: called after each frame is processed or counted as failed.

    Raises:
        BagError: the input cannot be opened, holds no stereo pair, or the output cannot be
            written (disk full: the unfinished output is removed).
    """
    options = options or ProcessOptions()
    summary = ProcessSummary(Path(input_path), Path(output_path))
    with BagReader(input_path, on_error='stop') as reader:
        stereo = stereo_topics_of(reader, input_path, topics)
        if backend is None:
            backend = make_backend(options)
        all_topics = reader.topics
        copied = {'none': [], 'stereo': list(stereo[:4]), 'all': list(all_topics)}.get(
            options.inputs)
        if copied is None:
            raise BagError(f"inputs must be 'none', 'stereo' or 'all', got {options.inputs!r}")
        counts = (all_topics[stereo.left_image].message_count,
                  all_topics[stereo.right_image].message_count)
        if counts[0] != counts[1] and window is None:
            log(f'warning: {input_path}: {counts[0]} left images but {counts[1]} right images; '
                f'unpaired images will be reported')
        pairer = FramePairer(stereo, slop_ns=options.slop_ns)
        read_topics = set(copied) | set(stereo[:4])
        marker = {OUTPUT_KEY: 'process_bag', STATUS_KEY: 'partial',
                  INPUT_KEY: str(input_path), FRAMES_KEY: '0'}
        inside = _Window(window)
        decode_errors: list[BagError] = []
        with BagWriter(output_path, compression=options.compression,
                       metadata_yaml=options.metadata_yaml, custom_data=marker) as writer:
            bar: Any = None  # made inside the try, so a signal there is labelled 'interrupted'
            try:
                for name in copied:
                    copy_topic(writer, all_topics[name])
                bar = progress_bar(min(counts) if window is None else None,
                                str(summary.input.name), options.progress)
                if on_frame is not None:
                    bar = _Tee(bar, on_frame)
                # Raw payloads: copied topics are written as recorded, and the stereo topics
                # are decoded one message at a time, so that a bad payload costs one message.
                for item in reader.messages(read_topics, *inside.read_range(), decode=False):
                    if item.topic in copied and inside.holds(item.log_time_ns):
                        writer.write_serialized(item.topic, item.data, item.log_time_ns,
                                                item.publish_time_ns)
                    if item.topic in stereo[:4]:
                        try:
                            item = item._replace(msg=reader.decode(item))
                        except BagError as err:
                            decode_errors.append(err)
                            if len(decode_errors) <= _MAX_LISTED_DECODE_ERRORS:
                                log(f'skipped: {err}')
                            continue
                        for frame in pairer.feed(item):
                            if inside.holds(frame.stamp_ns):
                                _process(backend, frame, options, stereo, writer, summary, log)
                                bar.update(1)
                for frame in pairer.finish():
                    if inside.holds(frame.stamp_ns):
                        _process(backend, frame, options, stereo, writer, summary, log)
                        bar.update(1)
                writer.custom_data[STATUS_KEY] = 'complete'
            except KeyboardInterrupt:
                writer.custom_data[STATUS_KEY] = 'interrupted'
                raise
            finally:
                writer.custom_data[FRAMES_KEY] = str(summary.frames)
                if bar is not None:
                    bar.close()
            _add_failures(summary, pairer, decode_errors, reader.errors, inside)
            writer.custom_data[FAILURES_KEY] = str(summary.failures)
    return summary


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


def _add_failures(summary: ProcessSummary, pairer: FramePairer, decode_errors: list[BagError],
                  damage: list[BagError], inside: _Window) -> None:
    """Count and name what was lost: unpaired images, frames without camera_info, undecodable
    messages (the first few named), damage. In a window, only the images stamped inside it."""
    for side, name in (('l', 'left'), ('r', 'right')):
        stamps = [s for s in pairer.unmatched()[side] if inside.holds(s)]
        if stamps:
            summary.failures += len(stamps)
            summary.errors.append(
                f'{len(stamps)} {name} images had no partner with a matching stamp '
                f'(first at {stamps[0]} ns); use --slop to pair approximately')
    summary.failures += len(pairer.errors) + len(decode_errors)
    summary.errors.extend(pairer.errors)
    summary.errors.extend(str(err) for err in decode_errors[:_MAX_LISTED_DECODE_ERRORS])
    if len(decode_errors) > _MAX_LISTED_DECODE_ERRORS:
        summary.errors.append(f'{len(decode_errors) - _MAX_LISTED_DECODE_ERRORS} more '
                              f'messages could not be decoded')
    summary.errors.extend(str(err) for err in damage)


def _process(backend: Any, frame: Frame, options: ProcessOptions, stereo: StereoTopics,
             writer: BagWriter, summary: ProcessSummary, log: Callable[[str], None]) -> None:
    start = time.perf_counter()

    def rescaled(message: str) -> None:
        summary.float_rescaled += 1
        if summary.float_rescaled == 1:  # once per bag; the count is in the summary line
            log(f'warning: frame at stamp {frame.stamp_ns} ns: {message} (and every such '
                f'frame after it; publish float images in [0, 1], or mono8 / mono16)')

    try:
        outputs, _ = process_frame(backend, frame, options, rescaled)
    except (OrstereoError, ValueError) as err:
        summary.failures += 1
        log(f'frame at stamp {frame.stamp_ns} ns failed: {err}')
        return
    with signals_held():  # all outputs of a frame, or none of them, and the count with them
        for name, msg in outputs.items():
            writer.write(stereo.output(name), msg, frame.stamp_ns)
        summary.seconds.append(time.perf_counter() - start)
        summary.frames += 1
        # The marker counts what the bag holds at every moment a signal can stop it.
        writer.custom_data[FRAMES_KEY] = str(summary.frames)


def progress_bar(total: int | None, name: str, enabled: bool) -> Any:
    """A tqdm bar over frames; a disabled (silent, no-op) one unless `enabled`."""
    from tqdm import tqdm

    return tqdm(total=total, desc=name, unit='frame', dynamic_ncols=True, disable=not enabled)
