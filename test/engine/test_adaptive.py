"""Adaptive phase 2: the tile rule on constructed evidence, and the engine refining only the
picked tiles, blended into the upsampled phase 1 without seams."""

import numpy as np
import pytest
import torch

from orstereo_ros.engine.adaptive import confidence_map, select_tiles, tile_scores
from orstereo_ros.engine.engine import EngineConfig, StereoEngine
from orstereo_ros.engine.tiling import TilePlan
from orstereo_ros.synth.render import RenderConfig, render_pair

H, W, PATCH, OVERLAP = 128, 256, 64, 16


@pytest.fixture(scope='module')
def engine():
    """The shipped weights (realistic refinements), phase 1 at half the width; no phase-2
    guard (its 7x7 windows are not local to a tile, and it rejects most of phase 2 here)."""
    cfg = EngineConfig(phase1_width=128, patch_size=PATCH, patch_overlap=OVERLAP,
                       phase1_iterations=2, phase2_iterations=2, patch_batch=4,
                       max_disparity=48, device='cpu', phase2_guard='none')
    return StereoEngine.from_checkpoint(config=cfg)


@pytest.fixture(scope='module')
def pair():
    return render_pair(7, H, W, 40.0, RenderConfig(photometric=None))


@pytest.fixture(scope='module')
def runs(engine, pair):
    """{name: StereoResult} of phase 1 only, all tiles, and adaptive at 0, 0.4 and 1."""
    out = {}
    for name, changes in [('phase1', {'two_phase': False}), ('all', {'phase2_tiles': 'all'}),
                          ('none', {'phase2_fraction': 0.0}), ('some', {'phase2_fraction': 0.4}),
                          ('every', {'phase2_fraction': 1.0})]:
        engine.configure(**{'phase2_tiles': 'adaptive', 'two_phase': True, **changes})
        out[name] = engine.infer(pair.left, pair.right)
    engine.configure(phase2_tiles='adaptive', two_phase=True)
    return out


def test_tiles_phase_1_has_matched_are_picked_and_occluded_or_unmatched_ones_are_not():
    plan = TilePlan(H, W, PATCH, OVERLAP)
    left = torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(0))
    warped = torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(1))  # no match
    occ = torch.zeros(1, 1, H, W)
    update = torch.zeros(1, 1, H, W)
    in_view = torch.ones(1, 1, H, W)
    y, x = plan.origins[7]
    warped[..., y:y + PATCH, x:x + PATCH] = left[..., y:y + PATCH, x:x + PATCH]  # matched
    y, x = plan.origins[3]
    warped[..., y:y + PATCH, x:x + PATCH] = left[..., y:y + PATCH, x:x + PATCH]
    occ[..., y:y + PATCH, x:x + PATCH] = 1.0  # matched, but occluded
    scores = tile_scores(plan, left, warped, in_view, occ, update)
    assert scores.shape == (len(plan),) and int(scores.argmax()) == 7
    assert select_tiles(scores, 1 / len(plan)) == [7]
    assert 3 not in select_tiles(scores, 0.2)
    assert float(confidence_map(left, left, in_view, occ, update).min()) == 0.0  # occluded


def test_the_fraction_is_rounded_up_and_zero_and_one_mean_none_and_all():
    scores = torch.linspace(0.0, 1.0, 40)
    assert select_tiles(scores, 0.0) == []
    assert select_tiles(scores, 1.0) == list(range(40))
    assert select_tiles(scores, 0.3) == list(range(28, 40))  # 0.3 x 40 = 12, not 13
    assert select_tiles(scores, 0.01) == [39]
    assert select_tiles(torch.zeros(4), 0.5) == [0, 1]  # ties: the lower index first


def test_adaptive_refining_no_tile_is_the_upsampled_phase_1_exactly(runs):
    none, phase1 = runs['none'], runs['phase1']
    assert none.phase2_tiles == (0, 15) and phase1.phase2_tiles is None
    for field in ('disparity', 'occlusion', 'confidence'):
        assert np.array_equal(getattr(none, field), getattr(phase1, field)), field


def test_adaptive_refining_every_tile_is_all_tiles_exactly(runs):
    every, full = runs['every'], runs['all']
    assert every.phase2_tiles == full.phase2_tiles == (15, 15)
    for field in ('disparity', 'occlusion', 'confidence'):
        assert np.array_equal(getattr(every, field), getattr(full, field)), field


