"""The photometric phase-2 guard (engine.guard): phase 2 is kept only where it reconstructs the
left image better than the upsampled phase 1, on its own and inside the engine with the
shipped weights."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from orstereo_ros.apps.evaluate import harm, sgbm_range
from orstereo_ros.engine.config import EngineConfig
from orstereo_ros.engine.engine import StereoEngine, default_weights_path
from orstereo_ros.engine.guard import blend, guard_weight
from orstereo_ros.engine.result import to_rgb_float
from orstereo_ros.evaluation.scenes import StereoSample
from orstereo_ros.synth.render import RenderConfig, render_pair

MARGIN = EngineConfig().phase2_guard_margin  # the defaults
CHANGE = EngineConfig().phase2_guard_change


def _image(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(to_rgb_float(a).transpose(2, 0, 1)))[None]


def _map(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a, np.float32))[None, None]


@pytest.fixture(scope='module')
def rendered():
    """A clean textured 128x192 pair with exact GT, as tensors, and its visible-region box."""
    pair = render_pair(0, 128, 192, 24.0, RenderConfig(photometric=None))
    box = (slice(40, 88), slice(80, 140))  # interior, away from the out-of-view band
    return _image(pair.left), _image(pair.right), _map(pair.disp_left), pair, box


def _occ(pair) -> torch.Tensor:
    return _map(pair.occlusion.astype(np.float32))


def test_a_wrong_refinement_of_an_exact_start_is_dropped(rendered):
    left, right, gt, pair, (ys, xs) = rendered
    wrong = gt.clone()
    wrong[..., ys, xs] += 3.0
    weight = guard_weight(left, right, gt, wrong, MARGIN, _occ(pair))
    out = blend(weight, gt, wrong)
    visible = ~pair.occlusion[ys, xs]
    err = (out - gt)[0, 0, ys, xs].abs().numpy()[visible]
    assert visible.mean() > 0.5
    # 3 px everywhere with the guard off; kept at a few pixels on the box's edge, by occlusion
    assert (err > 0).mean() < 0.005 and err.mean() < 0.02
    # the untouched pixels stay exactly the start (both inputs agree there)
    rest = torch.ones_like(gt, dtype=torch.bool)
    rest[..., ys, xs] = False
    assert torch.equal(out[rest], gt[rest])


def test_a_refinement_that_fixes_a_perturbed_start_is_taken(rendered):
    left, right, gt, pair, (ys, xs) = rendered
    start = gt.clone()
    start[..., ys, xs] += 3.0
    weight = guard_weight(left, right, start, gt, MARGIN, _occ(pair), change_scale=CHANGE)
    out = blend(weight, start, gt)
    visible = ~pair.occlusion[ys, xs]
    w = weight[0, 0, ys, xs].numpy()[visible]
    err = (out - gt)[0, 0, ys, xs].abs().numpy()[visible]
    assert (w == 1.0).mean() > 0.95
    assert err.mean() < 0.1  # 3 px in the start


def test_where_the_images_cannot_tell_or_the_match_leaves_the_view_phase_1_is_kept(rendered):
    left, right, gt, _, _ = rendered
    flat = torch.full_like(left, 0.5)
    moved = gt + 2.0
    assert torch.equal(guard_weight(flat, flat, gt, moved, MARGIN), torch.zeros_like(gt))
    # matches pushed out of the right image: no evidence, weight exactly 0 there
    start = gt + 3.0
    start[..., :, 100:] = gt[..., :, 100:]
    out_of_view = gt.clone()
    out_of_view[..., :, :60] = 500.0
    weight = guard_weight(left, right, start, out_of_view, MARGIN)
    assert float(weight[..., :, :60].max()) == 0.0
    # a margin larger than any error difference keeps phase 1 everywhere
    assert float(guard_weight(left, right, start, gt, 1.0).max()) == 0.0


def test_a_larger_change_needs_more_evidence():
    """A texture periodic along the rows (period 16 px), true disparity 2, phase 1 at 2.5:
    the exact correction (0.5 px) and the false match one period away (16.5 px) reconstruct
    the left image equally well. A constant margin takes both; the margin that grows with the
    change takes the correction only."""
    h, w, period = 64, 160, 16.0
    y = torch.arange(h, dtype=torch.float32).view(1, 1, h, 1)

    def texture(x: torch.Tensor) -> torch.Tensor:
        rows = 0.8 + 0.2 * torch.sin(2 * np.pi * y / 23)
        return (0.5 + 0.3 * torch.sin(2 * np.pi * x / period) * rows).expand(1, 3, h, w)

    x = torch.arange(w, dtype=torch.float32).view(1, 1, 1, w)
    left, right = texture(x), texture(x + 2.0)
    start = torch.full((1, 1, h, w), 2.5)
    inner = (..., slice(10, -10), slice(40, -40))  # matches inside the view, whole windows
    for refined, taken in ((2.0, True), (2.0 + period, False)):
        refined = torch.full_like(start, refined)
        constant = guard_weight(left, right, start, refined, MARGIN)
        growing = guard_weight(left, right, start, refined, MARGIN, change_scale=CHANGE)
        assert float(constant[inner].min()) == 1.0
        if taken:
            assert float(growing[inner].min()) == 1.0
        else:
            assert float(growing[inner].mean()) < 0.05


# The shipped weights on a rendered pair that phase 2 harms without the guard ------------

H, W = 192, 320
SETTINGS = dict(phase1_width=160, patch_size=160, patch_overlap=32, phase2_tiles='all',
                device='cpu')  # 6 tiles of 160, phase 1 at half width
SEED = 0  # of 12 seeds, the one phase 2 harms most without the guard


@pytest.fixture(scope='module')
def shipped():
    if not default_weights_path().is_file():
        pytest.skip('no shipped weights')
    torch.manual_seed(0)
    return StereoEngine.from_checkpoint(**SETTINGS)


@pytest.fixture(scope='module')
def harm_pair():
    pair = render_pair(SEED, H, W, W / 6, RenderConfig())
    sample = StereoSample(pair.left, pair.right, pair.disp_left, pair.valid, ~pair.occlusion,
                          'rendered', Path('rendered'), 'synth')
    return pair, sample


def _parts(engine: StereoEngine, pair, **changes):
    """Disparity and last RRU update (H, W) of the engine's two-phase procedure."""
    engine.configure(**changes)
    host = to_rgb_float(pair.left), to_rgb_float(pair.right)  # as infer() passes them
    lt, rt = _image(pair.left), _image(pair.right)
    disp, _, update, _, _ = engine.infer_parts(lt, rt, host)
    return disp[0, 0].numpy(), update[0, 0].numpy()


