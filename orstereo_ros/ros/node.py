"""StereoNode: rectified stereo pair in, DisparityImage, depth, occlusion, PointCloud2 and
/diagnostics out (docs/NODE.md).

Callbacks only queue messages into the synchronizer; the engine runs in an InferenceWorker
thread that always takes the newest matched set, so the executor never blocks and a slow
model drops old sets (counted) instead of building a backlog.
"""

from __future__ import annotations

import collections
import gc
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
    qos_profile_system_default,
)
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
from std_msgs.msg import Header
from stereo_msgs.msg import DisparityImage

from orstereo_ros.engine import create_backend
from orstereo_ros.engine.confidence import confidence_of
from orstereo_ros.engine.result import StereoBackend, StereoResult
from orstereo_ros.engine.sgbm import SgbmBackend
from orstereo_ros.errors import InputError, OrstereoError
from orstereo_ros.geometry import StereoGeometry
from orstereo_ros.ros import params as P
from orstereo_ros.ros.diagnostics import NodeStats, make_status
from orstereo_ros.ros.image_codec import (
    image_to_rgb,
    is_compressed,
    make_header,
    numpy_to_image,
    scale_float_pair,
    stereo_image_to_array,
)
from orstereo_ros.ros.messages import (
    camera_info_with_header,
    make_depth_image,
    make_disparity_image,
    make_point_cloud,
)
from orstereo_ros.ros.sync import StereoSet, StereoSynchronizer, TimeJump, stamp_ns
from orstereo_ros.ros.worker import (
    InferenceWorker,
    free_cuda_cache,
    infer_with_oom_retry,
    oom_error_types,
)
from orstereo_ros.visualize import colorize_disparity

__all__ = ['OUTPUTS', 'BadInput', 'StereoNode']

# output name -> (topic, message type); all relative, so namespaces and remaps apply.
OUTPUTS: dict[str, tuple[str, type]] = {
    'disparity': ('disparity', DisparityImage),
    'depth': ('depth/image_rect', Image),  # REP 118, with depth/camera_info as its sibling
    'depth_info': ('depth/camera_info', CameraInfo),
    'occlusion': ('occlusion', Image),
    'occlusion_probability': ('occlusion_probability', Image),
    'points2': ('points2', PointCloud2),
    'confidence': ('confidence', Image),
    'disparity_color': ('disparity/image_color', Image),
}
INPUTS = (('left_image', 'left/image_rect', Image), ('right_image', 'right/image_rect', Image),
          ('left_info', 'left/camera_info', CameraInfo),
          ('right_info', 'right/camera_info', CameraInfo))
# The point cloud's colour, as stereo_image_proc's point_cloud_node (used when published).
COLOUR_INPUT = 'left/image_rect_color'


def input_topics(transport: str) -> tuple[tuple[str, str, type], ...]:
    """INPUTS for an image_transport: 'compressed' takes CompressedImage on
    '<side>/image_rect/compressed' (image_transport's naming); camera_info stays."""
    if transport != 'compressed':
        return INPUTS
    return tuple((stream, f'{topic}/compressed', CompressedImage)
                 if msg_type is Image else (stream, topic, msg_type)
                 for stream, topic, msg_type in INPUTS)
WARN_PERIOD_S = 5.0  # throttle: one warning per reason per period (with the count since)
DIAGNOSTICS_PERIOD_S = 1.0
CAMERA_INFO_WAIT_S = 0.2  # cache_camera_info: longest wait for a camera_info still in flight
TIME_JUMP_WARN_PERIOD_S = 1.0  # time jumps: one warning per jump, at most one per second
TIME_JUMP_DIAGNOSTICS_S = 10.0  # /diagnostics is WARN for this long after a time jump
FINISH_TIMEOUT_S = 30.0  # shutdown: longest wait for the set in flight
ACK_TIMEOUT_S = 5.0  # shutdown: longest wait for reliable subscribers to acknowledge it


