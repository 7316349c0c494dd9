"""A `python -m orstereo_ros.<module>` child process (the demo's and the DDS benchmark's
stereo_node) whose merged stdout/stderr a thread reads, so that the pipe never fills."""

from __future__ import annotations

import collections
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

__all__ = ['REPO', 'ChildProcess', 'child_env']

REPO = Path(__file__).resolve().parents[2]


def child_env(domain_id: int | None = None, *, localhost: bool = True) -> dict[str, str]:
    """This process's environment for a child: unbuffered output, the package importable,
    ROS_DOMAIN_ID when given, and (localhost) DDS kept on this machine."""
    env = dict(os.environ, PYTHONUNBUFFERED='1', RCUTILS_LOGGING_BUFFERED_STREAM='0')
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    if localhost:
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONPATH'] = os.pathsep.join(p for p in (str(REPO), env.get('PYTHONPATH')) if p)
    return env


class ChildProcess:
    """`python -m <args>` started now; `lines` keeps the last `keep` lines of its output."""

    def __init__(self, name: str, args: Sequence[str], env: dict[str, str],
                 keep: int = 200) -> None:
        self.name = name
        self.proc = subprocess.Popen([sys.executable, '-m', *args], env=env,
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self.lines: collections.deque[str] = collections.deque(maxlen=keep)
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    @property
    def exit_status(self) -> int | None:
        """The exit status once it has ended, else None."""
        return self.proc.poll()

    def tail(self, n: int = 15) -> str:
        """Its last `n` lines, each prefixed with its name."""
        self._thread.join(timeout=1.0)
        lines = list(self.lines)[-n:] or ['(no output)']
        return '\n'.join(f'  {self.name}| {line}' for line in lines)

    def stop(self, signum: int = signal.SIGTERM, timeout: float = 15.0) -> None:
        """`signum` (SIGTERM and SIGINT stop our entry points cleanly), then SIGKILL if it has
        not exited within `timeout` s."""
        if self.proc.poll() is None:
            self.proc.send_signal(signum)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        self._thread.join(timeout=2.0)
