"""make_sample_bag -> process_bag -> outputs checked against the ground truth (no DDS)."""

from __future__ import annotations

import numpy as np
import pytest

from orstereo_ros import make_sample_bag, process_bag
from orstereo_ros.apps.process import (
    DAMAGE_KEY,
    FRAMES_KEY,
    STATUS_KEY,
    OutputState,
    find_stereo_topics,
    output_state,
)
from orstereo_ros.apps.sample import load_ground_truth
from orstereo_ros.bag.reader import BagReader, read_custom_data
from orstereo_ros.bag.writer import BagWriter
from orstereo_ros.errors import BagError

from ..bag.messages import SAMPLES, make_camera_info, make_image

MOTORCYCLE = SAMPLES.parent / 'middlebury2014_Q_motorcycle'


@pytest.fixture(scope='module')
def synthetic_bag(tmp_path_factory):
    bag = tmp_path_factory.mktemp('bags') / 'synthetic'
    assert make_sample_bag.main([str(bag), '--synthetic', '--size', '96x64', '--frames', '3',
                                 '--max-disparity', '16', '--seed', '3']) == 0
    return bag


def _epe(reader: BagReader, gt, topic: str = '/stereo/disparity', offset: float = 0.0):
    from orstereo_ros.ros.pipeline.messages import disparity_image_to_numpy

    out = []
    for m in reader.messages(topic):
        gt_disp, nonocc = gt.for_stamp(m.log_time_ns)
        disp = disparity_image_to_numpy(m.msg) + offset
        ok = np.isfinite(gt_disp) & (nonocc if nonocc is not None else True)
        out.append(float(np.abs(disp - gt_disp)[ok].mean()))
    return out


def test_make_sample_bag_writes_four_stereo_topics_and_ground_truth(synthetic_bag):
    with BagReader(synthetic_bag) as reader:
        counts = {name: t.message_count for name, t in reader.topics.items()}
        first = next(reader.messages('/stereo/left/image_rect'))
    assert counts == {'/stereo/left/image_rect': 3, '/stereo/left/camera_info': 3,
                      '/stereo/right/image_rect': 3, '/stereo/right/camera_info': 3}
    assert (first.msg.width, first.msg.height, first.msg.encoding) == (96, 64, 'rgb8')
    gt = load_ground_truth(synthetic_bag)
    assert gt.disparity.shape == (3, 64, 96) and gt.nonocc.shape == (3, 64, 96)
    assert list(gt.stamps_ns - gt.stamps_ns[0]) == [0, 100_000_000, 200_000_000]
    assert 0 < np.nanmax(gt.disparity) <= 16


def test_process_bag_writes_outputs_that_match_the_ground_truth(synthetic_bag, tmp_path,
                                                                capsys):
    out = tmp_path / 'depth'
    status = process_bag.main(['--backend', 'sgbm',
                               str(synthetic_bag), '-o', str(out), '--max-disparity', '32',
                               '--no-progress'])
    assert status == 0
    assert '3 frames, 0 failures' in capsys.readouterr().out
    with BagReader(out) as reader:
        counts = {name: t.message_count for name, t in reader.topics.items()}
        assert counts['/stereo/disparity'] == counts['/stereo/points2'] == 3
        assert counts['/stereo/occlusion'] == counts['/stereo/left/image_rect'] == 3
        epe = _epe(reader, load_ground_truth(synthetic_bag))
        cloud = next(reader.messages('/stereo/points2')).msg
        occ = next(reader.messages('/stereo/occlusion')).msg
    assert np.mean(epe) < 3.0, epe  # SGBM on rendered 96x64 scenes
    assert (cloud.height, cloud.width, cloud.point_step) == (64, 96, 32)
    assert occ.encoding == 'mono8'


def test_process_bag_disparity_is_the_backend_output_on_the_recorded_pair(synthetic_bag,
                                                                         tmp_path):
    from orstereo_ros.engine import create_backend
    from orstereo_ros.ros.pipeline.image_codec import image_to_rgb
    from orstereo_ros.ros.pipeline.messages import disparity_image_to_numpy

    out = tmp_path / 'depth.mcap'
    assert process_bag.main(['--backend', 'sgbm',
                             str(synthetic_bag), '-o', str(out), '--max-disparity', '32',
                             '--no-progress']) == 0
    with BagReader(out) as reader:
        left = next(reader.messages('/stereo/left/image_rect')).msg
        right = next(reader.messages('/stereo/right/image_rect')).msg
        stored = disparity_image_to_numpy(next(reader.messages('/stereo/disparity')).msg)
    direct = create_backend('sgbm', max_disparity=32).infer(image_to_rgb(left),
                                                           image_to_rgb(right)).disparity
    valid = stored > 0
    assert valid.mean() > 0.5
    np.testing.assert_allclose(stored[valid], direct[valid], rtol=1e-6)


