"""Four-stream stereo synchronizer (left/right image and camera_info), exact or approximate
time, with a latest-wins hand-off to a worker thread. Pure Python: works on any objects,
stamps are passed in as integer nanoseconds.

Matching (each stream must arrive in stamp order, as message_filters assumes):
the pivot is the newest head of the four queues; each stream offers its queued message
closest to the pivot; if the four stamps span <= slop (exact mode: slop 0) they form a set,
and everything up to the used messages is removed (older leftovers are counted unmatched).
Otherwise heads older than pivot - slop can never be matched and are discarded (unmatched).
Sets therefore come out in stamp order, never cross, and use each message at most once.
"""

from __future__ import annotations

import bisect
import math
import threading
import time
from typing import Any, NamedTuple

from orstereo_ros.errors import ConfigError, InputError

__all__ = ['STREAMS', 'StereoSet', 'StereoSynchronizer', 'stamp_ns']

STREAMS = ('left_image', 'left_info', 'right_image', 'right_info')


class StereoSet(NamedTuple):
    """One matched set; stamp_ns is the left image's stamp."""

    left_image: Any
    left_info: Any
    right_image: Any
    right_info: Any
    stamp_ns: int


def stamp_ns(header: Any) -> int:
    """Integer nanoseconds of a Header, a message with a header, or a Time (sec, nanosec)."""
    obj = getattr(header, 'header', header)
    stamp = getattr(obj, 'stamp', obj)
    try:
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    except AttributeError:
        msg = f'stamp: expected a Header or Time with sec/nanosec, got {type(header).__name__}'
        raise InputError(msg) from None


class StereoSynchronizer:
    """Match left/right images and camera_infos by stamp; hand off the newest set.

    Args:
        queue_size: messages kept per stream while waiting for a match (oldest dropped).
        approximate: False = exact stamps; True = stamps within `slop`.
        slop: seconds; approximate mode only. 0 (or inf) = no bound (like message_filters'
            ApproximateTime without a max interval, stereo_image_proc's tolerance 0.0).
    Counters (`stats`): matched (sets formed), taken, replaced (a set overwritten in the
    hand-off slot before it was taken), dropped (queue overflow), unmatched (messages
    discarded without a partner within slop, or older than an emitted set).
    """

    def __init__(self, queue_size: int = 5, approximate: bool = False,
                 slop: float = 0.0) -> None:
        if int(queue_size) != queue_size or queue_size < 1:
            raise ConfigError(f'queue_size: expected an integer >= 1, got {queue_size}')
        if not (slop >= 0):
            raise ConfigError(f'slop: expected seconds >= 0, got {slop}')
        self.queue_size = int(queue_size)
        self.approximate = bool(approximate)
        if not self.approximate:
            self._slop_ns: float = 0
        elif slop == 0 or math.isinf(slop):
            self._slop_ns = math.inf
        else:
            self._slop_ns = int(round(slop * 1e9))
        self.slop = slop
        self._queues: list[list[tuple[int, Any]]] = [[] for _ in STREAMS]
        self._last: list[int] = [-1] * len(STREAMS)  # newest stamp used / discarded per stream
        self._ready: StereoSet | None = None
        self._closed = False
        self._cond = threading.Condition()
        self._stats = dict.fromkeys(
            ('received', 'matched', 'taken', 'replaced', 'dropped', 'unmatched'), 0)

    # -- input ----------------------------------------------------------------------------

    def add(self, stream: str, msg: Any, stamp: int) -> StereoSet | None:
        """Queue one message; returns the set it completed (also put in the hand-off slot)."""
        try:
            index = STREAMS.index(stream)
        except ValueError:
            raise InputError(f'stream: expected one of {STREAMS}, got {stream!r}') from None
        stamp = int(stamp)
        with self._cond:
            self._stats['received'] += 1
            if stamp <= self._last[index]:
                # Older than (or equal to) a message already used or discarded: can't match.
                self._stats['unmatched'] += 1
                return None
            queue = self._queues[index]
            keys = [s for s, _ in queue]
            pos = bisect.bisect_right(keys, stamp)
            if pos and keys[pos - 1] == stamp:
                queue[pos - 1] = (stamp, msg)  # a duplicate stamp replaces the queued one
                self._stats['dropped'] += 1
            else:
                queue.insert(pos, (stamp, msg))
            if len(queue) > self.queue_size:
                old, _ = queue.pop(0)
                self._last[index] = max(self._last[index], old)
                self._stats['dropped'] += 1
            latest = None
            while (found := self._match()) is not None:
                latest = found
                self._stats['matched'] += 1
                if self._ready is not None:
                    self._stats['replaced'] += 1
                self._ready = found
            if latest is not None:
                self._cond.notify_all()
            return latest

    def _discard_head(self, index: int) -> None:
        old, _ = self._queues[index].pop(0)
        self._last[index] = max(self._last[index], old)
        self._stats['unmatched'] += 1

    def _match(self) -> StereoSet | None:
        """One matching step under the lock (see the module docstring)."""
        queues = self._queues
        while all(queues):
            pivot = max(q[0][0] for q in queues)
            picks = []
            for q in queues:
                best = min(range(len(q)), key=lambda i, q=q: abs(q[i][0] - pivot))
                picks.append(best)
            stamps = [q[i][0] for q, i in zip(queues, picks, strict=True)]
            if max(stamps) - min(stamps) <= self._slop_ns:
                msgs = []
                for index, (q, i) in enumerate(zip(queues, picks, strict=True)):
                    for _ in range(i):
                        self._discard_head(index)
                    used, msg = q.pop(0)
                    self._last[index] = used
                    msgs.append(msg)
                return StereoSet(*msgs, stamp_ns=stamps[0])
            limit = pivot - self._slop_ns
            for index, q in enumerate(queues):
                while q and q[0][0] < limit:
                    self._discard_head(index)
        return None

    # -- output ---------------------------------------------------------------------------

    def take(self, timeout: float | None = None) -> StereoSet | None:
        """Wait for and return the newest unclaimed set; None on timeout or after close()."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while self._ready is None and not self._closed:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                self._cond.wait(remaining)
            found, self._ready = self._ready, None
            if found is not None:
                self._stats['taken'] += 1
            return found

    def close(self) -> None:
        """Wake every waiting take() (they return None once the slot is empty)."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def reset(self) -> None:
        """Forget queued messages and the pending set (e.g. after a time jump); keep stats."""
        with self._cond:
            self._queues = [[] for _ in STREAMS]
            self._last = [-1] * len(STREAMS)
            self._ready = None

    @property
    def stats(self) -> dict[str, int]:
        """A snapshot of the counters, plus 'queued' (messages waiting, all streams)."""
        with self._cond:
            out = dict(self._stats)
            out['queued'] = sum(len(q) for q in self._queues)
            return out
