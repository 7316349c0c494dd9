"""Four-stream stereo synchronizer (left/right image and camera_info), exact or approximate
time, with a latest-wins hand-off to a worker thread. Pure Python: works on any objects,
stamps are passed in as integer nanoseconds.

Matching (each stream must arrive in stamp order, as message_filters assumes):
the pivot is the newest head of the four queues; each stream offers its latest queued message
not after the pivot; if the four stamps span <= slop (exact mode: slop 0) they form a set,
and everything up to the used messages is removed (older leftovers are counted unmatched).
Otherwise heads older than pivot - slop can never be matched and are discarded (unmatched).
Sets therefore come out in stamp order, never cross, and use each message at most once.

Time jumps back (a looped bag, a restarted player, a clock reset): a message older than the
newest one received on its stream is held as a candidate. It starts a new timeline when the
same stream goes on from it (its next message is newer than the candidate, and not newer than
the old newest), or when every stream that has received messages holds a candidate (a whole
set from the new timeline). The synchronizer then forgets the old queues (counted unmatched),
counts the jump (`time_jumps`), calls `on_time_jump` and matches the candidates. A stream
still on the old timeline has its messages held back (not matched) until it goes back too,
which drops them (unmatched), or until the new timeline reaches their stamps. A stream that goes
on forward after a single older message drops that message as a late one (unmatched).
"""

from __future__ import annotations

import bisect
import math
import threading
import time
from collections.abc import Callable
from typing import Any, NamedTuple

from orstereo_ros.errors import ConfigError, InputError

__all__ = ['STREAMS', 'StereoSet', 'StereoSynchronizer', 'TimeJump', 'stamp_ns']

STREAMS = ('left_image', 'left_info', 'right_image', 'right_info')
NO_STAMP = -(1 << 63)  # older than any stamp: nothing received / used yet


class StereoSet(NamedTuple):
    """One matched set; stamp_ns is the left image's stamp."""

    left_image: Any
    left_info: Any
    right_image: Any
    right_info: Any
    stamp_ns: int


