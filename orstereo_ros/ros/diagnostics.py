"""stereo_node statistics (thread-safe counters, rates, timings) and their DiagnosticStatus."""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Mapping
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

__all__ = ['NodeStats', 'RateMeter', 'make_status']


class RateMeter:
    """Events per second over a sliding window (monotonic seconds)."""

    def __init__(self, window: float = 2.0, maxlen: int = 1024) -> None:
        self.window = window
        self._times: collections.deque[float] = collections.deque(maxlen=maxlen)

    def tick(self, now: float | None = None) -> None:
        self._times.append(time.monotonic() if now is None else now)

    def rate(self, now: float | None = None) -> float:
        """Events per second in the last `window` seconds (0 when fewer than 2)."""
        now = time.monotonic() if now is None else now
        return sum(1 for t in self._times if now - t <= self.window) / self.window


class NodeStats:
    """Counters, per-reason bad-input counts, rates and the latest timings, behind one lock.

    Counters: images_received, infos_received, processed (sets published), bad_input (sets
    dropped, total), engine_failures, oom_retries, camera_info_missing (sets published without
    calibration), no_subscriber (sets skipped: nothing listened any more), float_rescaled
    (float pairs outside [0, 1] scaled into it), abandoned_at_shutdown (a set in flight not
    published because a fast shutdown went on without it). Per-reason counts in
    `bad_input_reasons` and `engine_failure_reasons`.
    """

    COUNTERS = ('images_received', 'infos_received', 'processed', 'bad_input',
                'engine_failures', 'oom_retries', 'camera_info_missing', 'no_subscriber',
                'float_rescaled', 'abandoned_at_shutdown')

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.counters: dict[str, int] = dict.fromkeys(self.COUNTERS, 0)
        self.bad_input_reasons: collections.Counter[str] = collections.Counter()
        self.engine_failure_reasons: collections.Counter[str] = collections.Counter()
        self.input_rate = RateMeter()
        self.output_rate = RateMeter()
        self.timings_ms: dict[str, float] = {}
        self.latency_ms: float | None = None
        self.stamp_age_ms: float | None = None
        self._latency_hist: collections.deque[float] = collections.deque(maxlen=200)

    def inc(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.counters[name] = self.counters.get(name, 0) + n

    def bad_input(self, reason: str) -> int:
        """Count one dropped set; returns the count for this reason."""
        with self._lock:
            self.counters['bad_input'] += 1
            self.bad_input_reasons[reason] += 1
            return self.bad_input_reasons[reason]

    def engine_failure(self, reason: str) -> int:
        with self._lock:
            self.counters['engine_failures'] += 1
            self.engine_failure_reasons[reason] += 1
            return self.engine_failure_reasons[reason]

    def frame_done(self, timings_s: Mapping[str, float], latency_s: float,
                   stamp_age_s: float | None) -> None:
        """Record one processed set (engine timings in s, latency arrival -> publish)."""
        with self._lock:
            self.counters['processed'] += 1
            self.output_rate.tick()
            self.timings_ms = {k: 1e3 * float(v) for k, v in timings_s.items()}
            self.latency_ms = 1e3 * latency_s
            self._latency_hist.append(self.latency_ms)
            self.stamp_age_ms = None if stamp_age_s is None else 1e3 * stamp_age_s

    def latency_summary(self) -> dict[str, float]:
        """{'mean', 'max', 'n'} of the recent latencies (ms)."""
        with self._lock:
            hist = list(self._latency_hist)
        if not hist:
            return {'mean': 0.0, 'max': 0.0, 'n': 0}
        return {'mean': sum(hist) / len(hist), 'max': max(hist), 'n': len(hist)}

    def snapshot(self) -> dict[str, Any]:
        """A copy of everything, for diagnostics and tests."""
        with self._lock:
            return {**self.counters,
                    'bad_input_reasons': dict(self.bad_input_reasons),
                    'engine_failure_reasons': dict(self.engine_failure_reasons),
                    'input_rate_hz': self.input_rate.rate(),
                    'output_rate_hz': self.output_rate.rate(),
                    'timings_ms': dict(self.timings_ms),
                    'latency_ms': self.latency_ms,
                    'stamp_age_ms': self.stamp_age_ms}


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:.3f}'
    return str(value)


def make_status(name: str, hardware_id: str, level: bytes, message: str,
                values: Mapping[str, Any]) -> DiagnosticStatus:
    """A DiagnosticStatus (level DiagnosticStatus.OK / WARN / ERROR) with `values` as
    key/value strings (floats to 3 decimals)."""
    status = DiagnosticStatus()
    status.level = level
    status.name = name
    status.message = message
    status.hardware_id = hardware_id
    status.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in values.items()]
    return status
