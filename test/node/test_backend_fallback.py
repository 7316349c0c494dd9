"""A backend that cannot be built (no PyTorch, any error in its factory) falls back to sgbm:
the node starts, warns once and reports the fallback in /diagnostics."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus

from orstereo_ros.engine import BACKENDS, create_backend
from orstereo_ros.ros.messages import disparity_image_to_numpy
from test.node.harness import fresh_namespace, output_for, pair_messages, rendered, wait_until

ROS_DOMAIN_ID = 58
REPO = Path(__file__).resolve().parents[2]
MAX_DISP = 64

# stereo_node on a Python where `import torch` fails as it does where torch is not installed.
NO_TORCH_NODE = '''
import sys


class NoTorch:
    """Finds nothing for torch: every import of it raises ModuleNotFoundError."""

    def find_spec(self, name, path=None, target=None):
        if name.partition('.')[0] == 'torch':
            raise ModuleNotFoundError(f'No module named {name!r}', name=name)
        return None


sys.meta_path.insert(0, NoTorch())
from orstereo_ros.stereo_node import main

sys.exit(main())
'''


class NoTorchNode:
    """stereo_node without torch in a subprocess, its log (stdout + stderr) line by line."""

    def __init__(self, ns: str, *ros_args: str) -> None:
        env = dict(os.environ, ROS_DOMAIN_ID=str(ROS_DOMAIN_ID),
                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1',
                   RCUTILS_LOGGING_BUFFERED_STREAM='0')
        env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(REPO), env.get('PYTHONPATH')]))
        self.proc = subprocess.Popen(
            [sys.executable, '-c', NO_TORCH_NODE, '--ros-args', '-r', f'__ns:={ns}',
             *ros_args], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    @property
    def log(self) -> str:
        return '\n'.join(self.lines)

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGINT)
        try:
            rc = self.proc.wait(20.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise
        self._reader.join(5.0)
        return rc


def _values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_node_without_torch_falls_back_to_sgbm_with_one_warning_and_diagnostics(ros):
    ns = fresh_namespace()
    node = NoTorchNode(ns, '-p', 'backend:=orstereo', '-p', 'device:=cpu',
                       '-p', f'max_disparity:={MAX_DISP}')
    peer = ros.peer(ns)
    pair = rendered(6, 96, 128)
    try:
        wait_until(lambda: 'stereo_node ready' in node.log or node.proc.poll() is not None,
                   60.0, 'stereo_node ready')
        assert node.proc.poll() is None, node.log
        assert 'backend sgbm on cpu (OpenCV), lazy' in node.log
        peer.listen('disparity')
        wait_until(lambda: all(p.get_subscription_count() for p in peer.inputs.values()),
                   20.0, 'lazy node subscribed')
        msgs = pair_messages(pair)
        for _ in range(20):  # the node may match the peer's writers a little later
            stamp = peer.send(msgs)
            try:
                msg = output_for(peer, 'disparity', stamp, timeout=5.0)
                break
            except TimeoutError:
                continue
        else:
            raise AssertionError(f'no disparity from the node without torch\n{node.log}')
        name = f'{ns}/stereo_node: stereo'
        arrays = peer.diagnostics.wait(1, 10.0, lambda a: any(s.name == name
                                                               for s in a.status))
        status = next(s for s in arrays[-1].status if s.name == name)
    finally:
        rc = node.stop()
        ros.stop(peer)
    # The disparity is sgbm's, computed here on the same pair.
    reference = create_backend('sgbm', max_disparity=MAX_DISP).infer(pair.left, pair.right)
    disp = disparity_image_to_numpy(msg)
    valid = reference.disparity > 0
    np.testing.assert_allclose(disp[valid], reference.disparity[valid], atol=1e-4)
    # One warning names the fallback and its cause; nothing worse is logged.
    fallback = [line for line in node.lines if 'using sgbm' in line]
    assert len(fallback) == 1, node.log
    assert '[WARN]' in fallback[0] and "needs PyTorch, which cannot be imported (No module " \
        "named 'torch')" in fallback[0], fallback[0]
    assert not [line for line in node.lines if '[ERROR]' in line or '[FATAL]' in line]
    assert 'Traceback' not in node.log
    assert rc == 0, node.log
    # /diagnostics says so.
    values = _values(status)
    assert status.level == DiagnosticStatus.WARN
    assert status.message.startswith('fallback: orstereo unavailable (backend '), status.message
    assert values['backend'] == 'sgbm'
    assert 'needs PyTorch' in values['backend fallback']


def test_a_backend_whose_factory_raises_anything_falls_back_to_sgbm(ros, monkeypatch):
    def broken(**_: object) -> None:
        raise KeyError('rru.gru.convz.weight')  # e.g. a bug in a backend's loader

    monkeypatch.setitem(BACKENDS, 'orstereo', broken)
    node, peer = ros.start(backend='orstereo', max_disparity=MAX_DISP)
    try:
        assert node.backend_name == 'sgbm'
        assert node.fallback_reason == ("orstereo unavailable (KeyError: "
                                        "'rru.gru.convz.weight'); using sgbm")
        assert node.diagnostic_status().level == DiagnosticStatus.WARN
        peer.listen('disparity')
        peer.wait_matched(node)
        stamp = peer.send(pair_messages(rendered(7, 64, 96)))
        assert output_for(peer, 'disparity', stamp).image.width == 96
    finally:
        ros.stop(node, peer)

