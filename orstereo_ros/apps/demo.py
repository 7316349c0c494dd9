"""The README's demo: a bundled sample bag replayed through the live stereo_node.

    python -m orstereo_ros.demo [--bag samples/rendered_stereo] [--out out/demo]
                                [--backend orstereo|sgbm] [--rate FACTOR]

1. Starts `python -m orstereo_ros.stereo_node` in /stereo (always_process, the chosen backend;
   the node itself falls back to sgbm, with a warning, when the orstereo weights are missing).
2. Records its outputs (disparity, occlusion, points2, depth/image_rect) into <out>/outputs
   (MCAP), with the Recorder of `orstereo_ros.record` running in this process, which also
   reads the node's /diagnostics (the backend that really ran, latency, dropped sets).
3. Replays the bag (orstereo_ros.bag.player, as `python -m orstereo_ros.replay` does) at a rate
   the backend keeps up with: the node is latest-wins, so frames that come faster than it
   processes them would be dropped.
4. Stops everything, checks that every frame came out, evaluates the recorded bag against the
   ground truth beside the sample bag, writes PNG previews to <out>/previews and prints one
   summary line.

All DDS traffic stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) in its own
domain (--domain-id, default 91). Exit status 0, 1 when a step fails or a frame is missing,
130 when interrupted.
"""

from __future__ import annotations

import argparse
import collections
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from orstereo_ros.errors import OrstereoError

REPO = Path(__file__).resolve().parents[1]
DEFAULT_BAG = REPO / 'samples' / 'rendered_stereo'
NAMESPACE = '/stereo'
OUTPUTS = [f'{NAMESPACE}/disparity', f'{NAMESPACE}/occlusion', f'{NAMESPACE}/points2',
           f'{NAMESPACE}/depth/image_rect']
DISPARITY_TOPIC = OUTPUTS[0]
RECORD_DEPTH = 10
# Seconds between replayed frames per backend (the default --rate is the bag's frame period
# over this; x0.25 and x2 for the bundled 1 Hz bag): orstereo takes about 1-3 s per 320x240
# frame on a small CPU, so one frame every 4 s; sgbm well under 0.1 s.
FRAME_INTERVALS = {'orstereo': 4.0, 'orstereo_phase1': 4.0, 'sgbm': 0.5}
READY = re.compile(r'stereo_node ready: backend (\S+) on (.+?),')
FALLBACK = re.compile(r'backend (.+ unavailable .*; using sgbm)')


class DemoError(OrstereoError):
    """A demo step failed (the message says which, and what to try)."""


@dataclass
class DemoResult:
    """What the demo did; `line` is the one-line summary it prints."""

    frames: int
    backend: str
    fallback: str
    seconds_per_frame: float
    wall_seconds: float
    outputs: Path
    previews: list[Path]
    topic_counts: dict[str, int]
    accuracy: Any  # orstereo_ros.bag.evaluate.BagAccuracy
    line: str = ''


@dataclass
class _Child:
    """A child process whose merged stdout/stderr is read by a thread (the pipe never fills)."""

    name: str
    proc: subprocess.Popen[str]
    lines: collections.deque[str] = field(default_factory=lambda: collections.deque(maxlen=200))

    def __post_init__(self) -> None:
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def tail(self, n: int = 15) -> str:
        self._thread.join(timeout=1.0)
        lines = list(self.lines)[-n:] or ['(no output)']
        return '\n'.join(f'  {self.name}| {line}' for line in lines)

    def stop(self, timeout: float = 15.0) -> None:
        """SIGTERM (a clean stop for our entry points), then SIGKILL if it does not exit."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        self._thread.join(timeout=2.0)


class _Player:
    """orstereo_ros.bag.player.play() of a bag in a thread, from `node`'s publishers."""

    def __init__(self, node: Any, bag: Path, options: Any) -> None:
        self.finished = threading.Event()
        self.error: BaseException | None = None
        self.stats: Any = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(node, bag, options),
                                        name='demo-replay', daemon=True)
        self._thread.start()

    def _run(self, node: Any, bag: Path, options: Any) -> None:
        from orstereo_ros.bag.player import play
        from orstereo_ros.bag.reader import BagReader

        try:
            with BagReader(bag, on_error='stop') as reader:
                self.stats = play(node, reader, options, should_stop=self._stop.is_set)
        except Exception as err:  # noqa: BLE001  (reported by the main thread)
            self.error = err
        finally:
            self.finished.set()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)


