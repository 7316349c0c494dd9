"""`python -m orstereo_ros.stereo_node` as users run it: default parameters (orstereo without
shipped weights falls back to sgbm), output over DDS, clean exit on SIGINT and SIGTERM."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from orstereo_ros.engine.engine import default_weights_path
from test.node.harness import fresh_namespace, pair_messages, rendered, wait_until

ROS_DOMAIN_ID = 51
REPO = Path(__file__).resolve().parents[2]


class NodeProcess:
    """The node in a subprocess, its stderr (rclpy's log) collected line by line."""

    def __init__(self, ns: str, *ros_args: str, domain: int = ROS_DOMAIN_ID,
                 command: tuple[str, ...] = ('-m', 'orstereo_ros.stereo_node')) -> None:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain),
                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1',
                   RCUTILS_LOGGING_BUFFERED_STREAM='0')
        env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(REPO), env.get('PYTHONPATH')]))
        self.proc = subprocess.Popen(
            [sys.executable, *command, '--ros-args', '-r', f'__ns:={ns}', *ros_args],
            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    @property
    def log(self) -> str:
        return '\n'.join(self.lines)

    def wait_ready(self, timeout: float = 60.0) -> None:
        wait_until(lambda: 'stereo_node ready' in self.log or self.proc.poll() is not None,
                   timeout, 'stereo_node ready')
        assert self.proc.poll() is None, self.log

    def stop(self, sig: int, timeout: float = 20.0) -> int:
        t0 = time.monotonic()
        self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise
        self._reader.join(5.0)
        self.stop_s = time.monotonic() - t0
        return rc



def send_until_disparity(peer, msgs, node, tries: int, timeout: float):
    """Send the set until a disparity comes back. The node process may match the peer's
    writers a little after the peer matched its readers (discovery is per side)."""
    for _ in range(tries):
        peer.send(msgs)
        try:
            return peer.outputs['disparity'].wait(1, timeout=timeout)[0]
        except TimeoutError:
            continue
    raise AssertionError(f'no disparity from the node process\n{node.log}')

def test_default_node_publishes_and_exits_cleanly_on_sigint(ros):
    """Default parameters: orstereo with the shipped weights, or sgbm while they are missing."""
    ns = fresh_namespace()
    node = NodeProcess(ns, '-p', 'device:=cpu')
    peer = ros.peer(ns)
    try:
        node.wait_ready()
        if default_weights_path().is_file():
            assert 'backend orstereo on cpu, lazy' in node.log
        else:
            assert 'weights file not found' in node.log and 'using sgbm' in node.log
            assert 'backend sgbm on cpu (OpenCV), lazy' in node.log
        peer.listen('disparity')
        wait_until(lambda: all(p.get_subscription_count() for p in peer.inputs.values()),
                   20.0, 'lazy node subscribed')
        msgs = pair_messages(rendered(6, 96, 128))
        msg = send_until_disparity(peer, msgs, node, tries=20, timeout=5.0)
        assert msg.image.width == 128
    finally:
        rc = node.stop(signal.SIGINT)
        ros.stop(peer)
    assert rc == 0, node.log
    assert 'Traceback' not in node.log
    assert node.stop_s < 10.0


def test_node_exits_cleanly_on_sigterm_while_processing(ros):
    ns = fresh_namespace()
    node = NodeProcess(ns, '-p', 'backend:=sgbm', '-p', 'always_process:=true')
    try:
        node.wait_ready()
        assert 'backend sgbm on cpu (OpenCV), always processing' in node.log
    finally:
        rc = node.stop(signal.SIGTERM)
    assert rc == 0, node.log
    assert 'Traceback' not in node.log


def test_invalid_start_up_parameter_exits_1_with_the_reason():
    env = dict(os.environ, ROS_DOMAIN_ID=str(ROS_DOMAIN_ID),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    result = subprocess.run(
        [sys.executable, '-m', 'orstereo_ros.stereo_node', '--ros-args', '-p', 'device:=gpu',
         '-p', 'backend:=sgbm'], cwd=REPO, env=env, capture_output=True, text=True,
        timeout=60, check=False)
    assert result.returncode == 1
    assert "invalid configuration: parameter device: expected auto, cpu, cuda or cuda:N, " \
        "got 'gpu'" in result.stdout + result.stderr
    assert 'Traceback' not in result.stderr


def test_node_loads_a_checkpoint_given_as_weights_and_runs_orstereo(ros, tmp_path):
    import torch

    from orstereo_ros.model.checkpoint import save_checkpoint
    from orstereo_ros.model.orstereo import build_model

    torch.manual_seed(0)
    weights = tmp_path / 'random_small.safetensors'
    save_checkpoint(weights, build_model('small'))
    ns = fresh_namespace()
    node = NodeProcess(ns, '-p', f'weights:={weights}', '-p', 'device:=cpu',
                       '-p', 'phase1_iterations:=1', '-p', 'phase2_iterations:=1',
                       '-p', 'max_disparity:=64')
    peer = ros.peer(ns)
    try:
        node.wait_ready()
        assert 'backend orstereo on cpu, lazy' in node.log
        peer.listen('disparity')
        wait_until(lambda: all(p.get_subscription_count() for p in peer.inputs.values()),
                   20.0, 'lazy node subscribed')
        msgs = pair_messages(rendered(6, 96, 128))
        msg = send_until_disparity(peer, msgs, node, tries=10, timeout=10.0)
        assert (msg.image.height, msg.image.width, msg.max_disparity) == (96, 128, 64.0)
    finally:
        rc = node.stop(signal.SIGINT)
        ros.stop(peer)
    assert rc == 0, node.log