class TimeJump(NamedTuple):
    """A jump back of the stamps: `stream` went from `from_ns` (its newest stamp) back to
    `to_ns` (the first stamp of the new timeline)."""

    stream: str
    from_ns: int
    to_ns: int

    @property
    def seconds(self) -> float:
        """How far back, in seconds (positive)."""
        return (self.from_ns - self.to_ns) * 1e-9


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
        on_time_jump: called with a TimeJump (outside the lock) each time the stamps jump
            back and the synchronizer starts over (see the module docstring).
    Counters (`stats`): matched (sets formed), taken, replaced (a set overwritten in the
    hand-off slot before it was taken), dropped (queue overflow), unmatched (messages
    discarded without a partner within slop, late ones, and those forgotten at a time jump),
    time_jumps.
    """

    def __init__(self, queue_size: int = 5, approximate: bool = False,
                 slop: float = 0.0,
                 on_time_jump: Callable[[TimeJump], Any] | None = None) -> None:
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
        self._last: list[int] = [NO_STAMP] * len(STREAMS)  # newest stamp used / discarded
        self._newest: list[int] = [NO_STAMP] * len(STREAMS)  # newest stamp received per stream
        # a message older than its stream's newest, held until the stream shows whether its
        # time jumped back (see the module docstring)
        self._candidates: list[tuple[int, Any] | None] = [None] * len(STREAMS)
        self._following: set[int] = set()  # streams yet to follow the last time jump
        self._held: list[list[tuple[int, Any]]] = [[] for _ in STREAMS]  # theirs, held back
        self._on_time_jump = on_time_jump
        self._ready: StereoSet | None = None
        self._closed = False
        self._cond = threading.Condition()
        self._stats = dict.fromkeys(
            ('received', 'matched', 'taken', 'replaced', 'dropped', 'unmatched',
             'time_jumps'), 0)

    # -- input ----------------------------------------------------------------------------

    def add(self, stream: str, msg: Any, stamp: int) -> StereoSet | None:
        """Queue one message; returns the set it completed (also put in the hand-off slot)."""
        try:
            index = STREAMS.index(stream)
        except ValueError:
            raise InputError(f'stream: expected one of {STREAMS}, got {stream!r}') from None
        stamp = int(stamp)
        jump = None
        with self._cond:
            self._stats['received'] += 1
            candidate = self._candidates[index]
            if stamp < self._newest[index] or (
                    candidate is not None and candidate[0] < stamp == self._newest[index]):
                jump = self._went_back(index, msg, stamp)
            else:
                if self._candidates[index] is not None:  # the stream went on: a late message
                    self._candidates[index] = None
                    self._stats['unmatched'] += 1
                self._newest[index] = stamp
                if index in self._following:
                    self._hold(index, msg, stamp)
                else:
                    self._queue(index, msg, stamp)
            self._release_held()
            latest = self._match_all()
        if jump is not None and self._on_time_jump is not None:
            self._on_time_jump(jump)
        return latest

    def _queue(self, index: int, msg: Any, stamp: int) -> None:
        if stamp <= self._last[index]:
            # Older than (or equal to) a message already used or discarded: can't match.
            self._stats['unmatched'] += 1
            return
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

    def _hold(self, index: int, msg: Any, stamp: int) -> None:
        held = self._held[index]
        held.append((stamp, msg))
        if len(held) > self.queue_size:
            held.pop(0)
            self._stats['dropped'] += 1

    def _release_held(self) -> None:
        """Queue the held messages that the new timeline has reached (within slop)."""
        if not self._following:
            return
        head = max((self._newest[i] for i in range(len(STREAMS)) if i not in self._following),
                   default=NO_STAMP)
        for index in self._following:
            held = self._held[index]
            while held and held[0][0] <= head + self._slop_ns:
                stamp, msg = held.pop(0)
                self._queue(index, msg, stamp)

    def _end_following(self) -> None:
        for index in self._following:
            for stamp, msg in self._held[index]:
                self._queue(index, msg, stamp)
            self._held[index] = []
        self._following = set()

    def _match_all(self) -> StereoSet | None:
        latest = None
        while (found := self._match()) is not None:
            latest = found
            self._end_following()  # the streams agree on a timeline again
            self._stats['matched'] += 1
            if self._ready is not None:
                self._stats['replaced'] += 1
            self._ready = found
        if latest is not None:
            self._cond.notify_all()
        return latest

    def _went_back(self, index: int, msg: Any, stamp: int) -> TimeJump | None:
        """A message older than its stream's newest (under the lock); a TimeJump if it
        confirms one."""
        if index in self._following:
            # A jump is under way and this stream now follows it: what it queued after the
            # new stamp belongs to the old timeline.
            self._following.discard(index)
            self._stats['unmatched'] += len(self._held[index])
            self._held[index] = []
            self._drop_newer(index, stamp)
            self._newest[index] = stamp
            self._queue(index, msg, stamp)
            return None
        candidate = self._candidates[index]
        if candidate is not None and candidate[0] < stamp:
            return self._start_timeline(index, [candidate, (stamp, msg)])
        if candidate is not None:
            self._stats['unmatched' if candidate[0] != stamp else 'dropped'] += 1
        self._candidates[index] = (stamp, msg)
        active = [i for i in range(len(STREAMS)) if self._newest[i] != NO_STAMP]
        if all(self._candidates[i] is not None for i in active):
            first = active[0]  # named after the first stream (left_image when it is active)
            jump = TimeJump(STREAMS[first], self._newest[first], self._candidates[first][0])
            return self._start_timeline(index, [(stamp, msg)], jump)
        return None

    def _start_timeline(self, index: int, msgs: list[tuple[int, Any]],
                        jump: TimeJump | None = None) -> TimeJump:
        """Forget the old timeline and queue the messages of the new one (`msgs` of stream
        `index`, and every stream's candidate)."""
        jump = jump or TimeJump(STREAMS[index], self._newest[index], msgs[0][0])
        self._stats['time_jumps'] += 1
        self._stats['unmatched'] += sum(len(q) for q in self._queues) + \
            sum(len(h) for h in self._held)
        self._queues = [[] for _ in STREAMS]
        self._held = [[] for _ in STREAMS]
        self._last = [NO_STAMP] * len(STREAMS)
        candidates, self._candidates = self._candidates, [None] * len(STREAMS)
        candidates[index] = None
        self._following = set()
        for i, candidate in enumerate(candidates):
            if candidate is not None:
                self._newest[i] = candidate[0]
                self._queue(i, candidate[1], candidate[0])
            elif i != index and self._newest[i] > jump.to_ns:
                self._following.add(i)  # still on the old timeline: follows when it goes back
        for stamp, msg in msgs:
            self._queue(index, msg, stamp)
        self._newest[index] = msgs[-1][0]
        return jump

    def _drop_newer(self, index: int, stamp: int) -> None:
        queue = self._queues[index]
        keep = [(s, m) for s, m in queue if s < stamp]
        self._stats['unmatched'] += len(queue) - len(keep)
        self._queues[index] = keep
        self._last[index] = NO_STAMP

    def _discard_head(self, index: int) -> None:
        old, _ = self._queues[index].pop(0)
        self._last[index] = max(self._last[index], old)
        self._stats['unmatched'] += 1

    def _match(self) -> StereoSet | None:
        """One matching step under the lock (see the module docstring)."""
        queues = self._queues
        while all(queues):
            pivot = max(q[0][0] for q in queues)
            # Each stream offers its latest message not after the pivot (every head is). Any
            # set formed later has its newest stamp >= pivot, so when these span more than
            # slop, the oldest of them can never be matched and is discarded below: each
            # round forms a set or discards a head (a pick after the pivot could do neither).
            picks = [bisect.bisect_right([t for t, _ in q], pivot) - 1 for q in queues]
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

    def reopen(self) -> None:
        """Undo close(): take() waits for sets again (a managed node's next activation)."""
        with self._cond:
            self._closed = False

    def reset(self) -> None:
        """Forget queued messages and the pending set (e.g. after a time jump); keep stats."""
        with self._cond:
            self._queues = [[] for _ in STREAMS]
            self._last = [NO_STAMP] * len(STREAMS)
            self._newest = [NO_STAMP] * len(STREAMS)
            self._candidates = [None] * len(STREAMS)
            self._following = set()
            self._held = [[] for _ in STREAMS]
            self._ready = None

    @property
    def stats(self) -> dict[str, int]:
        """A snapshot of the counters, plus 'queued' (messages waiting, all streams, those held
        at a time jump included)."""
        with self._cond:
            out = dict(self._stats)
            out['queued'] = sum(len(q) for q in self._queues) + \
                sum(len(h) for h in self._held) + sum(c is not None for c in self._candidates)
            return out