def child_env(domain_id: int) -> dict[str, str]:
    """This process's environment with the demo's DDS settings and the package importable."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    env['PYTHONPATH'] = os.pathsep.join(p for p in (str(REPO), env.get('PYTHONPATH')) if p)
    return env


@contextmanager
def _localhost_only() -> Iterator[None]:
    """ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST for this process's own DDS participant."""
    old = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    try:
        yield
    finally:
        if old is None:
            os.environ.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)
        else:
            os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = old


def _start(name: str, args: list[str], env: dict[str, str]) -> _Child:
    proc = subprocess.Popen([sys.executable, '-m', *args], env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return _Child(name, proc)


def _bag_frames(bag: Path) -> tuple[int, float]:
    """(stereo frames, frame period in s) of a sample bag, from its left image topic."""
    from orstereo_ros.bag.reader import BagReader

    with BagReader(bag) as reader:
        images = [n for n, t in reader.topics.items()
                  if t.type == 'sensor_msgs/msg/Image' and 'left' in n]
        if not images:
            raise DemoError(f'{bag}: no left image topic')
        count = reader.topics[images[0]].message_count
        first, last = reader.time_range()
    if count < 1:
        raise DemoError(f'{bag}: no frames')
    return count, (last - first) / 1e9 / max(count - 1, 1)


def _status_values(msg: Any) -> dict[str, str] | None:
    """The stereo_node's KeyValues in a DiagnosticArray (None if it holds none of ours)."""
    for status in msg.status:
        if status.name.startswith(f'{NAMESPACE}/') and status.name.endswith(': stereo'):
            return {kv.key: kv.value for kv in status.values}
    return None


def _node_counts(diag: dict[str, str]) -> str:
    keys = ('images received', 'sets matched', 'sets processed', 'dropped sets', 'sync failures',
            'bad input', 'engine failures')
    return '; '.join(f'{k} {diag.get(k, "?")}' for k in keys)


def write_previews(outputs: Path, sample_bag: Path, folder: Path) -> list[Path]:
    """disparity_<i>.png, error_<i>.png (KITTI colours, against GT) and occlusion_<i>.png
    (against the GT occlusion where known) for every recorded frame."""
    from orstereo_ros.bag.reader import BagReader
    from orstereo_ros.bag.sample import load_ground_truth
    from orstereo_ros.geometry import StereoGeometry
    from orstereo_ros.ros.image_codec import image_to_numpy
    from orstereo_ros.ros.messages import disparity_image_to_numpy
    from orstereo_ros.visualize import colorize_disparity, error_map, occlusion_image, write_png

    gt = load_ground_truth(sample_bag)
    offset = 0.0
    with BagReader(sample_bag) as src:
        infos = {n: t for n, t in src.topics.items() if t.type == 'sensor_msgs/msg/CameraInfo'}
        left = next((n for n in infos if 'left' in n), None)
        right = next((n for n in infos if 'right' in n), None)
        if left and right:
            offset = StereoGeometry.from_camera_info(next(src.messages(left)).msg,
                                                     next(src.messages(right)).msg
                                                     ).disparity_offset
    written: list[Path] = []
    with BagReader(outputs) as reader:
        occlusions = {}
        for item in reader.messages(f'{NAMESPACE}/occlusion'):
            occlusions[item.log_time_ns] = image_to_numpy(item.msg)
        for i, item in enumerate(reader.messages(DISPARITY_TOPIC)):
            msg = item.msg
            stored = disparity_image_to_numpy(msg)
            disp = np.where(stored > msg.min_disparity - 1e-6, stored + np.float32(offset),
                            np.nan).astype(np.float32)
            hi = float(msg.max_disparity) + offset
            paths = {'disparity': folder / f'disparity_{i:04d}.png',
                     'error': folder / f'error_{i:04d}.png',
                     'occlusion': folder / f'occlusion_{i:04d}.png'}
            write_png(paths['disparity'], colorize_disparity(disp, 0.0, hi))
            written.append(paths['disparity'])
            gt_disp = gt_nonocc = None
            if gt is not None:
                try:
                    gt_disp, gt_nonocc = gt.for_stamp(item.log_time_ns)
                except KeyError:
                    pass
            if gt_disp is not None:
                pred = np.where(np.isfinite(disp), disp, 0.0).astype(np.float32)
                write_png(paths['error'], error_map(pred, gt_disp, np.isfinite(gt_disp)))
                written.append(paths['error'])
            occ = occlusions.get(item.log_time_ns)
            if occ is not None:
                gt_occ = None if gt_nonocc is None else ~gt_nonocc
                write_png(paths['occlusion'],
                          occlusion_image(occ.reshape(occ.shape[:2]) > 127, gt_occ))
                written.append(paths['occlusion'])
    return written


def run(bag: Path = DEFAULT_BAG, out: Path = Path('out/demo'), *, backend: str = 'orstereo',
        rate: float | None = None, weights: str = '', max_disparity: int = 64,
        domain_id: int = 91, progress: bool = True, startup_timeout: float = 120.0,
        log: Any = sys.stderr) -> DemoResult:
    """Run the demo; returns what it did (DemoResult.line is the summary).

    Raises:
        DemoError: a step failed or a frame is missing (the message says which).
    """
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    from orstereo_ros.bag.evaluate import evaluate_output_bag
    from orstereo_ros.bag.player import PlayOptions
    from orstereo_ros.bag.reader import BagReader
    from orstereo_ros.bag.recorder import Recorder
    from orstereo_ros.bag.writer import BagWriter

    began = time.monotonic()
    bag = Path(bag)
    out = Path(out)
    if not bag.exists():
        raise DemoError(f'no sample bag at {bag}')
    frames, period = _bag_frames(bag)
    outputs, previews = out / 'outputs', out / 'previews'
    for old in (outputs, previews):  # a demo is re-runnable: the last run's results go
        if old.exists():
            shutil.rmtree(old)
    out.mkdir(parents=True, exist_ok=True)

    env = child_env(domain_id)
    node_args = ['orstereo_ros.stereo_node', '--ros-args', '-r', f'__ns:={NAMESPACE}',
                 '-p', f'backend:={backend}', '-p', 'always_process:=true',
                 '-p', f'max_disparity:={max_disparity}']
    # The outputs are reliable with a history of 1 (as stereo_image_proc's); a recorder wants
    # every message, so a few are kept for DDS to resend what a busy subscriber missed (with
    # depth 1 the next frame would overwrite an unacknowledged one).
    for topic in OUTPUTS:
        node_args += ['-p', f'qos_overrides.{topic}.publisher.depth:={RECORD_DEPTH}']
    if weights:
        node_args += ['-p', f'weights:={weights}']
    children: list[_Child] = []
    context = Context()
    node = executor = bar = player = None
    diag: dict[str, str] = {}
    try:
        node_proc = _start('stereo_node', node_args, env)
        children.append(node_proc)
        with _localhost_only():
            rclpy.init(context=context, domain_id=domain_id,
                       signal_handler_options=SignalHandlerOptions.NO)
        node = Node('orstereo_demo', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)

        def on_diagnostics(msg: Any) -> None:
            values = _status_values(msg)
            if values is not None:
                diag.clear()
                diag.update(values)

        node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
        with BagWriter(outputs) as writer:
            recorder = Recorder(node, writer, OUTPUTS)

            def spin_until(done: Any, timeout: float, what: str) -> None:
                deadline = time.monotonic() + timeout
                while not done():
                    if node_proc.proc.poll() is not None:
                        raise DemoError(f'stereo_node exited with status '
                                        f'{node_proc.proc.returncode} {what}:\n'
                                        f'{node_proc.tail()}')
                    if time.monotonic() > deadline:
                        raise DemoError(f'timed out after {timeout:.0f} s {what}')
                    executor.spin_once(timeout_sec=0.05)

            # 1. The node is up and its four outputs are subscribed by our recorder.
            print(f'demo: starting stereo_node (backend {backend}) ...', file=log)
            spin_until(lambda: any(READY.search(line) for line in node_proc.lines)
                       and recorder.subscribed == sorted(OUTPUTS), startup_timeout,
                       'waiting for stereo_node and its outputs')
            ready = next(m for m in map(READY.search, node_proc.lines) if m)
            actual = ready.group(1)
            fallback = next((m.group(1) for m in map(FALLBACK.search, node_proc.lines) if m),
                            '')
            if fallback:
                print(f'demo: warning: {fallback}', file=log)
            factor = rate if rate is not None else period / FRAME_INTERVALS.get(actual, 4.0)
            interval = period / factor
            print(f'demo: stereo_node runs {actual} on {ready.group(2)}; replaying {frames} '
                  f'frames of {bag} at x{factor:g} (one every {interval:.2f} s)', file=log)

            # 2. Replay, in this process: a replay process that exits right after its last
            # publish can take that (best-effort) frame with it before DDS has sent it all.
            # The delay lets the node's side of discovery catch up with the player's.
            # The player has a node of its own, which no executor spins (it only publishes).
            player_node = Node('orstereo_demo_replay', context=context)
            player = _Player(player_node, bag, PlayOptions(rate=factor, delay_s=1.0,
                                                    wait_for_subscribers_s=30.0))
            if progress:
                from tqdm import tqdm

                bar = tqdm(total=frames, desc='demo: frames out', unit='frame', file=log,
                           dynamic_ncols=True)
            seen = 0
            replay_done: float | None = None
            grace = 10.0 + 3.0 * interval  # after the replay: time for the last frame
            expected = 45.0 + frames * interval + grace
            deadline = time.monotonic() + expected
            while not all(n >= frames for n in recorder.stats.per_topic.values()):
                if node_proc.proc.poll() is not None:
                    raise DemoError(f'stereo_node exited with status '
                                    f'{node_proc.proc.returncode} during the replay:\n'
                                    f'{node_proc.tail()}')
                if player.error is not None:
                    raise DemoError(f'replay failed: {player.error}') from player.error
                if replay_done is None and player.finished.is_set():
                    replay_done = time.monotonic()
                now = time.monotonic()
                if (replay_done is not None and now - replay_done > grace) or now > deadline:
                    got = recorder.stats.per_topic
                    raise DemoError(
                        f'only {got[DISPARITY_TOPIC]} of {frames} frames came out of '
                        f'stereo_node ({", ".join(f"{t} {n}" for t, n in got.items())}; '
                        f'{_node_counts(diag)}): the backend is slower than the replay, '
                        f'or the machine is too busy; try a smaller --rate than {factor:g}')
                executor.spin_once(timeout_sec=0.05)
                count = recorder.stats.per_topic[DISPARITY_TOPIC]
                if bar is not None and count > seen:
                    bar.update(count - seen)
                seen = count
            if bar is not None:
                bar.close()
                bar = None
            # 3. One more /diagnostics (1 Hz) that has seen every frame, for the timings.
            try:
                spin_until(lambda: int(diag.get('sets processed', '0')) >= frames, 5.0,
                           'waiting for the final diagnostics')
            except DemoError:
                pass  # the summary uses the last one; the frames themselves are all there
            recorder.close()
    finally:
        if bar is not None:
            bar.close()
        if player is not None:
            player.stop()
            player_node.destroy_node()
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        for child in reversed(children):
            child.stop()

    # 4. Check, evaluate, preview, summarize.
    with BagReader(outputs) as reader:
        counts = {t: reader.topics[t].message_count if t in reader.topics else 0
                  for t in OUTPUTS}
    missing = {t: n for t, n in counts.items() if n != frames}
    if missing:
        raise DemoError(f'{outputs}: expected {frames} messages per output, got {missing}')
    dropped = int(diag.get('dropped sets', '0') or 0)
    if dropped:
        raise DemoError(f'stereo_node dropped {dropped} set(s); try a smaller --rate')
    accuracy = evaluate_output_bag(outputs, bag)
    if accuracy.frames != frames:
        raise DemoError(f'{outputs}: {accuracy.frames} disparity images for {frames} frames')
    pictures = write_previews(outputs, bag, previews)
    latency_ms = float(diag.get('latency mean (ms)', 'nan'))
    wall = time.monotonic() - began
    actual_text = f'backend {actual}' + (f', fallback from {backend}' if fallback else '')
    if accuracy.per_frame:
        quality = (f'EPE {accuracy.mean("epe_noc"):.2f} px (non-occluded), '
                   f'bad-2 {accuracy.mean("bad2_noc"):.1f} %')
    else:
        quality = 'no ground truth'
    per_frame = f'{latency_ms / 1000.0:.2f} s/frame' if math.isfinite(latency_ms) \
        else 'n/a s/frame'
    line = (f'demo: {frames} frames through stereo_node ({actual_text}), {quality}, '
            f'{per_frame}, {wall:.0f} s in all -> {outputs} (MCAP), {previews}/*.png')
    return DemoResult(frames, actual, fallback, latency_ms / 1000.0, wall, outputs, pictures,
                      counts, accuracy, line)


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface."""
    p = argparse.ArgumentParser(prog='demo', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--bag', type=Path, default=DEFAULT_BAG,
                   help='sample bag with GT beside it (default: the bundled rendered one)')
    p.add_argument('--out', type=Path, default=Path('out/demo'),
                   help='output folder: outputs/ (MCAP) and previews/ (default out/demo)')
    p.add_argument('--backend', choices=['orstereo', 'sgbm'], default='orstereo',
                   help="stereo_node's backend (default orstereo, which falls back to sgbm "
                        'without weights)')
    p.add_argument('--rate', type=float, default=None,
                   help='replay time factor (default: one frame every 4 s for orstereo, '
                        'every 0.5 s for sgbm; x0.25 and x2 for the bundled 1 Hz bag)')
    p.add_argument('--weights', default='', help="orstereo checkpoint (default: shipped)")
    p.add_argument('--max-disparity', type=int, default=64,
                   help='search range in px (default 64; the sample stays below 48)')
    p.add_argument('--domain-id', type=int, default=91, help='ROS_DOMAIN_ID (default 91)')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = build_parser().parse_args(argv)
    if args.rate is not None and args.rate <= 0:
        print('demo: --rate must be > 0', file=sys.stderr)
        return 2

    def on_term(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, on_term)
    try:
        result = run(args.bag, args.out, backend=args.backend, rate=args.rate,
                     weights=args.weights, max_disparity=args.max_disparity,
                     domain_id=args.domain_id, progress=not args.no_progress)
    except KeyboardInterrupt:
        print('demo: interrupted', file=sys.stderr)
        return 130
    except OrstereoError as err:
        print(f'demo failed: {err}', file=sys.stderr)
        return 1
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    print(result.line)
    return 0


if __name__ == '__main__':
    sys.exit(main())
