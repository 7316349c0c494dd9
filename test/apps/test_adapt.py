"""`python -m orstereo_ros.adapt` end to end, on a real scene in every folder layout it
reads (ground truth beside the images is never read) and on a recorded bag: the guard
rejects a ruined result and writes nothing, a passing result carries its provenance, an
interrupted adaptation resumes."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from orstereo_ros.apps.adapt import collect_inputs, load_frames, main
from orstereo_ros.evaluation.scenes import read_rgb
from orstereo_ros.model.checkpoint import read_checkpoint

# Tiny, fast runs: one rendered validation pair, one rendered training pair, small crops.
FAST = ['--validation-pairs', '1', '--rendered-pool', '1', '--crop', '64', '96',
        '--batch-size', '1', '--minutes', '0', '--threads', '2']


@pytest.fixture(scope='module')
def pair(repo_root):
    """A 128 x 192 crop of Middlebury 2003 Teddy (quarter size), uint8 RGB."""
    path = repo_root.parent / 'shared' / 'data' / 'middlebury2003_quarter' / 'Teddy'
    if not path.is_dir():
        pytest.skip('shared data not found')
    return tuple(np.ascontiguousarray(read_rgb(path / f)[150:278, 180:372])
                 for f in ('im2.png', 'im6.png'))


def write(path, rgb):
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), rgb[..., ::-1])


def test_every_layout_is_read_and_its_ground_truth_never(tmp_path, pair):
    left, right = pair
    garbage = b'not a disparity file'
    write(tmp_path / 'mb' / 'im0.png', left)
    write(tmp_path / 'mb' / 'im1.png', right)
    (tmp_path / 'mb' / 'disp0GT.pfm').write_bytes(garbage)
    write(tmp_path / 'plain' / 'left.png', left)
    write(tmp_path / 'plain' / 'right.png', right)
    write(tmp_path / 'kitti' / 'image_2' / '000001_10.png', left)
    write(tmp_path / 'kitti' / 'image_3' / '000001_10.png', right)
    (tmp_path / 'kitti' / 'disp_occ_0').mkdir()
    (tmp_path / 'kitti' / 'disp_occ_0' / '000001_10.png').write_bytes(garbage)
    bags, scenes = collect_inputs([str(tmp_path / n) for n in ('mb', 'plain', 'kitti')])
    assert bags == []
    frames = load_frames(bags, scenes, 4, 64)
    names = [name for name, _, _ in frames]
    assert names[0] == f'{tmp_path.name}/mb' and names[1:] == ['plain', 'kitti/000001_10']
    for _, a, b in frames:
        assert np.array_equal(a, left) and np.array_equal(b, right)


def test_a_bag_input_gives_frames_sampled_across_it(tmp_path):
    from test.apps.test_flight_frames import pixels, write_bag

    bag = write_bag(tmp_path / 'flight.mcap', 10)
    bags, scenes = collect_inputs([str(tmp_path)])
    assert bags == [bag] and scenes == []
    frames = load_frames(bags, scenes, 3, 64)
    assert [int(left[0, 0, 0]) for _, left, _ in frames] == [0, 5, 9]
    assert np.array_equal(frames[1][2], pixels(5, 'right'))


def test_a_ruined_result_is_rejected_and_nothing_is_written(tmp_path, pair, capsys):
    write(tmp_path / 'scene' / 'left.png', pair[0])
    write(tmp_path / 'scene' / 'right.png', pair[1])
    out = tmp_path / 'adapted.safetensors'
    status = main([str(tmp_path / 'scene'), '--out', str(out), '--max-steps', '2',
                   '--lr', '10', *FAST])
    err = capsys.readouterr().err
    assert status == 1 and not out.exists()
    assert 'REJECTED' in err and 'rendered-full-epe' in err
    assert (tmp_path / 'adapted.safetensors.adapt' / 'last.safetensors').is_file()


def test_a_passing_result_carries_its_provenance_and_resumes(tmp_path, pair, capsys):
    write(tmp_path / 'scene' / 'left.png', pair[0])
    write(tmp_path / 'scene' / 'right.png', pair[1])
    out = tmp_path / 'adapted.safetensors'
    args = [str(tmp_path / 'scene'), '--out', str(out), '--lr', '1e-9',
            '--loss-weight', 'proxy=0.5', *FAST]
    assert main([*args, '--max-steps', '1']) == 0
    _, _, info = read_checkpoint(out)
    adapted = info['adapted']
    assert adapted['on'] == ['scene'] and adapted['steps'] == adapted['steps_trained'] == 1
    assert adapted['held_out'] == ['scene (rows 102-128)'] and adapted['held_out_kind'] == 'bands'
    assert set(adapted['start_scores']) == {'rendered-full-epe', 'rendered-refine-epe',
                                            'held-out-photometric-pipeline',
                                            'held-out-photometric-network',
                                            'held-out-proxy-network'}
    assert adapted['start_scores']['held-out-proxy-network'] > 0
    assert adapted['config']['weights']['proxy'] == 0.5
    assert info['step'] > 0  # the start's own training record is kept
    # an existing --out needs --overwrite
    assert main([*args, '--max-steps', '2']) == 2
    capsys.readouterr()
    # a second run in the same state resumes at step 1 and goes on to step 2
    assert main([*args, '--max-steps', '2', '--overwrite']) == 0
    assert 'resuming at step 1' in capsys.readouterr().out
    again = read_checkpoint(out)[2]['adapted']
    assert again['steps_trained'] == 2 and again['steps'] in (1, 2)
    assert [s['step'] for s in again['scored']] == [1, 2]
    rows = (tmp_path / 'adapted.safetensors.adapt' / 'log.csv').read_text().splitlines()
    assert [r.split(',')[0] for r in rows] == ['step', '1', '2']
    progress = json.loads((tmp_path / 'adapted.safetensors.adapt' / 'progress.json')
                          .read_text())
    assert progress['step'] == 2
    # other settings do not resume that state
    assert main([*args, '--max-steps', '3', '--overwrite', '--lr', '1e-8']) == 2
    assert 'other inputs, settings or start weights' in capsys.readouterr().err


@pytest.mark.parametrize('change, message', [
    ('proxy', 'expected NAME=VALUE'), ('nonsense=1', 'expected NAME=VALUE'),
    ('proxy=a lot', 'is not a number'), ('smoothness=-1', 'must be >= 0')])
def test_a_bad_loss_weight_is_a_clear_error(tmp_path, pair, capsys, change, message):
    write(tmp_path / 'scene' / 'left.png', pair[0])
    write(tmp_path / 'scene' / 'right.png', pair[1])
    out = tmp_path / 'adapted.safetensors'
    assert main([str(tmp_path / 'scene'), '--out', str(out), '--max-steps', '1',
                 '--loss-weight', change, *FAST]) == 2
    assert message in capsys.readouterr().err and not out.exists()


def test_base_only_adaptation_leaves_the_refinement_untouched(tmp_path, pair):
    from orstereo_ros.engine.engine import default_weights_path
    from orstereo_ros.model.checkpoint import load_checkpoint

    write(tmp_path / 'scene' / 'left.png', pair[0])
    write(tmp_path / 'scene' / 'right.png', pair[1])
    out = tmp_path / 'adapted.safetensors'
    main([str(tmp_path / 'scene'), '--out', str(out), '--max-steps', '2', '--lr', '1e-3',
          '--mix', '1', '1', '1', '1', '--trains', 'base', *FAST])
    start = dict(load_checkpoint(default_weights_path())[0].named_parameters())
    after = dict(load_checkpoint(tmp_path / 'adapted.safetensors.adapt' / 'last.safetensors')[0]
                 .named_parameters())
    changed = {name.split('.')[0] for name, p in after.items()
               if not bool((p == start[name]).all())}
    assert changed and changed <= {'bde', 'bme'}


def test_the_moving_average_is_what_is_scored_and_it_resumes(tmp_path, pair):
    """With --average-decay the guard scores and adapt writes the moving average of the
    weights: after a resume at step 1, step 2's average is decay x step 1 + (1 - decay) x
    step 2 (the pipeline's labels, on this run)."""
    write(tmp_path / 'scene' / 'left.png', pair[0])
    write(tmp_path / 'scene' / 'right.png', pair[1])
    out = tmp_path / 'adapted.safetensors'
    state = tmp_path / 'adapted.safetensors.adapt'
    args = [str(tmp_path / 'scene'), '--out', str(out), '--lr', '1e-3', '--tolerance', '0.9',
            '--average-decay', '0.75', '--labels', 'pipeline', *FAST]
    assert main([*args, '--max-steps', '1']) == 0
    step1 = read_checkpoint(state / 'last.safetensors')[1]
    assert all(torch.equal(step1[k], v)  # the first average is the first step
               for k, v in read_checkpoint(state / 'average.safetensors')[1].items())
    assert main([*args, '--max-steps', '2', '--overwrite']) == 0
    step2 = read_checkpoint(state / 'last.safetensors')[1]
    average = read_checkpoint(state / 'average.safetensors')[1]
    moved = [k for k in step2 if not torch.equal(step1[k], step2[k])]
    assert moved and all(k.startswith(('bde.', 'bme.')) for k in moved)
    for k in moved:
        torch.testing.assert_close(average[k], 0.75 * step1[k] + 0.25 * step2[k])
    info = read_checkpoint(out)[2]['adapted']
    assert info['config']['average_decay'] == 0.75 and info['config']['labels'] == 'pipeline'
    written = read_checkpoint(out)[1]
    chosen = average if info['steps'] == 2 else step1
    assert all(torch.equal(written[k], chosen[k]) for k in moved)
