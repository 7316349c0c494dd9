"""SIGTERM / SIGINT to a real process_bag while it writes or closes: never a broken bag.

Each try starts `python -m orstereo_ros.process_bag` in a subprocess, waits for its temporary
output, sends a real signal (some tries a second one 10-50 ms later) at a different point of
the run, from the first frames to the closing, and checks what is on disk: either a bag that
reads back whole, whose metadata.yaml and MCAP summary agree with its messages, or nothing.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from orstereo_ros.apps.process import OUTPUT_KEY, STATUS_KEY
from orstereo_ros.bag.metadata import METADATA_FILE, BagMetadata
from orstereo_ros.bag.reader import BagReader, read_custom_data
from orstereo_ros.bag.writer import BagWriter, is_temporary

from ..bag.independent import stereo_frames

FRAMES = 60


@pytest.fixture(scope='module')
def long_bag(tmp_path_factory) -> Path:
    bag = tmp_path_factory.mktemp('signals') / 'flight.mcap'
    with BagWriter(bag) as writer:
        for rec in stereo_frames(FRAMES):
            writer.write(rec.topic, rec.msg, rec.log_time_ns)
    return bag


def _start(bag: Path, out: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    return subprocess.Popen(
        [sys.executable, '-m', 'orstereo_ros.process_bag', str(bag), '-o', str(out),
         '--no-progress', '--max-disparity', '16'], env=env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)


def _temporaries(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if is_temporary(p)]


def _wait_for_output(proc: subprocess.Popen, out: Path) -> float:
    """monotonic time at which the writer's output (temporary or not) appeared."""
    deadline = time.monotonic() + 120
    while not (_temporaries(out.parent) or out.exists()):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, 'process_bag never started writing'
        time.sleep(0.002)
    return time.monotonic()


def _check_output(out: Path, rc: int, err: str) -> str:
    """Assert that `out` is absent or a whole bag matching its metadata; return what it is."""
    assert 'Traceback' not in err, err
    assert not _temporaries(out.parent), (_temporaries(out.parent), err)
    if not out.exists():
        assert rc == 130, (rc, err)
        assert f'nothing was left at {out}' in err, err
        return 'none'
    with BagReader(out) as reader:
        assert reader.damage == [], reader.damage
        counts = dict.fromkeys(reader.topics, 0)
        for m in reader.messages():
            counts[m.topic] += 1
        assert reader.errors == []
        assert {t: i.message_count for t, i in reader.topics.items()} == counts
    mcap_file = out / f'{out.name}_0.mcap' if out.is_dir() else out
    with open(mcap_file, 'rb') as f:  # the summary, read by the mcap library itself
        summary = make_reader(f).get_summary()
        stats = summary.statistics.channel_message_counts
        assert {summary.channels[c].topic: n for c, n in stats.items() if n} == \
            {t: n for t, n in counts.items() if n}
        assert sorted(c.topic for c in summary.channels.values()) == sorted(counts)
    if out.is_dir():
        meta = BagMetadata.load(out / METADATA_FILE)
        assert {t.name: t.message_count for t in meta.topics} == counts
        assert meta.message_count == sum(counts.values())
        assert [f.path for f in meta.files] == [mcap_file.name]
    marker = read_custom_data(out)
    assert marker[OUTPUT_KEY] == 'process_bag'
    frames = counts.get('/cam/disparity', 0)
    assert counts.get('/cam/occlusion', 0) == counts.get('/cam/points2', 0) == frames
    assert marker['orstereo_ros.frames'] == str(frames)
    if rc == 0 or rc in (-signal.SIGTERM, -signal.SIGINT):
        # A signal after main() returned meets the default handlers of the interpreter's
        # shutdown: the bag was finished before, and nothing claims otherwise.
        assert marker[STATUS_KEY] == 'complete' and frames == FRAMES, (rc, marker)
        assert 'interrupted' not in err
        return 'complete'
    assert rc == 130, (rc, err)
    if marker[STATUS_KEY] == 'complete':
        assert f'interrupted after {out} was finished (complete, {frames} frames)' in err, err
    else:
        assert marker[STATUS_KEY] == 'interrupted'
        assert (f'{out} is a finished bag with the {frames} frames processed before the signal '
                f'(marked orstereo_ros.status: interrupted)') in err, err
    return marker[STATUS_KEY]


