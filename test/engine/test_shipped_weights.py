"""The shipped weights, through the default engine, on a real pair with ground truth.

Thresholds sit above what docs/MODEL_CARD.md reports for Middlebury 2003 Teddy (quarter
size): default engine 1.19 px, SGBM 1.21 px, the network's own phase 1 2.92 px (EPE, noc).
"""

from pathlib import Path

import numpy as np
import pytest

from orstereo_ros.apps.evaluate import sgbm_range
from orstereo_ros.engine import create_backend
from orstereo_ros.engine.engine import StereoEngine, default_weights_path
from orstereo_ros.evaluation.scenes import load_scene
from orstereo_ros.metrics import disparity_metrics
from orstereo_ros.model.checkpoint import load_checkpoint
from orstereo_ros.model.orstereo import count_parameters

DATA = Path(__file__).resolve().parents[2].parent / 'shared' / 'data'
TEDDY = DATA / 'middlebury2003_quarter' / 'Teddy'
needs_data = pytest.mark.skipif(not TEDDY.is_dir(), reason=f'no shared data at {TEDDY}')


def test_shipped_weights_are_the_small_profile_with_training_metadata():
    model, info = load_checkpoint(default_weights_path())
    assert count_parameters(model) == 500_911
    assert not model.config.nlr_gated and not model.config.nlr_photometric
    assert info['profile'] == 'small' and int(info['step']) > 0
    assert default_weights_path().stat().st_size < 50 * 2**20


@pytest.fixture(scope='module')
def teddy():
    return load_scene(TEDDY)


def _epe(backend, sample) -> float:
    res = backend.infer(sample.left, sample.right)
    assert np.isfinite(res.disparity).all()
    return disparity_metrics(res.disparity, sample.disparity, sample.valid,
                             sample.nonocc)['epe_noc']


@needs_data
def test_default_engine_refines_sgbm_without_losing_its_accuracy(teddy):
    rng = sgbm_range(teddy)
    engine = StereoEngine.from_checkpoint(device='cpu')
    assert engine.config.initializer == 'sgbm'
    engine.configure(max_disparity=rng)
    ours = _epe(engine, teddy)
    sgbm = _epe(create_backend('sgbm', max_disparity=rng), teddy)
    assert ours < 1.35 and ours < sgbm + 0.02  # not worse than the SGBM it refines


@needs_data
def test_network_initializer_alone_finds_most_of_the_disparity(teddy):
    engine = StereoEngine.from_checkpoint(device='cpu')
    engine.configure(initializer='network')
    assert _epe(engine, teddy) < 4.0  # a zero or constant guess is over 15 px off here