def subscription_qos() -> QoSProfile:
    """SensorDataQoS (best effort, keep last 5, volatile), REP 2003. A new object per entity:
    rclpy applies qos_overrides parameters to the profile it is given, in place."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=qos_profile_sensor_data.depth,
                      reliability=qos_profile_sensor_data.reliability,
                      durability=qos_profile_sensor_data.durability)


def publisher_qos() -> QoSProfile:
    """Reliable, keep last 1, volatile (stereo_image_proc's publishers); a new object."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


class BadInput(InputError):
    """A set the node drops, with the counter `reason` it is counted under."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


class StereoNode(Node):
    """The orstereo_ros stereo node.

    Args:
        node_name: ROS node name.
        backend: a ready StereoBackend to use instead of building one from the `backend`
            parameter (tests; its configuration is kept until a live parameter changes it).
        **kwargs: passed to rclpy.node.Node (namespace, context, parameter_overrides, ...).

    A subclass with MANAGED = True (ros.lifecycle.StereoLifecycleNode) starts with no backend
    and nothing running: load_backend / start_processing / stop_processing / unload_backend
    are its lifecycle transitions; this class runs them all in the constructor.
    """

    MANAGED = False

    def __init__(self, node_name: str = 'stereo_node', *,
                 backend: StereoBackend | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._lock = threading.RLock()
        self._values = P.declare_parameters(self)
        self.stats = NodeStats()
        self.warnings: collections.deque[tuple[str, str]] = collections.deque(maxlen=50)
        self._warned: dict[str, tuple[float, int]] = {}
        self.warnings_logged: collections.Counter[str] = collections.Counter()
        self._pending_engine: dict[str, Any] = {}
        self.fallback_reason = ''
        self._injected_backend = backend
        self.backend: StereoBackend | None = None
        if not self.MANAGED:
            self.load_backend()
        self.sync = StereoSynchronizer(
            queue_size=self._values['queue_size'],
            approximate=self._values['approximate_sync'],
            slop=self._values['approximate_sync_tolerance_seconds'],
            on_time_jump=self._on_time_jump)
        self.last_time_jump: tuple[TimeJump, float] | None = None  # (jump, monotonic s)
        # The worker holds _ros_lock around its rclpy calls; close() takes it to set _closed,
        # after which the worker makes none (the context may be gone).
        self._ros_lock = threading.RLock()
        self._closed = False
        self._cache_info = bool(self._values['cache_camera_info'])
        # cache_camera_info: recent infos per side by stamp (the newest last)
        self._infos: dict[str, collections.OrderedDict[int, CameraInfo]] = {
            'left': collections.OrderedDict(), 'right': collections.OrderedDict()}
        # The worker may wait briefly for a camera_info that is still on its way (topics are
        # not ordered across each other); after one timeout it stops waiting until an info
        # with a matching stamp shows up again, so a missing info costs no latency per frame.
        self._info_arrived = threading.Condition(self._lock)
        self._info_wait_ok = {'left': True, 'right': True}
        self._arrivals: collections.OrderedDict[tuple[str, int], float] = \
            collections.OrderedDict()
        self._cloud_published = 0.0
        self._transport = str(self._values['image_transport'])
        # Colour images for the cloud from COLOUR_INPUT, by stamp (the newest last).
        self._colours: collections.OrderedDict[int, Any] = collections.OrderedDict()
        self._colour_sub: Any = None

        self.pubs = {}
        for key, (topic, msg_type) in OUTPUTS.items():
            qos, overriding = self._qos(publisher_qos)
            self.pubs[key] = self.create_publisher(
                msg_type, topic, qos, event_callbacks=self._matched_callbacks(),
                qos_overriding_options=overriding)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._subs: list[Any] = []
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)

        self.worker = InferenceWorker(self.sync, self._process, self._on_worker_error)
        self._active = False
        self._diag_timer: Any = None
        if not self.MANAGED:
            self.start_processing()

    # -- set-up -----------------------------------------------------------------------------

    def load_backend(self) -> None:
        """Build the backend from the parameters (or take the injected one); a learned
        backend that cannot be built falls back to sgbm."""
        with self._lock:
            self._pending_engine = {}
        self.fallback_reason = ''
        self.backend = self._injected_backend if self._injected_backend is not None \
            else self._build_backend()

    def unload_backend(self) -> None:
        """Drop the backend (the model, and the CUDA cache when torch runs on CUDA)."""
        self.backend = None
        gc.collect()
        free_cuda_cache()

    def start_processing(self) -> None:
        """Start the worker, the (lazy) input subscriptions and the diagnostics timer."""
        if self._active:
            return
        self.sync.reset()
        self.sync.reopen()
        if self.worker.alive or self.worker.started:
            self.worker = InferenceWorker(self.sync, self._process, self._on_worker_error)
        self._active = True
        self.worker.start()
        self._update_subscriptions()
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self._on_diagnostics_timer)
        self.get_logger().info(
            f'{self.get_name()} ready: backend {self.backend_name} on {self.device}, '
            f'{"always processing" if self._values["always_process"] else "lazy"}, '
            f'{"approximate" if self.sync.approximate else "exact"} sync, camera_info '
            f'{"cached" if self._cache_info else "synchronized"}')

    def stop_processing(self, timeout: float = FINISH_TIMEOUT_S) -> bool:
        """Destroy the input subscriptions, finish the set in flight and stop the worker and
        the diagnostics timer (the backend stays loaded). True if the worker ended."""
        self._active = False
        self._update_subscriptions()
        stopped = self.worker.stop(timeout)
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = None
        return stopped

    def _build_backend(self) -> StereoBackend:
        v = self._values
        name = v['backend']
        options = dict(weights=v['weights'] or None, device=v['device'],
                       precision=v['precision'], phase1_width=v['phase1_width'],
                       patch_size=v['patch_size'], patch_overlap=v['patch_overlap'],
                       rru_iterations=P.iterations(v['rru_iterations']),
                       patch_batch=v['patch_batch'],
                       max_disparity=P.disparity_window(v)[1], initializer=v['initializer'])
        try:
            return create_backend(name, **options)
        except Exception as err:  # noqa: BLE001  (any backend that fails to build falls back)
            if name == 'sgbm':
                raise
            why = str(err) if isinstance(err, (OrstereoError, OSError, RuntimeError,
                                               ValueError)) else f'{type(err).__name__}: {err}'
            self.fallback_reason = f'{name} unavailable ({why}); using sgbm'
            self.get_logger().warning(f'backend {self.fallback_reason}')
            return create_backend('sgbm', max_disparity=P.disparity_window(v)[1])

    @property
    def backend_name(self) -> str:
        if self.backend is None:
            return 'none (not configured)'
        return str(getattr(self.backend, 'name', type(self.backend).__name__))

    @property
    def device(self) -> str:
        device = getattr(self.backend, 'device', None)
        return 'cpu (OpenCV)' if device is None else str(device)

    def _matched_callbacks(self) -> PublisherEventCallbacks:
        return PublisherEventCallbacks(matched=lambda _status: self._update_subscriptions())

    def wanted_outputs(self) -> set[str]:
        """Outputs to compute: those with a subscriber (all of them with always_process)."""
        with self._lock:
            always = self._values['always_process']
            prob = self._values['publish_occlusion_probability']
            cloud = self._values['publish_point_cloud']
            colour = self._values['publish_disparity_color']
        out = set()
        for key, pub in self.pubs.items():
            if key == 'occlusion_probability' and not prob:
                continue
            if key == 'disparity_color' and not colour:
                continue
            if key == 'points2' and not cloud:
                continue
            if always or pub.get_subscription_count() > 0:
                out.add(key)
        return out

    def _update_subscriptions(self) -> None:
        """Lazy subscribe: inputs exist only while an output is wanted (and, for a managed
        node, while it is active)."""
        want = self._active and bool(self.wanted_outputs())
        with self._lock:
            if want and not self._subs:
                self.sync.reset()
                for stream, topic, msg_type in input_topics(self._transport):
                    qos, overriding = self._qos(subscription_qos)
                    self._subs.append(self.create_subscription(
                        msg_type, topic, lambda msg, s=stream: self._on_input(s, msg),
                        qos, qos_overriding_options=overriding))
                colour_topic, colour_type = COLOUR_INPUT, Image
                if self._transport == 'compressed':
                    colour_topic, colour_type = f'{COLOUR_INPUT}/compressed', CompressedImage
                qos, overriding = self._qos(subscription_qos)
                self._colour_sub = self.create_subscription(
                    colour_type, colour_topic, self._on_colour, qos,
                    qos_overriding_options=overriding)
                self._subs.append(self._colour_sub)
            elif not want and self._subs:
                for sub in self._subs:
                    self.destroy_subscription(sub)
                self._subs = []
                self._colour_sub = None
                self._colours.clear()

    def _qos(self, default: Callable[[], QoSProfile]
             ) -> tuple[QoSProfile, QoSOverridingOptions | None]:
        """(profile, overriding options) of an input or output: `default()` with qos_overrides,
        or the system default QoS without them (use_system_default_qos)."""
        if self._values['use_system_default_qos']:
            return qos_profile_system_default, None
        return default(), QoSOverridingOptions.with_default_policies()

    def _on_colour(self, msg: Any) -> None:
        """Cache a left colour image for the cloud (executor thread)."""
        try:
            stamp = stamp_ns(msg)
        except InputError as err:
            self._count_bad('stamp', str(err))
            return
        with self._lock:
            self._colours.pop(stamp, None)
            self._colours[stamp] = msg
            while len(self._colours) > 16:
                self._colours.popitem(last=False)
            self._info_arrived.notify_all()

    def _colour_for(self, found: StereoSet, left: np.ndarray) -> np.ndarray:
        """The cloud's colour: the left/image_rect_color image of the set's stamp while that
        topic has a publisher (waiting up to CAMERA_INFO_WAIT_S for it), else the left image."""
        with self._lock:
            sub = self._colour_sub
        if sub is None or self.count_publishers(sub.topic_name) == 0:
            return left
        deadline = time.monotonic() + CAMERA_INFO_WAIT_S
        with self._lock:
            while found.stamp_ns not in self._colours:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._info_arrived.wait(remaining)
            msg = self._colours.get(found.stamp_ns)
        if msg is None:
            self._warn('colour_missing', f'no {COLOUR_INPUT} image with the stamp of the set '
                       f'({found.stamp_ns} ns): cloud coloured from the left image')
            return left
        try:
            colour = stereo_image_to_array(msg)
        except InputError as err:
            self._warn('colour_bad', f'{COLOUR_INPUT}: {err}; cloud coloured from the left '
                       f'image')
            return left
        if colour.shape[:2] != left.shape[:2]:
            self._warn('colour_bad', f'{COLOUR_INPUT}: {colour.shape[1]}x{colour.shape[0]} '
                       f'does not fit the {left.shape[1]}x{left.shape[0]} pair; cloud '
                       f'coloured from the left image')
            return left
        return colour

    @property
    def subscribed(self) -> bool:
        """True while the input subscriptions exist."""
        with self._lock:
            return bool(self._subs)

    # -- parameters -------------------------------------------------------------------------

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        with self._lock:
            current = dict(self._values)
            engine = {}
            for param in parameters:
                reason = P.check_change(param.name, param.value, current)
                if reason is not None:
                    return SetParametersResult(successful=False, reason=reason)
                current[param.name] = P.plain_value(param.value)
                if param.name in P.ENGINE_PARAMS:
                    engine[param.name] = current[param.name]
                if param.name in P.DISPARITY_PARAMS:  # the backend searches up to the window
                    engine['max_disparity'] = P.disparity_window(current)[1]
            reason = self._check_engine(P.engine_changes(engine))
        if reason is not None:
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _check_engine(self, changes: Mapping[str, Any]) -> str | None:
        config = getattr(self.backend, 'config', None)
        if not changes or config is None:
            return None
        if hasattr(self.backend, 'configure'):
            return P.check_engine_config(config, {**self._pending_engine, **changes})
        if 'max_disparity' in changes:  # sgbm
            return P.check_engine_config(config, {'max_disparity': changes['max_disparity']})
        return None

    def _after_set_parameters(self, parameters: list[Parameter]) -> None:
        resubscribe = False
        with self._lock:
            for param in parameters:
                if param.name not in P.SPECS:
                    continue
                self._values[param.name] = P.plain_value(param.value)
                if param.name in P.ENGINE_PARAMS:
                    self._pending_engine.update(P.engine_changes({param.name: param.value}))
                if param.name in P.DISPARITY_PARAMS:
                    self._pending_engine['max_disparity'] = P.disparity_window(self._values)[1]
                if param.name in ('always_process', 'publish_point_cloud',
                                  'publish_occlusion_probability', 'publish_disparity_color'):
                    resubscribe = True
        if resubscribe:
            self._update_subscriptions()

    def _apply_engine_changes(self) -> None:
        """Apply accepted engine parameters between frames (worker thread)."""
        with self._lock:
            changes, self._pending_engine = self._pending_engine, {}
        if not changes:
            return
        if hasattr(self.backend, 'configure'):
            self.backend.configure(**changes)
        elif isinstance(self.backend, SgbmBackend) and 'max_disparity' in changes:
            self.backend.config = replace(self.backend.config,
                                          max_disparity=changes['max_disparity'])

    # -- input ------------------------------------------------------------------------------

    def _on_input(self, stream: str, msg: Any) -> None:
        try:
            stamp = stamp_ns(msg)
        except InputError as err:
            self._count_bad('stamp', str(err))
            return
        side, kind = stream.split('_')
        self.stats.inc(f'{kind}s_received')
        if kind == 'image':
            now = time.monotonic()
            with self._lock:
                self._arrivals[(side, stamp)] = now
                while len(self._arrivals) > 64:
                    self._arrivals.popitem(last=False)
            if side == 'left':
                self.stats.input_rate.tick(now)
            self.sync.add(stream, msg, stamp)
            if self._cache_info:
                # The info stream mirrors the image stamps, so only the images are matched;
                # the worker picks the info (see _resolve_infos).
                self.sync.add(f'{side}_info', None, stamp)
        elif self._cache_info:
            with self._lock:
                cache = self._infos[side]
                cache.pop(stamp, None)
                cache[stamp] = msg
                while len(cache) > 16:
                    cache.popitem(last=False)
                self._info_arrived.notify_all()
        else:
            self.sync.add(stream, msg, stamp)

    @property
    def has_camera_info(self) -> bool:
        """cache_camera_info: True once both sides' camera_info has been received."""
        with self._lock:
            return all(self._infos.values())

    def _resolve_infos(self, found: StereoSet) -> StereoSet:
        """cache_camera_info: the info with the image's stamp if received, else the newest."""
        if not self._cache_info:
            return found
        picked = []
        deadline = time.monotonic() + CAMERA_INFO_WAIT_S
        with self._lock:
            for side, image in (('left', found.left_image), ('right', found.right_image)):
                cache = self._infos[side]
                stamp = stamp_ns(image)
                # Wait while this stamp's info may still be in flight (none newer received).
                while stamp not in cache and self._info_wait_ok[side] and \
                        (not cache or next(reversed(cache)) < stamp):
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        self._info_wait_ok[side] = False
                        break
                    self._info_arrived.wait(remaining)
                info = cache.get(stamp)
                if info is not None:
                    self._info_wait_ok[side] = True
                elif cache:
                    info = next(reversed(cache.values()))
                picked.append(info)
        return found._replace(left_info=picked[0], right_info=picked[1])

    # -- processing (worker thread) ---------------------------------------------------------

    def _process(self, found: StereoSet) -> None:
        with self._ros_lock:
            if self._closed:
                self.stats.inc('abandoned_at_shutdown')
                return
            wanted = self.wanted_outputs() if self.backend is not None else set()
        if not wanted:
            self.stats.inc('no_subscriber')
            return
        self._apply_engine_changes()
        found = self._resolve_infos(found)
        with self._lock:
            v = dict(self._values)
        try:
            left, right = self._decode(found)
            geometry = self._geometry(found, left.shape[:2])
        except BadInput as err:
            self._count_bad(err.reason, str(err))
            return
        try:
            result = infer_with_oom_retry(self.backend, left, right, self._on_oom_retry)
        except oom_error_types() as err:
            self._count_engine('out_of_memory', f'CUDA out of memory at patch_batch 1: {err}')
            return
        except Exception as err:  # noqa: BLE001  (an engine failure must not stop the node)
            self._count_engine('exception', f'engine failed: {type(err).__name__}: {err}')
            return
        disparity, occlusion = self._checked_result(result, left.shape[:2])
        if disparity is None:
            return
        low, high = P.disparity_window(v)
        if low > 0:  # below min_disparity is invalid (DisparityImage.msg): 0, NaN depth / cloud
            with np.errstate(invalid='ignore'):
                disparity = np.where(disparity >= low, disparity, np.float32(np.nan))
        confidence = self._checked_confidence(result, left.shape[:2])
        header = make_header(found.left_image.header, frame_id=self._frame_id(found))
        occluded = occlusion > v['occlusion_threshold']
        # The cloud's colour (may wait briefly for left/image_rect_color; outside _ros_lock).
        colour = self._colour_for(found, left) if 'points2' in wanted and v['use_color'] \
            else None
        with self._ros_lock:
            if self._closed:  # a fast shutdown went on without this set
                self.stats.inc('abandoned_at_shutdown')
                return
            self._publish(wanted, v, found, left, geometry, header, disparity, occlusion,
                          occluded, confidence=confidence, colour=colour)
            now_ns = self.get_clock().now().nanoseconds
        with self._lock:
            arrivals = [self._arrivals.pop((side, found.stamp_ns if side == 'left' else
                                            stamp_ns(found.right_image)), None)
                        for side in ('left', 'right')]
        arrived = max((a for a in arrivals if a is not None), default=None)
        latency = 0.0 if arrived is None else time.monotonic() - arrived
        age = (now_ns - found.stamp_ns) * 1e-9
        self.stats.frame_done(result.timings, latency, age)

    def _decode_compressed(self, found: StereoSet) -> tuple[np.ndarray, np.ndarray]:
        """image_transport compressed: decode both (a corrupt payload is `decode`), then check
        that they agree as _decode does for raw images."""
        images = []
        for side, msg in (('left', found.left_image), ('right', found.right_image)):
            try:
                images.append(stereo_image_to_array(msg))
            except InputError as err:
                reason = 'encoding' if str(err).startswith('encoding') else 'decode'
                raise BadInput(reason, f'{side} image: {err}') from err
        left, right = images
        if left.dtype != right.dtype or left.ndim != right.ndim:
            raise BadInput('encoding_mismatch', f'left and right images decode differently: '
                           f'left {left.dtype} x{left.shape[2:] or 1}, right {right.dtype} '
                           f'x{right.shape[2:] or 1} ({found.left_image.format!r}, '
                           f'{found.right_image.format!r})')
        if left.shape[:2] != right.shape[:2]:
            raise BadInput('size_mismatch', f'left and right images differ in size: left '
                           f'{left.shape[1]}x{left.shape[0]}, right {right.shape[1]}x'
                           f'{right.shape[0]}')
        if min(left.shape[:2]) < 2:
            raise BadInput('size_mismatch', f'image too small: {left.shape[1]}x{left.shape[0]}')
        return left, right

    def _decode(self, found: StereoSet) -> tuple[np.ndarray, np.ndarray]:
        li, ri = found.left_image, found.right_image
        if is_compressed(li) or is_compressed(ri):
            return self._decode_compressed(found)
        if li.encoding != ri.encoding:
            raise BadInput('encoding_mismatch', f'left and right encodings differ: left '
                           f'{li.encoding!r}, right {ri.encoding!r}')
        if (li.height, li.width) != (ri.height, ri.width):
            raise BadInput('size_mismatch', f'left and right images differ in size: left '
                           f'{li.width}x{li.height}, right {ri.width}x{ri.height}')
        if li.height < 2 or li.width < 2:
            raise BadInput('size_mismatch', f'image too small: {li.width}x{li.height}')
        images = []
        for side, msg in (('left', li), ('right', ri)):
            try:
                img = image_to_rgb(msg)
            except InputError as err:
                reason = 'encoding' if 'encoding' in str(err).split(':')[0] else 'malformed'
                raise BadInput(reason, f'{side} image: {err}') from err
            if img.dtype.kind == 'f' and not np.isfinite(img).all():
                bad = int(np.count_nonzero(~np.isfinite(img)))
                raise BadInput('non_finite', f'{side} image ({msg.encoding}): {bad} NaN/inf '
                               f'pixels')
            images.append(img)
        left, right, observed = scale_float_pair(images[0], images[1])
        if observed is not None:
            self.stats.inc('float_rescaled')
            lo, hi = observed
            self._warn('float_range', f'{li.encoding} images hold values in [{lo:.6g}, '
                       f'{hi:.6g}], outside [0, 1]: both scaled to [0, 1] with one gain '
                       f'(publish float images in [0, 1], or mono8 / mono16, to avoid this)')
        return left, right

    def _geometry(self, found: StereoSet, shape: tuple[int, int]) -> StereoGeometry | None:
        """The pair's geometry; None (counted, warned) when a camera_info is missing."""
        if found.left_info is None or found.right_info is None:
            missing = [s for s, i in (('left', found.left_info), ('right', found.right_info))
                       if i is None]
            self.stats.inc('camera_info_missing')
            self._warn('camera_info_missing', f'no camera_info received on '
                       f'{" and ".join(missing)}: publishing disparity and occlusion only '
                       f'(f = t = 0), no depth and no point cloud')
            return None
        try:
            geometry = StereoGeometry.from_camera_info(found.left_info, found.right_info)
        except InputError as err:
            raise BadInput('camera_info_invalid', f'camera_info: {err}') from err
        try:
            geometry.check_image_size(*shape)
        except InputError as err:
            raise BadInput('camera_info_size', str(err)) from err
        return geometry

    def _checked_result(self, result: StereoResult, shape: tuple[int, int]
                        ) -> tuple[np.ndarray | None, np.ndarray]:
        disp = np.asarray(result.disparity, dtype=np.float32)
        occ = np.asarray(result.occlusion, dtype=np.float32)
        if disp.shape != shape or occ.shape != shape:
            self._count_engine('bad_shape', f'engine returned disparity {disp.shape} / '
                               f'occlusion {occ.shape} for a {shape} pair')
            return None, occ
        finite = np.isfinite(disp)
        if not finite.all():
            # Published as invalid (0 in the DisparityImage, NaN in depth and cloud).
            self._count_engine('non_finite_output', f'engine returned '
                               f'{int(np.count_nonzero(~finite))} NaN/inf disparities; '
                               f'published as invalid')
            disp = np.where(finite, disp, np.float32(np.nan))
            if not finite.any():
                return None, occ
        occ = np.nan_to_num(occ, nan=1.0, posinf=1.0, neginf=0.0)
        return disp, occ

    def _checked_confidence(self, result: StereoResult, shape: tuple[int, int]) -> np.ndarray:
        """The result's confidence in [0, 1] (1 - occlusion when the backend gives none or
        one of the wrong shape)."""
        conf = confidence_of(result)
        if conf.shape != shape:
            self._count_engine('bad_confidence_shape', f'engine returned confidence '
                               f'{conf.shape} for a {shape} pair; using 1 - occlusion')
            conf = confidence_of(replace(result, confidence=None))
        return conf

    def _frame_id(self, found: StereoSet) -> str:
        info = found.left_info
        frame = info.header.frame_id if info is not None else ''
        return frame or found.left_image.header.frame_id

    def _publish(self, wanted: set[str], v: Mapping[str, Any], found: StereoSet,
                 left: np.ndarray, geometry: StereoGeometry | None, header: Header,
                 disparity: np.ndarray, occlusion: np.ndarray, occluded: np.ndarray, *,
                 confidence: np.ndarray, colour: np.ndarray | None = None) -> None:
        if 'disparity' in wanted:
            self.pubs['disparity'].publish(
                self._disparity_msg(disparity, geometry, header, *P.disparity_window(v)))
        if 'disparity_color' in wanted:
            low, high = P.disparity_window(v)
            with np.errstate(invalid='ignore'):  # invalid (NaN, d <= 0): black
                shown = np.where(disparity > 0, disparity, np.float32(np.nan))
            rgb = colorize_disparity(shown, float(low), float(high))
            self.pubs['disparity_color'].publish(
                numpy_to_image(np.ascontiguousarray(rgb[:, :, ::-1]), 'bgr8', header=header))
        if 'confidence' in wanted:
            self.pubs['confidence'].publish(numpy_to_image(confidence, '32FC1', header=header))
        if v['min_confidence'] > 0:  # dropped from depth and cloud (NaN), not from disparity
            disparity = np.where(confidence >= v['min_confidence'], disparity,
                                 np.float32(np.nan))
        if 'occlusion' in wanted:
            mask = np.where(occluded, np.uint8(255), np.uint8(0))
            self.pubs['occlusion'].publish(numpy_to_image(mask, 'mono8', header=header))
        if 'occlusion_probability' in wanted:
            self.pubs['occlusion_probability'].publish(
                numpy_to_image(occlusion, '32FC1', header=header))
        if geometry is None:
            return
        if 'depth' in wanted:
            depth = geometry.depth_from_disparity(disparity)
            self.pubs['depth'].publish(make_depth_image(depth, header))
        if 'depth_info' in wanted:
            self.pubs['depth_info'].publish(_info_with_header(found.left_info, header))
        if 'points2' in wanted:
            mask = ~occluded if v['point_cloud_drop_occluded'] else None
            colour = (left if colour is None else colour) if v['use_color'] else None
            max_depth = v['max_depth'] if v['max_depth'] > 0 else math.inf
            cloud = make_point_cloud(
                disparity, geometry, header, colour=colour,
                organized=v['point_cloud_organized'],
                padded=not v['avoid_point_cloud_padding'], stride=v['point_cloud_stride'],
                min_depth=v['min_depth'], max_depth=max_depth, mask=mask)
            self.pubs['points2'].publish(cloud)

    @staticmethod
    def _disparity_msg(disparity: np.ndarray, geometry: StereoGeometry | None,
                       header: Header, min_disparity: float, max_disparity: float
                       ) -> DisparityImage:
        if geometry is not None:
            return make_disparity_image(disparity, geometry, header,
                                        min_disparity=float(min_disparity),
                                        max_disparity=float(max_disparity))
        # No calibration: offset 0, f = t = 0 (unknown), values are raw disparities.
        h, w = disparity.shape
        unknown = StereoGeometry(fx=1.0, fy=1.0, cx=0.0, cy=0.0, cx_right=0.0, baseline=1.0,
                                 width=w, height=h)
        msg = make_disparity_image(disparity, unknown, header,
                                   min_disparity=float(min_disparity),
                                   max_disparity=float(max_disparity))
        msg.f = 0.0
        msg.t = 0.0
        return msg

    # -- faults -----------------------------------------------------------------------------

    def _warn(self, reason: str, message: str, period: float = WARN_PERIOD_S) -> None:
        """Log at most one warning per reason per `period` s (with the count since)."""
        now = time.monotonic()
        with self._lock:
            self.warnings.append((reason, message))
            last, suppressed = self._warned.get(reason, (-math.inf, 0))
            if now - last < period:
                self._warned[reason] = (last, suppressed + 1)
                return
            self._warned[reason] = (now, 0)
            self.warnings_logged[reason] += 1
        extra = f' ({suppressed} more since the last warning)' if suppressed else ''
        with self._ros_lock:
            if not self._closed:
                self.get_logger().warning(f'{message}{extra}')

    def _on_time_jump(self, jump: TimeJump) -> None:
        """The synchronizer started over after the stamps jumped back (executor thread)."""
        self.last_time_jump = (jump, time.monotonic())
        self._warn('time_jump', f'stamps jumped back {jump.seconds:.3f} s on {jump.stream} '
                   f'({jump.from_ns} -> {jump.to_ns} ns; a looped bag, a restarted player or '
                   f'a clock reset): synchronizer reset, going on with the new stamps',
                   period=TIME_JUMP_WARN_PERIOD_S)

    def _count_bad(self, reason: str, message: str) -> None:
        self.stats.bad_input(reason)
        self._warn(reason, f'dropped a stereo set ({reason}): {message}')

    def _count_engine(self, reason: str, message: str) -> None:
        self.stats.engine_failure(reason)
        self._warn(f'engine_{reason}', message)

    def _on_oom_retry(self, old: int, new: int) -> None:
        self.stats.inc('oom_retries')
        self._warn('out_of_memory', f'CUDA out of memory at patch_batch {old}; retrying with '
                   f'patch_batch {new}')

    def _on_worker_error(self, found: StereoSet, err: BaseException) -> None:
        self._count_engine('exception', f'processing failed: {type(err).__name__}: {err}')

    # -- diagnostics ------------------------------------------------------------------------

    @property
    def sync_failures(self) -> int:
        """Input messages discarded without a partner (queue overflow, no match within the
        tolerance, out of order). With cache_camera_info the synchronizer also holds a mirror
        entry per image for its camera_info, which fails with it: counted once."""
        sync = self.sync.stats
        failed = sync['unmatched'] + sync['dropped']
        return failed // 2 if self._cache_info else failed

    def diagnostic_status(self) -> DiagnosticStatus:
        """The node's DiagnosticStatus now (also published at 1 Hz on /diagnostics)."""
        snap = self.stats.snapshot()
        sync = self.sync.stats
        config = getattr(self.backend, 'config', None)
        values: dict[str, Any] = {
            'backend': self.backend_name,
            'device': self.device,
            'backend fallback': self.fallback_reason or 'none',
            'input rate (Hz)': snap['input_rate_hz'],
            'output rate (Hz)': snap['output_rate_hz'],
        }
        for key, ms in sorted(snap['timings_ms'].items()):
            values[f'inference {key} (ms)'] = ms
        latency = self.stats.latency_summary()
        values.update({
            'latency (ms)': snap['latency_ms'] if snap['latency_ms'] is not None else 0.0,
            'latency mean (ms)': latency['mean'],
            'latency max (ms)': latency['max'],
            'stamp age (ms)': snap['stamp_age_ms'] or 0.0,
            'images received': snap['images_received'],
            'camera_infos received': snap['infos_received'],
            'sets matched': sync['matched'],
            'sets processed': snap['processed'],
            'dropped sets': sync['replaced'],
            'sync failures': self.sync_failures,
            'time jumps back': sync['time_jumps'],
            'bad input': snap['bad_input'],
            'engine failures': snap['engine_failures'],
            'oom retries': snap['oom_retries'],
            'camera_info missing': snap['camera_info_missing'],
            'float images rescaled': snap['float_rescaled'],
            'subscribed': self.subscribed,
        })
        for reason, count in sorted(snap['bad_input_reasons'].items()):
            values[f'bad input: {reason}'] = count
        for reason, count in sorted(snap['engine_failure_reasons'].items()):
            values[f'engine failure: {reason}'] = count
        if config is not None and hasattr(config, 'patch_batch'):
            values['patch_batch (effective)'] = config.patch_batch
        jump_age = None
        if self.last_time_jump is not None:
            jump, at = self.last_time_jump
            jump_age = time.monotonic() - at
            values['last time jump back (s)'] = jump.seconds
        problems = []
        if self.fallback_reason:
            problems.append(f'fallback: {self.fallback_reason}')
        if snap['engine_failures'] or snap['bad_input']:
            problems.append(f'{snap["bad_input"]} bad input set(s), '
                            f'{snap["engine_failures"]} engine failure(s)')
        if snap['float_rescaled']:
            problems.append(f'{snap["float_rescaled"]} float pair(s) outside [0, 1] rescaled')
        if jump_age is not None and jump_age < TIME_JUMP_DIAGNOSTICS_S:
            problems.append(f'stamps jumped back {jump.seconds:.3f} s on {jump.stream} '
                            f'{jump_age:.1f} s ago: synchronizer reset')
        level = DiagnosticStatus.WARN if problems else DiagnosticStatus.OK
        message = '; '.join(problems) or 'ok'
        if not self.worker.alive:
            level, message = DiagnosticStatus.ERROR, 'inference worker stopped'
        return make_status(f'{self.get_fully_qualified_name()}: stereo', self.device, level,
                           message, values)

    def _on_diagnostics_timer(self) -> None:
        self._update_subscriptions()  # a safety net for missed matched events
        if not self._cache_info:
            self._check_info_flow()
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [self.diagnostic_status()]
        self.diagnostics_pub.publish(array)

    def _check_info_flow(self) -> None:
        sync = self.sync.stats
        if sync['received'] and not sync['matched'] and sync['queued']:
            self._warn('no_match', f'no stereo set matched yet ({sync["received"]} messages, '
                       f'{sync["unmatched"]} unmatched): are both camera_info topics '
                       f'published with the image stamps? (cache_camera_info:=true runs '
                       f'without camera_info)')

    # -- shutdown ---------------------------------------------------------------------------

    def finish(self, timeout: float = FINISH_TIMEOUT_S,
               hasten: threading.Event | None = None) -> bool:
        """Stop taking sets, let the worker finish and publish the set in flight, and wait
        until reliable subscribers acknowledge the outputs; then close the node to the worker.

        Call it while the context is still valid (before rclpy.shutdown). It gives up when
        `hasten` is set or after `timeout` s: the set in flight is then abandoned (not
        published, counted as `abandoned_at_shutdown`). Returns True if nothing was
        abandoned.
        """
        if self._closed:
            return not self.worker.alive
        self.worker.request_stop()
        deadline = time.monotonic() + timeout
        while not self.worker.join(0.05):
            if (hasten is not None and hasten.is_set()) or time.monotonic() > deadline:
                busy = self.worker.busy
                self._close()
                if busy:
                    why = 'second signal' if hasten is not None and hasten.is_set() \
                        else f'still running after {timeout:g} s'
                    self.get_logger().warning(
                        f'shutdown ({why}): not waiting for the stereo set in flight; it is '
                        f'not published')
                return not busy
        self._wait_for_acks(min(deadline, time.monotonic() + ACK_TIMEOUT_S), hasten)
        self._close()
        return True

    def _wait_for_acks(self, deadline: float, hasten: threading.Event | None) -> None:
        """Wait until every reliable subscriber has acknowledged what was published."""
        pending = [pub for pub in self.pubs.values() if pub.get_subscription_count()]
        while pending and time.monotonic() < deadline and not (hasten and hasten.is_set()):
            pending = [pub for pub in pending
                       if not pub.wait_for_all_acked(Duration(nanoseconds=50_000_000))]

    def _close(self) -> None:
        with self._ros_lock:
            self._closed = True

    def destroy_node(self) -> None:
        """Finish the set in flight (see finish), then destroy the node."""
        if not self._closed:
            self.finish()
        super().destroy_node()


def _info_with_header(info: CameraInfo, header: Header) -> CameraInfo:
    return camera_info_with_header(info, header)  # as process_bag writes depth/camera_info
