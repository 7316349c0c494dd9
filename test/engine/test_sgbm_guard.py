"""The photometric SGBM guard (sgbm_guard): with initializer sgbm, the refinement is kept only
where it explains the pair better than SGBM's disparity, or where SGBM found no match; on its
own and inside the engine with the shipped weights."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from orstereo_ros.apps.evaluate import harm, sgbm_range
from orstereo_ros.engine.engine import StereoEngine, default_weights_path
from orstereo_ros.engine.guard import guard_sgbm
from orstereo_ros.engine.result import to_rgb_float
from orstereo_ros.engine.sgbm import SgbmBackend, SgbmConfig
from orstereo_ros.evaluation.scenes import StereoSample
from orstereo_ros.model.warp import warp_by_disparity
from orstereo_ros.synth.render import RenderConfig, render_pair

MARGIN = 0.005


def _image(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(to_rgb_float(a).transpose(2, 0, 1)))[None]


def _map(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a, np.float32))[None, None]


def test_sgbm_is_kept_where_the_refinement_is_wrong_and_replaced_where_it_has_no_match():
    pair = render_pair(0, 128, 192, 24.0, RenderConfig(photometric=None))
    left, right, gt = _image(pair.left), _image(pair.right), _map(pair.disp_left)
    no_match = torch.zeros_like(gt)
    no_match[..., 20:40, 100:150] = 1.0  # SGBM's left-right check failed here
    start = gt.clone()
    start[..., 20:40, 100:150] = 0.0  # its fill there is a guess
    refined = gt.clone()
    refined[..., 60:100, 80:140] += 3.0  # the refinement drifts where SGBM is right
    update = torch.full_like(gt, 0.25)
    warped, in_view = warp_by_disparity(right, start)
    d, u = guard_sgbm(left, right, start, no_match, refined, update, MARGIN, warped, in_view)
    # where SGBM has no match: the refinement, exactly, with its update
    assert torch.equal(d[..., 20:40, 100:150], refined[..., 20:40, 100:150])
    assert torch.equal(u[..., 20:40, 100:150], update[..., 20:40, 100:150])
    # where the refinement drifted: SGBM's disparity on nearly every visible pixel, no update
    visible = ~pair.occlusion[60:100, 80:140]
    kept = ((d - gt)[0, 0, 60:100, 80:140].abs().numpy() == 0) & visible
    assert visible.mean() > 0.5 and kept.sum() > 0.99 * visible.sum()
    assert float(u[0, 0, 60:100, 80:140].numpy()[kept].max()) == 0.0
    # where both agree, the output is that value
    assert torch.equal(d[..., 100:, :60], gt[..., 100:, :60])


# The shipped weights on rendered pairs: the refinement of SGBM, guarded and not -----------

H, W = 192, 320


@pytest.fixture(scope='module')
def shipped():
    if not default_weights_path().is_file():
        pytest.skip('no shipped weights')
    return StereoEngine.from_checkpoint(device='cpu')


def _sample(seed: int) -> StereoSample:
    pair = render_pair(seed, H, W, W / 6, RenderConfig())
    return StereoSample(pair.left, pair.right, pair.disp_left, pair.valid, ~pair.occlusion,
                        'rendered', Path('rendered'), 'synth')


def test_with_the_guard_the_refinement_does_no_harm_where_sgbm_has_a_match(shipped):
    harms, epes = [], []
    for seed in range(3):
        sample = _sample(seed)
        rng = sgbm_range(sample)
        sgbm = SgbmBackend(SgbmConfig(max_disparity=int(np.ceil(rng / 16)) * 16,
                                      strict_uniqueness_ratio=0)).infer(sample.left,
                                                                        sample.right)
        # harm is measured where SGBM measured (its left-right check passed)
        matched = dataclasses.replace(sample, nonocc=sample.nonocc & (sgbm.occlusion == 0))
        out = {}
        for guard in ('none', 'photometric'):
            shipped.configure(max_disparity=rng, sgbm_guard=guard)
            out[guard] = shipped.infer(sample.left, sample.right).disparity
        harms.append({g: harm(d, sgbm.disparity, matched)[0] for g, d in out.items()})
        epes.append({g: float(np.abs(d - sample.disparity)[sample.nonocc].mean())
                     for g, d in [('sgbm', sgbm.disparity), *out.items()]})
    shipped.configure(sgbm_guard='photometric')
    for h in harms:
        # measured with the shipped weights: 0.005, 0.030, -0.003 (0.80, 0.34, 0.12 without)
        assert h['photometric'] <= 0.05 and h['photometric'] < h['none'], harms
    # where SGBM has no match the refinement stands: better than SGBM on the whole
    # (measured 3.53 against 3.98 px)
    assert np.mean([e['photometric'] for e in epes]) < 0.95 * np.mean([e['sgbm'] for e in epes])