def _coverage(chosen):
    """(H, W) number of chosen tiles and of all tiles covering each pixel."""
    plan = TilePlan(H, W, PATCH, OVERLAP)
    n_chosen, n_all = np.zeros((H, W), int), np.zeros((H, W), int)
    for i, (y, x) in enumerate(plan.origins):
        n_all[y:y + PATCH, x:x + PATCH] += 1
        if i in chosen:
            n_chosen[y:y + PATCH, x:x + PATCH] += 1
    return n_chosen, n_all


def test_unpicked_tiles_keep_phase_1_and_picked_ones_match_all_tiles(engine, pair, runs):
    some = runs['some']
    assert some.phase2_tiles == (6, 15)  # ceil(0.4 x 15)
    n_chosen, n_all = _coverage(_chosen(engine, pair, 0.4))
    outside, inside = n_chosen == 0, n_chosen == n_all
    assert outside.any() and inside.any()
    assert np.array_equal(some.disparity[outside], runs['phase1'].disparity[outside])
    np.testing.assert_allclose(some.disparity[inside], runs['all'].disparity[inside], atol=1e-4)


def _chosen(engine, pair, fraction):
    """The tiles the engine picks for `pair` (its own phase 1, run_phase1, as _refine_tiled)."""
    from orstereo_ros.engine.engine import upsample_phase1
    from orstereo_ros.model.warp import warp_by_disparity

    lt, rt = (torch.from_numpy(x.astype(np.float32).transpose(2, 0, 1) / 255.0)[None]
              for x in (pair.left, pair.right))
    with torch.inference_mode():
        d1, o1, u1 = engine.run_phase1(lt, rt)
        d, o, u = upsample_phase1(d1, o1, u1, (H, W))
        warped, in_view = warp_by_disparity(rt, d)
        plan = TilePlan(H, W, PATCH, OVERLAP)
        return select_tiles(tile_scores(plan, lt, warped, in_view, o, u), fraction)


def test_a_seam_between_picked_and_unpicked_tiles_is_tapered(engine, pair, runs):
    """Where a picked tile meets the pixels no picked tile covers, the refinement (adaptive -
    phase 1) has faded almost out: pasting the tile in would put all of it there (the
    refinement of all tiles, the 'all' run)."""
    correction = runs['some'].disparity - runs['phase1'].disparity
    pasted = runs['all'].disparity - runs['phase1'].disparity
    n_chosen, n_all = _coverage(_chosen(engine, pair, 0.4))
    band = (n_chosen > 0) & (n_chosen < n_all)  # a picked and an unpicked tile overlap
    outside = n_chosen == 0
    assert band.any() and np.abs(correction[n_chosen == n_all]).max() > 0.1
    # band pixels with an uncovered neighbour: the seam
    near = np.zeros_like(outside)
    near[1:] |= outside[:-1]
    near[:-1] |= outside[1:]
    near[:, 1:] |= outside[:, :-1]
    near[:, :-1] |= outside[:, 1:]
    seam = band & near & (np.abs(pasted) > 0.1)
    assert seam.sum() > 20
    ratio = np.abs(correction[seam]) / np.abs(pasted[seam])
    assert np.median(ratio) < 0.2  # measured 0.03 over 260 seam pixels


def test_the_confidence_recomputed_on_the_refined_tiles_only_is_the_whole_image_one(engine, pair):
    """_confidence with what adaptive phase 2 knows (phase 1's map, the tiles refined) gives
    exactly the map computed over the whole image."""
    lt, rt = (torch.from_numpy(x.astype(np.float32).transpose(2, 0, 1) / 255.0)[None]
              for x in (pair.left, pair.right))
    engine.configure(phase2_tiles='adaptive', phase2_fraction=0.4, phase2_guard='photometric')
    try:
        with torch.inference_mode():
            disp, occ, update, _, tiles, known = engine._infer_parts(lt, rt)
            assert tiles == (6, 15) and known is not None and len(known.boxes) == 6
            fast = engine._confidence(lt, rt, disp, occ, update, known)
            whole = engine._confidence(lt, rt, disp, occ, update)
    finally:
        engine.configure(phase2_guard='none')
    assert float((fast != known.confidence).float().mean()) > 0.1  # phase 2 changed it
    torch.testing.assert_close(fast, whole, atol=0, rtol=0)