@pytest.fixture(scope='module')
def unsignalled(long_bag, tmp_path_factory) -> dict:
    """One run without a signal: its output, and how long its writing phase lasts."""
    folder = tmp_path_factory.mktemp('unsignalled')
    out = folder / 'depth'
    proc = _start(long_bag, out)
    began = _wait_for_output(proc, out)
    existed_while_writing = out.exists()
    while not out.exists() and proc.poll() is None:  # until the rename that ends the writing
        time.sleep(0.001)
    seconds = time.monotonic() - began
    _, err = proc.communicate(timeout=120)
    return {'out': out, 'rc': proc.returncode, 'err': err, 'seconds': seconds,
            'existed_while_writing': existed_while_writing}


def test_unsignalled_run_writes_the_whole_bag_under_a_temporary_name(unsignalled):
    assert not unsignalled['existed_while_writing']
    assert _check_output(unsignalled['out'], unsignalled['rc'], unsignalled['err']) == \
        'complete'


# (fraction of the writing phase at which the first signal goes, signal, a second one after s,
# output layout): from the first frames to the closing, and after it.
TRIES = [
    (0.0, signal.SIGTERM, None, 'folder'), (0.4, signal.SIGINT, None, 'file'),
    (0.8, signal.SIGTERM, 0.01, 'folder'), (0.93, signal.SIGINT, 0.05, 'file'),
    (0.97, signal.SIGTERM, 0.03, 'folder'), (1.0, signal.SIGTERM, 0.02, 'file'),
    (1.02, signal.SIGINT, 0.04, 'folder'), (0.6, signal.SIGTERM, 0.015, 'file'),
]


def test_signals_while_writing_or_closing_leave_a_whole_bag_or_none(long_bag, unsignalled,
                                                                    tmp_path):
    duration = unsignalled['seconds']
    seen = []
    for i, (fraction, first, second, layout) in enumerate(TRIES):
        out = tmp_path / (f'try{i}' if layout == 'folder' else f'try{i}.mcap')
        proc = _start(long_bag, out)
        began = _wait_for_output(proc, out)
        time.sleep(max(0.0, began + fraction * duration - time.monotonic()))
        proc.send_signal(first)
        if second is not None:
            time.sleep(second)
            if proc.poll() is None:
                proc.send_signal(first)
        _, err = proc.communicate(timeout=120)
        seen.append(_check_output(out, proc.returncode, err))
    print(f'{duration:.2f} s of writing; outcomes {seen}')
    # The tries cover the run: some interrupted part way, with a valid partial bag.
    assert 'interrupted' in seen, seen


CLOSE_SCRIPT = '''
import signal, sys
import numpy as np
from orstereo_ros.bag.writer import BagWriter

def interrupt(signum, frame):  # a naive handler: every signal raises
    raise KeyboardInterrupt(signum)

signal.signal(signal.SIGTERM, interrupt)
rng = np.random.default_rng(0)
with BagWriter(sys.argv[1], compression='zstd', chunk_size=64 << 20) as writer:
    writer.add_topic('/blob', 'sensor_msgs/msg/Image')
    for i in range(48):  # one 12 MiB chunk, compressed and written when the bag closes
        data = (rng.integers(0, 4, 256 * 1024, dtype=np.uint8) * 60).tobytes()
        writer.write_serialized('/blob', data, 10**18 + i)
    print('closing', flush=True)
print('closed', flush=True)
'''


@pytest.mark.parametrize('second_after', [0.01, 0.025, 0.05])
def test_signals_during_close_are_held_until_the_bag_is_finished(tmp_path, second_after):
    out = tmp_path / 'blob'
    proc = subprocess.Popen([sys.executable, '-c', CLOSE_SCRIPT, str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == 'closing\n'
    proc.send_signal(signal.SIGTERM)
    time.sleep(second_after)
    proc.send_signal(signal.SIGTERM)
    rest, err = proc.communicate(timeout=60)
    # The first signal is delivered once the bag is finished; the script ends there.
    assert rest == '' and 'KeyboardInterrupt' in err, (rest, err)
    meta = BagMetadata.load(out / METADATA_FILE)
    assert meta.message_count == meta.topics[0].message_count == 48
    with BagReader(out) as reader:
        assert reader.damage == []
        assert sum(1 for _ in reader.messages(decode=False)) == 48
    with open(out / 'blob_0.mcap', 'rb') as f:
        assert make_reader(f).get_summary().statistics.message_count == 48
