"""Training losses of eq. (3): which terms appear, and the occluded-pixel weight."""

import pytest
import torch

from orstereo_ros.model.orstereo import ORStereoOutput
from orstereo_ros.training.losses import LossWeights, orstereo_loss


def _refine_output(pred: torch.Tensor) -> ORStereoOutput:
    b, _, h, w = pred.shape
    logits = torch.zeros(b, 2, h, w)
    half = torch.nn.functional.avg_pool2d(pred, 2) / 2
    return ORStereoOutput(disparity=pred, occlusion_logits=logits, disparity_rru=pred,
                          d1_iterations=[half], o1_iterations=[torch.zeros(b, 2, h // 2, w // 2)])


def test_occluded_weight_zero_ignores_errors_on_occluded_pixels():
    gt = torch.full((1, 1, 8, 8), 10.0)
    valid = torch.ones_like(gt, dtype=torch.bool)
    occluded = torch.zeros_like(valid)
    occluded[..., :, :4] = True  # the left half, whole 2x2 blocks at level 1 too
    pred = gt.clone()
    pred[..., :, :4] = 30.0  # wrong only where occluded
    _, full = orstereo_loss(_refine_output(pred), gt, valid, occluded)
    _, noc = orstereo_loss(_refine_output(pred), gt, valid, occluded, LossWeights(occluded_d=0.0))
    assert full['d'] > 1.0 and full['d1'] > 1.0
    assert noc['d'] == pytest.approx(0.0) and noc['d1'] == pytest.approx(0.0)
    assert 'd4' not in noc and noc['epe'] == pytest.approx(10.0)  # the log still counts all


def test_occluded_weight_scales_between_the_extremes():
    gt = torch.zeros(1, 1, 8, 8)
    valid = torch.ones_like(gt, dtype=torch.bool)
    occluded = torch.zeros_like(valid)
    occluded[..., :, :4] = True
    pred = torch.full_like(gt, 3.0)  # the same error everywhere
    d = [orstereo_loss(_refine_output(pred), gt, valid, occluded, LossWeights(occluded_d=w))[1]
         ['d'] for w in (0.0, 0.2, 1.0)]
    assert d[0] == pytest.approx(d[1]) == pytest.approx(d[2])  # a mean: the weight cancels


def test_final_l1_is_the_mean_absolute_error_on_the_final_disparity_only():
    gt = torch.zeros(1, 1, 8, 8)
    valid = torch.ones_like(gt, dtype=torch.bool)
    occluded = torch.zeros_like(valid)
    pred = torch.full_like(gt, 0.5)  # a sub-pixel error: smooth-L1 gives 0.5 * 0.5**2
    _, smooth = orstereo_loss(_refine_output(pred), gt, valid, occluded)
    _, l1 = orstereo_loss(_refine_output(pred), gt, valid, occluded, LossWeights(final_l1=True))
    assert smooth['d'] == pytest.approx(2.0 * 0.125)
    assert l1['d'] == pytest.approx(2.0 * 0.5)
    assert l1['d1'] == pytest.approx(smooth['d1'])  # the RRU terms stay smooth-L1


def test_gate_term_is_low_only_when_the_gate_flags_the_wrong_pixels_of_d0():
    gt = torch.zeros(1, 1, 8, 8)
    valid = torch.ones_like(gt, dtype=torch.bool)
    d0 = gt.clone()
    d0[..., :, :2] = 5.0  # D0 is wrong on the two left columns only
    wrong = torch.zeros_like(gt)
    wrong[..., :, :2] = 1.0
    out = _refine_output(gt.clone())
    out.disparity_rru = d0
    terms = {}
    for name, logits in (('right', 20 * (2 * wrong - 1)), ('inverted', 20 * (1 - 2 * wrong))):
        out.nlr_gate_logits = logits
        terms[name] = orstereo_loss(out, gt, valid, torch.zeros_like(valid))[1]['gate']
    assert terms['right'] < 1e-6
    assert terms['inverted'] == pytest.approx(20.0, rel=1e-3)  # weight 1 x 20 nats per pixel
    out.nlr_gate_logits = None
    assert 'gate' not in orstereo_loss(out, gt, valid, torch.zeros_like(valid))[1]


def test_keep_weight_raises_the_cost_of_damaging_pixels_the_estimate_had_right():
    gt = torch.zeros(1, 1, 8, 8)
    valid = torch.ones_like(gt, dtype=torch.bool)
    occluded = torch.zeros_like(valid)
    d0 = gt.clone()
    d0[..., :, :4] = 6.0  # D0 wrong on the left half, right on the right half
    pred = d0.clone()
    pred[..., :, :4] = 0.0  # the NLR fixes the left half ...
    pred[..., :, 4:] = 3.0  # ... and damages the right half by 3 px
    out = _refine_output(pred)
    out.disparity_rru = d0
    d = [orstereo_loss(out, gt, valid, occluded, LossWeights(final_l1=True, keep=k))[1]['d']
         for k in (1.0, 3.0)]
    assert d[0] == pytest.approx(2.0 * 1.5)  # 3 px on half the pixels
    assert d[1] == pytest.approx(2.0 * 3 * 3.0 * 32 / (32 + 3 * 32))  # a weighted mean
    with pytest.raises(ValueError, match='keep'):
        LossWeights(keep=-1.0)


def test_keep_threshold_sets_which_pixels_the_estimate_has_right():
    gt = torch.zeros(1, 1, 8, 8)
    valid = torch.ones_like(gt, dtype=torch.bool)
    occluded = torch.zeros_like(valid)
    d0 = gt.clone()
    d0[..., :, :4] = 1.5  # D0 1.5 px off on the left half: wrong at 1 px, right at 2 px
    pred = torch.full_like(gt, 3.0)  # 3 px off everywhere
    out = _refine_output(pred)
    out.disparity_rru = d0
    d = [orstereo_loss(out, gt, valid, occluded,
                       LossWeights(final_l1=True, keep=3.0, keep_threshold=t))[1]['d']
         for t in (1.0, 2.0)]
    assert d[0] == pytest.approx(2.0 * 3.0)  # a uniform error gives the same weighted mean ...
    assert d[1] == pytest.approx(2.0 * 3.0)
    pred[..., :, 4:] = 0.0  # ... so fix the right half: only the 1.5 px pixels err
    d = [orstereo_loss(out, gt, valid, occluded,
                       LossWeights(final_l1=True, keep=3.0, keep_threshold=t))[1]['d']
         for t in (1.0, 2.0)]
    assert d[0] == pytest.approx(2.0 * 3.0 * 32 / (32 + 3 * 32))  # left half weighs 1
    assert d[1] == pytest.approx(2.0 * 3.0 * 0.5)  # left half weighs 3 like the rest
    with pytest.raises(ValueError, match='keep_threshold'):
        LossWeights(keep_threshold=0.0)


def test_keep_from_start_protects_what_the_start_had_right_in_every_refiner_term():
    gt = torch.zeros(1, 1, 8, 8)
    valid = torch.ones_like(gt, dtype=torch.bool)
    occluded = torch.zeros_like(valid)
    start = gt.clone()
    start[..., :, :4] = 6.0  # the refinement starts wrong on the left half, right on the right
    pred = torch.zeros_like(gt)
    pred[..., :, 4:] = 3.0  # the refiner fixes the left half and damages the right by 3 px
    out = _refine_output(pred)
    out.disparity_rru = torch.zeros_like(gt)  # D0 right everywhere: keep 'rru' sees no harm
    weights = LossWeights(final_l1=True, keep=3.0, keep_from='start')
    plain = orstereo_loss(out, gt, valid, occluded, LossWeights(final_l1=True))[1]
    kept = orstereo_loss(out, gt, valid, occluded, weights, d_start=start)[1]
    assert plain['d'] == pytest.approx(2.0 * 1.5)
    assert kept['d'] == pytest.approx(2.0 * 3 * 3.0 * 32 / (32 + 3 * 32))  # a weighted mean
    # The RRU term (level 1, whole 2x2 blocks on each half) is weighted the same way: the
    # 8 damaged of its 16 pixels make 3 * 8 / (8 + 3 * 8) of the mean, not 8 / 16.
    assert kept['d1'] == pytest.approx(plain['d1'] * 1.5)
    # Without a start (phase 1) nothing is kept; with keep 'rru' nothing is (D0 was right).
    no_start = orstereo_loss(out, gt, valid, occluded, weights)[1]
    assert no_start['d'] == pytest.approx(plain['d']) and no_start['d1'] == pytest.approx(
        plain['d1'])
    rru = orstereo_loss(out, gt, valid, occluded, LossWeights(final_l1=True, keep=3.0),
                        d_start=start)[1]
    assert rru['d'] == pytest.approx(plain['d'])
    with pytest.raises(ValueError, match='keep_from'):
        LossWeights(keep_from='nlr')


def test_without_occlusion_leaves_the_occlusion_head_without_gradient():
    gt = torch.full((1, 1, 8, 8), 10.0)
    valid = torch.ones_like(gt, dtype=torch.bool)
    pred = (gt + 1.0).requires_grad_()
    out = _refine_output(pred)
    out.o1_iterations[0].requires_grad_()
    weights = LossWeights(d=3.0).without_occlusion()
    assert (weights.o, weights.o1, weights.d) == (0.0, 0.0, 3.0)
    loss, terms = orstereo_loss(out, gt, valid, torch.zeros_like(valid), weights)
    loss.backward()
    assert terms['o1'] == 0.0 and terms['d'] > 0
    assert float(out.o1_iterations[0].grad.abs().sum()) == 0.0
    assert float(pred.grad.abs().sum()) > 0
