"""Real `python -m orstereo_ros.replay` and `record` processes for the app tests, with DDS on
localhost in a domain of the test's own; small synthetic sample bags and their payloads."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path


def dds_env(domain: int) -> dict[str, str]:
    """This environment with ROS_DOMAIN_ID `domain`, localhost DDS and unbuffered output."""
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                PYTHONUNBUFFERED='1')


def start_record(out: Path, topics: Sequence[str], *options: str, env: dict[str, str]
                 ) -> subprocess.Popen[str]:
    """`python -m orstereo_ros.record OUT --topics ... OPTIONS`, output merged into stdout."""
    return subprocess.Popen(
        [sys.executable, '-m', 'orstereo_ros.record', str(out), '--topics', *topics, *options],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def replay(bag: Path, *options: str, env: dict[str, str], timeout: float = 60.0
           ) -> subprocess.CompletedProcess[str]:
    """`python -m orstereo_ros.replay BAG --no-progress OPTIONS`, run to its end."""
    return subprocess.run(
        [sys.executable, '-m', 'orstereo_ros.replay', str(bag), '--no-progress', *options],
        env=env, capture_output=True, text=True, timeout=timeout)


def sample_bag(path: Path, frames: int = 3, seed: int = 0, size: str = '96x64') -> Path:
    """A small synthetic stereo bag (make_sample_bag) at `path`."""
    from orstereo_ros import make_sample_bag

    assert make_sample_bag.main([str(path), '--synthetic', '--size', size, '--frames',
                                 str(frames), '--max-disparity', '12', '--seed', str(seed)]) == 0
    return path


def payloads(bag: Path) -> dict[str, list[bytes]]:
    """{topic: serialized payloads in log-time order}."""
    from orstereo_ros.bag.reader import BagReader

    out: dict[str, list[bytes]] = {}
    with BagReader(bag) as reader:
        for item in reader.messages(decode=False):
            out.setdefault(item.topic, []).append(bytes(item.data))
    return out


def kill_announced(pid_file: Path, killed: list[int], times: int = 1, timeout: float = 60.0,
                   before_kill: Callable[[int], None] | None = None) -> None:
    """SIGKILL the worker that writes its pid to `pid_file`, `times` times (each time a new
    pid, appended to `killed`); `before_kill(number of kills so far)` runs before each."""
    import signal
    import time

    deadline = time.monotonic() + timeout
    while len(killed) < times and time.monotonic() < deadline:
        try:
            pid = int(pid_file.read_text())
        except (FileNotFoundError, ValueError):
            pid = 0
        if pid and pid not in killed:
            if before_kill is not None:
                before_kill(len(killed))
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)
        time.sleep(0.05)
