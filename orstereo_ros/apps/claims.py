"""Claims: '<output>.lock', created only where none is (O_EXCL locally, If-None-Match: * on
S3), so that two drivers never write one output. A claim names its owner and expires; the
owner refreshes it while it works, and a claim past its expiry (a driver that died), or of
a driver of this host whose process is gone, is taken over."""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

from orstereo_ros.apps.store import Location, create_exclusive, read_bytes, remove, write_bytes
from orstereo_ros.errors import OrstereoError

__all__ = ['LOCK_SUFFIX', 'Claim', 'claim', 'driver_id', 'kept']

LOCK_SUFFIX = '.lock'
DEFAULT_TTL_S = 600.0


def driver_id() -> str:
    """'host:pid:hex', unique to this run."""
    return f'{socket.gethostname()}:{os.getpid()}:{secrets.token_hex(4)}'


@dataclass
class Claim:
    """This run's claim on one output."""

    location: Location
    owner: str
    ttl_s: float
    refreshed: float = 0.0

    def _body(self) -> bytes:
        return json.dumps({'owner': self.owner, 'expires': time.time() + self.ttl_s}).encode()

    def refresh(self) -> None:
        """Push the expiry on (call well within ttl_s)."""
        write_bytes(self.location, self._body())
        self.refreshed = time.monotonic()

    def release(self) -> None:
        """Give the claim up (only when it is still ours)."""
        if _holder(self.location)[0] == self.owner:
            remove(self.location)


def _holder(loc: Location) -> tuple[str | None, float]:
    """(owner, expiry) of the claim at `loc`; (None, 0) when none is readable."""
    try:
        doc = json.loads(read_bytes(loc))
        return str(doc['owner']), float(doc['expires'])
    except FileNotFoundError:
        return None, 0.0
    except (ValueError, KeyError, TypeError):
        return '?', 0.0  # torn: expired


def _dead_here(owner: str) -> bool:
    """True when `owner` is a driver of this host whose process is gone (killed): its claim
    is taken over at once, not after its expiry."""
    host, _, rest = owner.partition(':')
    pid = rest.partition(':')[0]
    if host != socket.gethostname() or not pid.isdigit():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


def claim(output: Location, owner: str, ttl_s: float = DEFAULT_TTL_S) -> Claim | str:
    """Claim `output` for `owner`: the Claim, or who holds it ('owner until HH:MM:SS UTC')."""
    loc = output.with_suffix_added(LOCK_SUFFIX)
    mine = Claim(loc, owner, ttl_s)
    for _ in range(2):
        if create_exclusive(loc, mine._body()):
            mine.refreshed = time.monotonic()
            return mine
        holder, expires = _holder(loc)
        if holder is not None and expires > time.time() and not _dead_here(holder):
            return f'{holder} until {time.strftime("%H:%M:%S", time.gmtime(expires))} UTC'
        remove(loc)  # expired (its driver died) or gone meanwhile: take it over
    return 'another run (it claimed the output again meanwhile)'


@contextlib.contextmanager
def kept(held: Claim) -> Iterator[Claim]:
    """Keep `held` refreshed (every ttl_s / 3, in a thread) while the block runs; release it
    after. A failed refresh is retried at the next turn (the claim lapses only after ttl_s)."""
    stop = threading.Event()

    def keep() -> None:
        while not stop.wait(held.ttl_s / 3):
            with contextlib.suppress(OSError, OrstereoError):
                held.refresh()

    keeper = threading.Thread(target=keep, name='claim-keeper', daemon=True)
    keeper.start()
    try:
        yield held
    finally:
        stop.set()
        keeper.join()
        with contextlib.suppress(OSError, OrstereoError):
            held.release()
