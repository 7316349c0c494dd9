"""StereoNode: rectified stereo pair in, DisparityImage, depth, occlusion, PointCloud2 and
/diagnostics out (docs/NODE.md).

Callbacks only queue messages into the synchronizer (ros/sync.py, which also caches the
camera_infos); the engine runs in an InferenceWorker thread that always takes the newest
matched set, so the executor never blocks and a slow model drops old sets (counted) instead
of building a backlog. Each set goes through ros/frame.py, the pipeline process_bag shares.
"""

from __future__ import annotations

import collections
import gc
import math
import threading
import time
from collections.abc import Callable, Mapping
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
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from orstereo_ros.engine import StereoBackend, create_backend
from orstereo_ros.errors import InputError, OrstereoError
from orstereo_ros.ros import params as P
from orstereo_ros.ros.colour import COLOUR_INPUT, ColourCache
from orstereo_ros.ros.diagnostics import NodeReport, NodeStats, stereo_status
from orstereo_ros.ros.frame import (
    OUTPUTS,
    DecodedFrame,
    EngineFailure,
    EngineNonFiniteError,
    FrameError,
    FrameResult,
    OutputSettings,
    build_outputs,
    check_result,
    decode_frame,
    run_backend,
)
from orstereo_ros.ros.sync import StereoSet, StereoSynchronizer, TimeJump, stamp_ns
from orstereo_ros.ros.worker import InferenceWorker, free_cuda_cache

__all__ = ['OUTPUTS', 'StereoNode']