def test_with_the_guard_two_phase_does_no_harm_where_phase_1_is_right(shipped, harm_pair):
    pair, sample = harm_pair
    p1, u1 = _parts(shipped, pair, two_phase=False, max_disparity=sgbm_range(sample))
    off, u_off = _parts(shipped, pair, two_phase=True, phase2_guard='none')
    on, u_on = _parts(shipped, pair, phase2_guard='photometric')
    harm_off, n = harm(off, p1, sample)
    harm_on, n_on = harm(on, p1, sample)
    assert n == n_on > 0.2 * H * W
    assert harm_off > 0.05 and harm_on <= 0.05  # measured 0.271 and 0.009
    epe = {k: float(np.abs(d - pair.disp_left)[sample.nonocc].mean())
           for k, d in (('p1', p1), ('off', off), ('on', on))}
    assert epe['on'] <= epe['p1'] + 0.01
    # the last update follows the disparity's selection: phase 1's where the disparity is
    # phase 1's, phase 2's where it is phase 2's
    kept = (on == p1) & (off != p1)
    taken = (on == off) & (off != p1)
    assert kept.any() and taken.any()
    np.testing.assert_array_equal(u_on[kept], u1[kept])
    np.testing.assert_array_equal(u_on[taken], u_off[taken])


def test_the_guard_on_regions_is_the_whole_image_guard_there(rendered):
    left, right, gt, pair, _ = rendered
    torch.manual_seed(0)
    start = gt + torch.randn_like(gt)
    refined = gt + 0.3 * torch.randn_like(gt)
    refined[..., :, :30] -= 40.0  # negative disparities: matches to the right
    occ = _occ(pair)
    whole = guard_weight(left, right, start, refined, MARGIN, occ, change_scale=CHANGE)
    boxes = [(0, 64, 0, 96), (40, 128, 100, 192), (10, 50, 60, 130)]
    part = guard_weight(left, right, start, refined, MARGIN, occ, boxes=boxes,
                        change_scale=CHANGE)
    inside = torch.zeros_like(gt, dtype=torch.bool)
    for y0, y1, x0, x1 in boxes:
        inside[..., y0:y1, x0:x1] = True
    assert float(whole[inside].std()) > 0.1  # both choices occur
    # exactly: the row warp samples in the image's own column frame
    torch.testing.assert_close(part[inside], whole[inside], atol=0, rtol=0)
    assert float(part[~inside].abs().max()) == 0.0