def test_process_bag_reads_a_real_calibrated_pair(tmp_path):
    if not MOTORCYCLE.is_dir():
        pytest.skip(f'{MOTORCYCLE} not present')
    bag = tmp_path / 'moto.mcap'
    assert make_sample_bag.main([str(bag), '--scene', str(MOTORCYCLE), '--frames', '1',
                                 '--scale', '0.5']) == 0
    out = tmp_path / 'moto_depth.mcap'
    assert process_bag.main(['--backend', 'sgbm', str(bag), '-o', str(out), '--max-disparity', '48',
                             '--no-progress', '--inputs-copied', 'none']) == 0
    with BagReader(out) as reader:
        assert sorted(reader.topics) == ['/stereo/confidence', '/stereo/depth/camera_info',
                                         '/stereo/depth/image_rect', '/stereo/disparity',
                                         '/stereo/occlusion', '/stereo/points2']
        disp_msg = next(reader.messages('/stereo/disparity')).msg
        # doffs = cx_r - cx_l = 32.778 px at full size; DisparityImage stores d - (cx_l - cx_r)
        assert disp_msg.t == pytest.approx(0.193001, rel=1e-6)
        epe = _epe(reader, load_ground_truth(bag), offset=-32.778 / 2)
    assert epe[0] < 4.0, epe


def test_process_bag_processes_a_folder_of_bags(synthetic_bag, tmp_path, capsys):
    folder = tmp_path / 'flights'
    for name in ('a', 'b'):
        make_sample_bag.main([str(folder / name), '--synthetic', '--size', '64x48',
                              '--frames', '2', '--max-disparity', '8', '--seed', '1'])
    assert process_bag.main(['--backend', 'sgbm',
                             str(folder), '-o', str(tmp_path / 'out'), '--no-progress',
                             '--max-disparity', '16']) == 0
    text = capsys.readouterr().out
    assert 'total: 2/2 bags, 4 frames, 0 failures' in text
    assert sorted(p.name for p in (tmp_path / 'out').iterdir()) == [
        'a_depth', 'a_depth.commit.json', 'b_depth', 'b_depth.commit.json']  # marker beside


def test_process_bag_on_a_truncated_bag_processes_what_is_readable_and_fails(
        synthetic_bag, tmp_path, capsys):
    src = tmp_path / 'cut.mcap'
    data = (synthetic_bag / 'synthetic_0.mcap').read_bytes()
    cut = tmp_path / 'whole.mcap'
    cut.write_bytes(data)
    # Rewrite uncompressed with one frame per chunk, then cut in the third frame.
    with BagReader(cut) as reader, BagWriter(src, chunk_size=20_000) as writer:
        for m in reader.messages():
            writer.write(m.topic, m.msg)
    size = src.stat().st_size
    src.write_bytes(src.read_bytes()[:int(size * 0.8)])
    out = tmp_path / 'cut_depth.mcap'
    status = process_bag.main(['--backend', 'sgbm', str(src), '-o', str(out), '--no-progress',
                               '--max-disparity', '32'])
    err = capsys.readouterr().err
    assert status == 1
    assert 'cut.mcap: truncated' in err and 'at byte offset' in err
    with BagReader(out) as reader:  # a valid, finished bag
        frames = reader.topics['/stereo/disparity'].message_count
    assert frames == 2
    # ... that says its input was damaged, so that a rerun does not take it for complete.
    marker = read_custom_data(out)
    assert marker[STATUS_KEY] == 'input_damaged' and marker[FRAMES_KEY] == '2'
    assert 'truncated' in marker[DAMAGE_KEY] and 'byte offset' in marker[DAMAGE_KEY]
    assert output_state(out) is OutputState.INCOMPLETE


def test_process_bag_counts_left_images_without_a_right_partner(tmp_path, capsys):
    bag = tmp_path / 'odd.mcap'
    with BagWriter(bag) as writer:
        for i in range(3):
            t = 10**18 + i * 10**8
            writer.write('/cam/left/image_rect', make_image(t, 16, 24, seed=i))
            writer.write('/cam/left/camera_info', make_camera_info(t, 16, 24))
            writer.write('/cam/right/camera_info', make_camera_info(t, 16, 24, tx=-10.0))
            if i != 1:
                writer.write('/cam/right/image_rect', make_image(t, 16, 24, seed=9 + i))
    status = process_bag.main(['--backend', 'sgbm',
                               str(bag), '-o', str(tmp_path / 'o.mcap'), '--no-progress',
                               '--max-disparity', '16'])
    captured = capsys.readouterr()
    assert status == 1
    assert '2 frames, 1 failures' in captured.out
    assert '1 left images had no partner with a matching stamp (first at 1000000000100000000' \
        in captured.err


@pytest.mark.skipif(not SAMPLES.is_dir(), reason=f'no rosbag2 samples at {SAMPLES}')
def test_stereo_topics_are_found_by_name_or_explained():
    with BagReader(SAMPLES / 'talker') as reader:
        with pytest.raises(BagError, match=r'no stereo pair found in .*Image topics are \[\]'):
            find_stereo_topics(reader.topics, source='talker')