INPUTS = (('left_image', 'left/image_rect', Image), ('right_image', 'right/image_rect', Image),
          ('left_info', 'left/camera_info', CameraInfo),
          ('right_info', 'right/camera_info', CameraInfo))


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
CAMERA_INFO_WAIT_S = 0.2  # longest wait for a camera_info (or colour image) still in flight
TIME_JUMP_WARN_PERIOD_S = 1.0  # time jumps: one warning per jump, at most one per second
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
        self._cache_info = bool(self._values['cache_camera_info'])
        self.sync = StereoSynchronizer(
            queue_size=self._values['queue_size'],
            approximate=self._values['approximate_sync'],
            slop=self._values['approximate_sync_tolerance_seconds'],
            on_time_jump=self._on_time_jump, cache_camera_info=self._cache_info,
            info_wait=CAMERA_INFO_WAIT_S)
        self.last_time_jump: tuple[TimeJump, float] | None = None  # (jump, monotonic s)
        # The worker holds _ros_lock around its rclpy calls; close() takes it to set _closed,
        # after which the worker makes none (the context may be gone).
        self._ros_lock = threading.RLock()
        self._closed = False
        self._arrivals: collections.OrderedDict[tuple[str, int], float] = \
            collections.OrderedDict()
        self._transport = str(self._values['image_transport'])
        # Colour images for the cloud from COLOUR_INPUT, by stamp.
        self.colours = ColourCache(self._warn)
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
        name, config = self._values['backend'], P.engine_config(self._values)
        try:
            return create_backend(name, config)
        except Exception as err:  # noqa: BLE001  (any backend that fails to build falls back)
            if name == 'sgbm':
                raise
            why = str(err) if isinstance(err, (OrstereoError, OSError, RuntimeError,
                                               ValueError)) else f'{type(err).__name__}: {err}'
            self.fallback_reason = f'{name} unavailable ({why}); using sgbm'
            self.get_logger().warning(f'backend {self.fallback_reason}')
            return create_backend('sgbm', config)

    @property
    def backend_name(self) -> str:
        if self.backend is None:
            return 'none (not configured)'
        return self.backend.name

    @property
    def device(self) -> str:
        return 'none' if self.backend is None else str(self.backend.device)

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
                self.colours.clear()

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
            self.colours.put(msg, stamp_ns(msg))
        except InputError as err:
            self._count_bad('stamp', str(err))

    def _cloud_colour(self, frame: DecodedFrame) -> np.ndarray | None:
        """The cloud's colour: the left/image_rect_color image of the set's stamp while that
        topic has a publisher (waiting up to CAMERA_INFO_WAIT_S for it); None = the left
        image."""
        with self._lock:
            sub = self._colour_sub
        if frame.geometry is None or sub is None or self.count_publishers(sub.topic_name) == 0:
            return None
        return self.colours.colour_for(frame.stamp_ns, frame.left, CAMERA_INFO_WAIT_S)

    @property
    def subscribed(self) -> bool:
        """True while the input subscriptions exist."""
        with self._lock:
            return bool(self._subs)

    # -- parameters -------------------------------------------------------------------------

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        with self._lock:
            current = dict(self._values)
            for param in parameters:
                reason = P.check_change(param.name, param.value, current)
                if reason is not None:
                    return SetParametersResult(successful=False, reason=reason)
                if param.name in P.SPECS or param.name in P.ALIASES:
                    current.update(P.changed_values(param.name, param.value))
            reason = self._check_engine(P.engine_changes(self._values, current))
        if reason is not None:
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _check_engine(self, changes: Mapping[str, Any]) -> str | None:
        """Why the backend would refuse `changes` (with those still pending); None if not."""
        if not changes or self.backend is None:
            return None
        try:
            self.backend.config.reconfigure(**{**self._pending_engine, **changes})
        except OrstereoError as err:
            return str(err)
        return None

    def _after_set_parameters(self, parameters: list[Parameter]) -> None:
        resubscribe = False
        aliased: dict[str, Any] = {}
        with self._lock:
            for param in parameters:
                if param.name in P.ALIASES:
                    aliased.update(P.expand_aliases({param.name: P.plain_value(param.value)},
                                                    self.get_logger().warning))
                if param.name not in P.SPECS:
                    continue
                old = dict(self._values)
                self._values[param.name] = P.plain_value(param.value)
                self._pending_engine.update(P.engine_changes(old, self._values))
                if param.name in ('always_process', 'publish_point_cloud',
                                  'publish_occlusion_probability', 'publish_disparity_color'):
                    resubscribe = True
        if aliased:  # the settings an alias stands for follow it (parameter events included)
            self.set_parameters([Parameter(k, value=v) for k, v in aliased.items()])
        if resubscribe:
            self._update_subscriptions()

    def _apply_engine_changes(self) -> None:
        """Apply accepted engine parameters between frames (worker thread)."""
        with self._lock:
            changes, self._pending_engine = self._pending_engine, {}
        if changes:
            self.backend.configure(**changes)

    def _follow_backend(self, name: str, value: Any) -> None:
        """Set parameter `name` to what the backend now runs with (it changed it itself, e.g.
        patch_batch after CUDA out-of-memory), unless a newer value is pending (worker
        thread)."""
        with self._lock:
            if name in self._pending_engine or self._values.get(name) == value:
                return
        with self._ros_lock:
            if not self._closed:
                self.set_parameters([Parameter(name, value=value)])

    # -- input ------------------------------------------------------------------------------

    def _on_input(self, stream: str, msg: Any) -> None:
        """Queue one input message into the synchronizer (executor thread)."""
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

    @property
    def has_camera_info(self) -> bool:
        """cache_camera_info: True once both sides' camera_info has been received."""
        return self.sync.has_camera_info

    # -- processing (worker thread) ---------------------------------------------------------

    def _process(self, found: StereoSet) -> None:
        """One set: decode, run and build its outputs (ros/frame.py), then publish them."""
        wanted = self._wanted_now()
        if not wanted:
            return
        self._apply_engine_changes()
        with self._lock:
            v = dict(self._values)
        settings = OutputSettings.from_params(v, P.disparity_window(v))
        try:
            frame = decode_frame(found)
            self._note_frame(frame)
            result = check_result(run_backend(self.backend, frame, self._on_oom_retry),
                                  frame.left.shape[:2], settings.min_disparity)
        except FrameError as err:
            self._count_bad(err.reason, str(err))
            return
        except EngineFailure as err:
            self._count_engine(err.reason, str(err))
            return
        self._note_result(result, frame.left.shape[:2])
        # The cloud's colour may wait briefly for left/image_rect_color (outside _ros_lock).
        colour = self._cloud_colour(frame) if 'points2' in wanted and settings.use_color \
            else None
        now_ns = self._publish(build_outputs(frame, result, settings, wanted, colour))
        if now_ns is not None:
            self._frame_done(found, result, now_ns)

    def _wanted_now(self) -> set[str] | None:
        """The outputs to make of the set taken; None (counted) when there is nothing to do:
        the node is closing, or nothing listens."""
        with self._ros_lock:
            if self._closed:
                self.stats.inc('abandoned_at_shutdown')
                return None
            wanted = self.wanted_outputs() if self.backend is not None else set()
        if not wanted:
            self.stats.inc('no_subscriber')
        return wanted

    def _note_frame(self, frame: DecodedFrame) -> None:
        """Count and warn what decoding found: a rescaled float pair, missing camera_info."""
        if frame.rescaled is not None:
            self.stats.inc('float_rescaled')
            lo, hi = frame.rescaled
            self._warn('float_range', f'{frame.encoding} images hold values in [{lo:.6g}, '
                       f'{hi:.6g}], outside [0, 1]: both scaled to [0, 1] with one gain '
                       f'(publish float images in [0, 1], or mono8 / mono16, to avoid this)')
        if frame.missing_info:
            self.stats.inc('camera_info_missing')
            self._warn('camera_info_missing', f'no camera_info received on '
                       f'{" and ".join(frame.missing_info)}: publishing disparity and '
                       f'occlusion only (f = t = 0), no depth and no point cloud')

    def _note_result(self, result: FrameResult, shape: tuple[int, int]) -> None:
        """Count what the check of the engine's output repaired (the set is published)."""
        if result.non_finite:
            self._count_engine(EngineNonFiniteError.reason, f'engine returned '
                               f'{result.non_finite} NaN/inf disparities; published as '
                               f'invalid')
        if result.confidence_shape is not None:
            self._count_engine('bad_confidence_shape', f'engine returned confidence '
                               f'{result.confidence_shape} for a {shape} pair; using 1 - '
                               f'occlusion')

    def _publish(self, messages: Mapping[str, Any]) -> int | None:
        """Publish a set's messages; the node clock (ns) then, or None (counted) when a fast
        shutdown went on without this set."""
        with self._ros_lock:
            if self._closed:
                self.stats.inc('abandoned_at_shutdown')
                return None
            for key, msg in messages.items():
                self.pubs[key].publish(msg)
            return self.get_clock().now().nanoseconds

    def _frame_done(self, found: StereoSet, result: FrameResult, now_ns: int) -> None:
        """Record a published set: engine timings, latency from its images' arrival, age."""
        with self._lock:
            arrivals = [self._arrivals.pop((side, found.stamp_ns if side == 'left' else
                                            stamp_ns(found.right_image)), None)
                        for side in ('left', 'right')]
        arrived = max((a for a in arrivals if a is not None), default=None)
        latency = 0.0 if arrived is None else time.monotonic() - arrived
        self.stats.frame_done(result.timings, latency, (now_ns - found.stamp_ns) * 1e-9)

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
        """The backend halved patch_batch after CUDA out-of-memory: counted, warned, and the
        patch_batch parameter follows."""
        self.stats.inc('oom_retries')
        self._warn('out_of_memory', f'CUDA out of memory at patch_batch {old}; retrying with '
                   f'patch_batch {new}')
        self._follow_backend('patch_batch', new)

    def _on_worker_error(self, found: StereoSet, err: BaseException) -> None:
        self._count_engine('exception', f'processing failed: {type(err).__name__}: {err}')

    # -- diagnostics ------------------------------------------------------------------------

    @property
    def sync_failures(self) -> int:
        """Input messages discarded without a partner (queue overflow, no match within the
        tolerance, out of order)."""
        sync = self.sync.stats
        return sync['unmatched'] + sync['dropped']

    def diagnostic_status(self) -> DiagnosticStatus:
        """The node's DiagnosticStatus now (also published at 1 Hz on /diagnostics)."""
        report = NodeReport(
            name=f'{self.get_fully_qualified_name()}: stereo', backend=self.backend_name,
            device=self.device, fallback=self.fallback_reason, subscribed=self.subscribed,
            worker_alive=self.worker.alive, sync_failures=self.sync_failures,
            patch_batch=None if self.backend is None else self.backend.config.patch_batch,
            time_jump=self.last_time_jump)
        return stereo_status(report, self.stats, self.sync.stats)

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
