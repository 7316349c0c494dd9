"""Evaluation CLI on the shared real data with SGBM, side-by-side backends and --scale."""

import json
from pathlib import Path

import numpy as np
import pytest

from orstereo_ros.apps.evaluate import scale_sample, sgbm_range
from orstereo_ros.engine import BACKENDS, StereoResult
from orstereo_ros.engine.sgbm import SgbmEngine
from orstereo_ros.evaluate import main
from orstereo_ros.training.datasets import load_scene

DATA = Path(__file__).resolve().parents[2].parent / 'shared' / 'data'
TEDDY = DATA / 'middlebury2003_quarter' / 'Teddy'
needs_data = pytest.mark.skipif(not TEDDY.is_dir(), reason=f'no shared data at {DATA}')


class _ZeroBackend(SgbmEngine):
    """A stand-in second backend: disparity 0 everywhere."""

    name = 'zero'

    def infer(self, left, right):
        h, w = left.shape[:2]
        return StereoResult(np.zeros((h, w), np.float32), np.zeros((h, w), np.float32))


@needs_data
def test_sgbm_on_teddy_scores_below_two_px_epe_and_writes_every_json_key(tmp_path, capsys):
    out_json = tmp_path / 'r.json'
    assert main([str(TEDDY), '--backend', 'sgbm', '--json', str(out_json), '--out',
                 str(tmp_path / 'png'), '--no-progress']) == 0
    report = json.loads(out_json.read_text())
    teddy = report['backends']['sgbm']['scenes']['middlebury2003_quarter/Teddy']
    for key in ('epe_noc', 'bad1_noc', 'bad2_noc', 'bad3_noc', 'epe_all', 'bad2_all', 'occ_iou',
                'seconds', 'peak_memory_mb'):
        assert key in teddy and key in report['backends']['sgbm']['mean']
    assert 0.5 < teddy['epe_noc'] < 2.0  # measured 1.38 px
    assert teddy['epe_all'] > teddy['epe_noc']
    assert report['scenes'][0]['sgbm_range'] == 64  # 52.75 * 1.1 -> 64
    assert '| middlebury2003_quarter/Teddy | sgbm |' in capsys.readouterr().out
    names = sorted(p.name for p in (tmp_path / 'png' / 'sgbm').iterdir())
    assert names == ['middlebury2003_quarter__Teddy_disparity.png',
                     'middlebury2003_quarter__Teddy_error.png',
                     'middlebury2003_quarter__Teddy_occlusion.png']


@needs_data
def test_two_backends_run_side_by_side_and_each_gets_a_mean(tmp_path, monkeypatch):
    monkeypatch.setitem(BACKENDS, 'zero', _ZeroBackend)
    out_json = tmp_path / 'r.json'
    cones = DATA / 'middlebury2003_quarter' / 'Cones'
    assert main([str(TEDDY), str(cones), '--backend', 'sgbm', 'zero', '--json', str(out_json),
                 '--no-progress']) == 0
    report = json.loads(out_json.read_text())
    assert set(report['backends']) == {'sgbm', 'zero'}
    zero = report['backends']['zero']
    assert len(zero['scenes']) == 2
    assert zero['mean']['bad3_all'] > 90.0 and zero['mean']['epe_noc'] > 20.0
    sgbm = report['backends']['sgbm']
    mean = np.mean([m['epe_noc'] for m in sgbm['scenes'].values()])
    assert sgbm['mean']['epe_noc'] == pytest.approx(mean)


@needs_data
def test_scale_upsamples_images_and_multiplies_disparity():
    sample = load_scene(TEDDY)
    big = scale_sample(sample, 2.0)
    assert big.left.shape == (750, 900, 3) and big.valid.shape == (750, 900)
    assert np.nanmax(big.disparity) == pytest.approx(2 * 52.75)
    assert big.nonocc.mean() == pytest.approx(sample.nonocc.mean(), abs=1e-3)
    assert sgbm_range(big) == 128


def test_missing_input_path_exits_with_status_2_and_names_it(tmp_path, capsys):
    assert main([str(tmp_path / 'nope'), '--no-progress']) == 2
    assert 'dataset path does not exist' in capsys.readouterr().err


class _HalfRefinedBackend(_ZeroBackend):
    """A stand-in backend that says it refined 3 of its 4 phase-2 tiles."""

    name = 'half'

    def infer(self, left, right):
        result = super().infer(left, right)
        result.phase2_tiles = (3, 4)
        return result


@needs_data
def test_the_fraction_of_phase_2_tiles_refined_is_reported_per_backend(tmp_path, monkeypatch,
                                                                       capsys):
    monkeypatch.setitem(BACKENDS, 'half', _HalfRefinedBackend)
    out_json = tmp_path / 'r.json'
    assert main([str(TEDDY), '--backend', 'sgbm', 'half', '--json', str(out_json),
                 '--no-progress']) == 0
    report = json.loads(out_json.read_text())
    assert report['backends']['half']['mean']['tiles_refined'] == 0.75
    assert report['backends']['sgbm']['mean']['tiles_refined'] is None  # no phase 2
    table = capsys.readouterr().out
    assert '| tiles refined |' in table.splitlines()[0]
    assert '| 0.75 |' in table.split('| **mean** | half |')[1].splitlines()[0]
