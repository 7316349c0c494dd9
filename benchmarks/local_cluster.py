"""A cluster the way users run one, on this machine only: an S3 API (moto's server mode) and a
Ray head started with `ray start --head`, jobs sent with `ray job submit`. For the fleet tests
and `python -m benchmarks fleet --s3`; every port is on 127.0.0.1 and picked free.

    python -m benchmarks local_cluster [--num-cpus 2]   # both, until Ctrl-C: try the
                                                        # fleet's commands by hand

The head runs as `ray start --head --block` in a session of its own, with its own
--temp-dir and ports, so that stopping it (SIGTERM to that process, which stops what it
started, then SIGKILL to its process group) touches no other Ray of this user: `ray stop`
stops every Ray of the user on the machine and cannot be scoped to one.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = ['JobResult', 'RayHead', 'S3Server', 'free_port', 'main', 'ray_head', 's3_server']

CREDENTIALS = {'AWS_ACCESS_KEY_ID': 'testing', 'AWS_SECRET_ACCESS_KEY': 'testing',
               'AWS_DEFAULT_REGION': 'us-east-1'}


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(('127.0.0.1', 0))
        return int(sock.getsockname()[1])


@dataclass
class S3Server:
    """A moto S3 server on 127.0.0.1 and the environment that reaches it."""

    endpoint: str
    env: dict[str, str]

    def client(self):  # noqa: ANN201  (a boto3 S3 client)
        """A boto3 client of this server."""
        import boto3

        return boto3.client('s3', endpoint_url=self.endpoint, region_name='us-east-1',
                            aws_access_key_id='testing', aws_secret_access_key='testing')


@contextlib.contextmanager
def s3_server() -> Iterator[S3Server]:
    """moto's ThreadedMotoServer on a free port of 127.0.0.1, stopped at the end."""
    import logging

    from moto.server import ThreadedMotoServer

    logging.getLogger('werkzeug').setLevel(logging.ERROR)  # no line per request
    port = free_port()
    server = ThreadedMotoServer(ip_address='127.0.0.1', port=port, verbose=False)
    server.start()
    endpoint = f'http://127.0.0.1:{port}'
    try:
        yield S3Server(endpoint, {**CREDENTIALS, 'AWS_ENDPOINT_URL': endpoint})
    finally:
        server.stop()


@dataclass
class JobResult:
    """A finished `ray job submit`: its exit status and its output (the driver's, streamed)."""

    returncode: int
    logs: str


@dataclass
class RayHead:
    """A running head: its GCS address and the dashboard address jobs are sent to."""

    address: str
    dashboard: str
    env: dict[str, str]
    temp_dir: Path

    def submit(self, entrypoint: Sequence[str], timeout: float = 300.0) -> JobResult:
        """`ray job submit -- ENTRYPOINT` (it waits and streams the job's output); its exit
        status (0: the job succeeded) and that output."""
        ray = str(Path(sys.executable).with_name('ray'))
        env = {**self.env, 'RAY_ADDRESS': self.dashboard}
        done = subprocess.run([ray, 'job', 'submit', '--log-style', 'record', '--',
                               *entrypoint], env=env, capture_output=True, text=True,
                              timeout=timeout)
        return JobResult(done.returncode, done.stdout + done.stderr)


@contextlib.contextmanager
def ray_head(num_cpus: int = 2, env: dict[str, str] | None = None) -> Iterator[RayHead]:
    """`ray start --head --block` on 127.0.0.1 with `num_cpus`, its own temp dir and ports; the
    environment `env` (credentials, endpoint) is the head's, so its workers and jobs have it,
    as a cluster whose nodes export them before `ray start`. Stopped at the end."""
    temp_dir = Path(tempfile.mkdtemp(prefix='ray-', dir='/tmp'))  # short: Ray's socket paths
    low = min(free_port(), 60000)  # the workers' ports: low .. low + 200
    taken: set[int] = set()

    def pick() -> int:  # a free port outside the workers' range, each once
        while True:
            port = free_port()
            if port not in taken and not low <= port <= low + 200:
                taken.add(port)
                return port

    port, dashboard = pick(), pick()
    env = {**os.environ, **(env or {}), 'RAY_USAGE_STATS_ENABLED': '0',
           'RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER': '0',
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_DOMAIN_ID': '93'}
    env.pop('RAY_ADDRESS', None)
    ray = str(Path(sys.executable).with_name('ray'))
    ports = {'--port': port, '--dashboard-port': dashboard,
             '--node-manager-port': pick(), '--object-manager-port': pick(),
             '--ray-client-server-port': pick(), '--dashboard-agent-listen-port': pick(),
             '--dashboard-agent-grpc-port': pick(), '--runtime-env-agent-port': pick(),
             '--metrics-export-port': pick()}
    command = [ray, 'start', '--head', '--block', '--node-ip-address', '127.0.0.1',
               '--num-cpus', str(num_cpus), '--num-gpus', '0', '--include-dashboard', 'true',
               '--dashboard-host', '127.0.0.1', '--temp-dir', str(temp_dir),
               '--disable-usage-stats', '--min-worker-port', str(low),
               '--max-worker-port', str(low + 200),
               *[str(x) for kv in ports.items() for x in kv]]
    log = open(temp_dir / 'head.log', 'w')  # noqa: SIM115  (closed in finally)
    proc = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    head = RayHead(f'127.0.0.1:{port}', f'http://127.0.0.1:{dashboard}', env, temp_dir)
    try:
        _wait_for_jobs_api(head, proc)
        yield head
    finally:
        _stop(proc)
        log.close()
        shutil.rmtree(temp_dir, ignore_errors=True)


def _wait_for_jobs_api(head: RayHead, proc: subprocess.Popen[bytes], timeout: float = 90.0
                       ) -> None:
    import urllib.error
    import urllib.request

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f'ray start --head exited {proc.returncode}: '
                               f'{(head.temp_dir / "head.log").read_text()[-2000:]}')
        try:
            with urllib.request.urlopen(f'{head.dashboard}/api/version', timeout=2):
                return
        except urllib.error.HTTPError:  # it answers (401 without a token): it is up
            return
        except OSError:
            pass
        time.sleep(0.5)
    raise RuntimeError(f'the Ray head did not answer within {timeout:.0f} s')


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """SIGTERM to `ray start --block` (it stops the processes it started), then SIGKILL to its
    process group for anything left."""
    with contextlib.suppress(ProcessLookupError):
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        pass
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=10)


def main(argv: Sequence[str] | None = None) -> int:
    """Start both, print the environment that reaches them, wait for Ctrl-C, stop both."""
    import argparse

    p = argparse.ArgumentParser(prog='python -m benchmarks local_cluster', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--num-cpus', type=int, default=2)
    p.add_argument('--bucket', default='flights')
    args = p.parse_args(argv)
    with s3_server() as s3, ray_head(args.num_cpus, env=s3.env) as head:
        s3.client().create_bucket(Bucket=args.bucket)
        exports = ' '.join(f'{k}={v}' for k, v in sorted(s3.env.items()))
        print(f'S3 at {s3.endpoint} (bucket {args.bucket}), Ray head at {head.address}\n'
              f'export {exports} RAY_ADDRESS={head.dashboard}\n'
              f'ray job submit -- python -m orstereo_ros.process_bag s3://{args.bucket}/... '
              f'--ray ...\nCtrl-C stops both.', flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            while True:
                time.sleep(1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
