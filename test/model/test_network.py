"""ORStereo network: shapes and units per level, warping, eq. (1)/(2), NLR invariance."""

import numpy as np
import pytest
import torch

from orstereo_ros.errors import InputError
from orstereo_ros.model.config import MODEL_PROFILES, ModelConfig
from orstereo_ros.model.correlation import correlation_1d
from orstereo_ros.model.orstereo import build_model, count_parameters
from orstereo_ros.model.refinement import NormalizedLocalRefinement, shifted_cost
from orstereo_ros.model.update import (
    apply_disparity_residual,
    apply_occlusion_residual,
    convex_upsample,
    convex_upsample_x2,
)
from orstereo_ros.model.warp import downsample_disparity_gt, resize_disparity, warp_by_disparity
from orstereo_ros.synth.render import RenderConfig, render_pair


@pytest.fixture(scope='module')
def model():
    torch.manual_seed(0)
    return build_model('small').eval()


def test_feature_pyramid_has_five_levels_at_halving_sizes(model):
    feats = model.fe(torch.rand(1, 3, 64, 96))
    assert [tuple(f.shape[-2:]) for f in feats] == [(64, 96), (32, 48), (16, 24), (8, 12), (4, 6)]
    assert [f.shape[1] for f in feats] == list(model.config.fe_channels)


def test_forward_returns_every_level_in_its_own_units(model):
    with torch.no_grad():
        out = model(torch.rand(2, 3, 64, 96), torch.rand(2, 3, 64, 96), iters=3)
    assert out.disparity.shape == (2, 1, 64, 96)
    assert out.occlusion_logits.shape == (2, 2, 64, 96)
    assert out.d4.shape == (2, 1, 4, 6) and out.o4.shape == (2, 2, 4, 6)
    assert len(out.d1_iterations) == 3 and out.d1_iterations[0].shape == (2, 1, 32, 48)
    # soft-argmin over 256/16 candidates: level-4 pixels in [0, 15]
    assert float(out.d4.min()) >= 0.0 and float(out.d4.max()) <= 15.0
    p = out.occlusion_prob
    assert float(p.min()) >= 0.0 and float(p.max()) <= 1.0


def test_forward_rejects_sizes_that_are_not_multiples_of_32(model):
    with pytest.raises(InputError, match='multiple of 32'):
        model(torch.rand(1, 3, 60, 96), torch.rand(1, 3, 60, 96))
    with pytest.raises(InputError, match='one shape'):
        model(torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 128))


def test_profiles_report_parameter_counts():
    counts = {name: count_parameters(build_model(name)) for name in MODEL_PROFILES}
    assert 300_000 < counts['small'] < 1_000_000
    assert counts['base'] > 2 * counts['small']


def test_disparity_units_scale_with_level():
    d = torch.full((1, 1, 8, 8), 12.0)
    assert torch.allclose(resize_disparity(d, (16, 16)), torch.full((1, 1, 16, 16), 24.0))
    gt = torch.full((1, 1, 32, 32), 32.0)
    d4, v4 = downsample_disparity_gt(gt, torch.ones_like(gt, dtype=torch.bool), 16)
    assert d4.shape == (1, 1, 2, 2) and torch.allclose(d4, torch.full_like(d4, 2.0))
    assert bool(v4.all())


def test_warping_right_by_true_disparity_reproduces_left_in_visible_pixels():
    cfg = RenderConfig(photometric=None)
    pair = render_pair(3, 96, 128, 40.0, cfg)
    right = torch.from_numpy(pair.right.transpose(2, 0, 1)).float()[None]
    disp = torch.from_numpy(pair.disp_left)[None, None]
    warped, valid = warp_by_disparity(right, disp)
    visible = (~torch.from_numpy(pair.occlusion))[None, None] & (valid > 0)
    left = torch.from_numpy(pair.left.transpose(2, 0, 1)).float()[None]
    err = (warped - left).abs().mean(1, keepdim=True)[visible]
    assert visible.float().mean() > 0.6
    assert float(err.mean()) < 3.0  # grey levels
    # and the warp is not trivially right: zero disparity is far worse where d is large
    zero = (right - left).abs().mean(1, keepdim=True)[visible]
    assert float(zero.mean()) > 3 * float(err.mean())


def test_warp_marks_samples_outside_the_image_invalid():
    x = torch.arange(8.0).view(1, 1, 1, 8)
    warped, valid = warp_by_disparity(x, torch.full((1, 1, 1, 8), 2.0))
    assert valid[0, 0, 0].tolist() == [0, 0, 1, 1, 1, 1, 1, 1]
    np.testing.assert_allclose(warped[0, 0, 0, 2:].numpy(), [0, 1, 2, 3, 4, 5], atol=1e-5)


def test_equation_1_moves_occlusion_logits_in_opposite_directions():
    occ = torch.tensor([[[[0.5]], [[-1.0]]]])  # (1, 2, 1, 1)
    r_o = torch.tensor([[[[0.25]]]])
    new = apply_occlusion_residual(occ, r_o)
    # V(O, j) - (-1)^j R_O: channel 0 minus, channel 1 plus
    assert new[0, :, 0, 0].tolist() == [0.25, -0.75]


def test_equation_2_adds_the_disparity_residual():
    d = torch.tensor([1.0, 2.0])
    assert apply_disparity_residual(d, torch.tensor([0.5, -1.0])).tolist() == [1.5, 1.0]


def test_correlation_peaks_at_the_true_shift():
    torch.manual_seed(1)
    right = torch.randn(1, 8, 4, 32)
    left = torch.roll(right, shifts=3, dims=-1)  # left(x) = right(x - 3)
    corr = correlation_1d(left, right, radius=4)  # warped = right (zero estimate)
    taps = corr[..., 8:24].mean(dim=(0, 2, 3))
    assert int(taps.argmax()) - 4 == 3


def test_nlr_cost_peaks_at_the_correction_to_d0():
    torch.manual_seed(2)
    left = torch.randn(1, 8, 4, 32)
    for correction in (-2, 1, 3):
        # The right image warped by D0 = true disparity - correction: warped(x) = left(x + c).
        warped = torch.roll(left, shifts=-correction, dims=-1)
        cost = shifted_cost(left, warped, radius=3)
        assert cost.shape == (1, 7, 4, 32)
        taps = cost[..., 8:24].mean(dim=(0, 2, 3))
        assert int(taps.argmax()) - 3 == correction


def test_nlr_with_a_cost_window_runs_in_the_model_and_starts_as_the_identity():
    with pytest.raises(ValueError, match='needs nlr_photometric'):
        ModelConfig(nlr_cost_radius=2)
    model = build_model(ModelConfig(nlr_photometric=True, nlr_gated=True, nlr_cost_radius=2))
    assert model.nlr.enc0[0].in_channels == 2 * 16 + 5 + 2
    left, warped = torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96)
    d_init = torch.full((1, 1, 64, 96), 7.0)
    with torch.no_grad():
        out = model.refine(left, warped, d_init, torch.zeros(1, 1, 64, 96), iters=2)
    assert torch.equal(out.disparity, out.disparity_rru)  # zero-initialised head


def test_convex_upsampling_of_a_constant_doubles_it():
    d = torch.full((1, 1, 4, 4), 3.0)
    up = convex_upsample_x2(d, torch.randn(1, 36, 4, 4))
    assert up.shape == (1, 1, 8, 8)
    assert torch.allclose(up[..., 2:-2, 2:-2], torch.full((1, 1, 4, 4), 6.0))


def test_convex_upsampling_by_4_of_a_constant_quadruples_it():
    up = convex_upsample(torch.full((1, 1, 4, 4), 3.0), torch.randn(1, 144, 4, 4), 4)
    assert up.shape == (1, 1, 16, 16)
    assert torch.allclose(up[..., 4:-4, 4:-4], torch.full((1, 1, 8, 8), 12.0))


def test_rru_at_quarter_resolution_runs_both_modes_and_trains():
    from orstereo_ros.training.losses import orstereo_loss

    torch.manual_seed(3)
    net = build_model(ModelConfig(rru_level=2, corr_levels=(2, 3, 4)))
    left, right = torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96)
    out = net(left, right, iters=2)
    assert out.disparity.shape == (1, 1, 64, 96)
    assert out.d1_iterations[0].shape == (1, 1, 16, 24)
    gt = torch.full((1, 1, 64, 96), 8.0)
    valid, occ = torch.ones_like(gt, dtype=torch.bool), torch.zeros_like(gt, dtype=torch.bool)
    loss, log = orstereo_loss(out, gt, valid, occ)
    loss.backward()
    assert net.rru.mask_head[-1].weight.grad is not None and log['d1'] > 0
    ref = net.refine(left, right, gt, torch.zeros_like(gt), iters=2)
    assert ref.disparity.shape == (1, 1, 64, 96) and ref.o1_iterations[0].shape[-2:] == (16, 24)
    with pytest.raises(Exception, match='corr_levels'):
        ModelConfig(rru_level=2)


def test_nlr_residual_follows_scale_and_shift_of_the_input_disparity():
    torch.manual_seed(2)
    nlr = NormalizedLocalRefinement(8, 1e-6).eval()
    torch.nn.init.normal_(nlr.head.weight, std=0.1)  # as after training (it starts at zero)
    left = torch.rand(1, 3, 32, 32)
    d0 = torch.rand(1, 1, 32, 32) * 10 + 5
    occ = torch.rand(1, 1, 32, 32)
    with torch.no_grad():
        _, r, _ = nlr(left, d0, occ)
        _, r_scaled, _ = nlr(left, 7.0 * d0 + 100.0, occ)
    assert float(r.abs().mean()) > 0
    np.testing.assert_allclose(r_scaled.numpy(), 7.0 * r.numpy(), rtol=1e-3, atol=1e-5)


def test_untrained_nlr_passes_the_disparity_through():
    nlr = NormalizedLocalRefinement(8, 1e-6).eval()
    d0 = torch.rand(1, 1, 32, 32) * 10 + 5
    with torch.no_grad():
        d, r, gate = nlr(torch.rand(1, 3, 32, 32), d0, torch.rand(1, 1, 32, 32))
    assert torch.equal(d, d0) and float(r.abs().max()) == 0.0 and gate is None


def test_model_config_rejects_bad_values():
    with pytest.raises(ValueError, match='multiple of 16'):
        ModelConfig(bde_max_disparity=100)
    with pytest.raises(ValueError, match='unknown model config keys'):
        ModelConfig.from_dict({'nope': 1})


def test_photometric_nlr_uses_the_warped_right_image_and_keeps_the_invariance():
    torch.manual_seed(3)
    nlr = NormalizedLocalRefinement(8, 1e-6, photometric=True).eval()
    torch.nn.init.normal_(nlr.head.weight, std=0.1)
    left, warped = torch.rand(1, 3, 32, 32), torch.rand(1, 3, 32, 32)
    d0 = torch.rand(1, 1, 32, 32) * 10 + 5
    occ = torch.rand(1, 1, 32, 32)
    with torch.no_grad():
        _, r, _ = nlr(left, d0, occ, warped)
        _, r_other, _ = nlr(left, d0, occ, torch.rand(1, 3, 32, 32))
        _, r_scaled, _ = nlr(left, 7.0 * d0 + 100.0, occ, warped)
    assert float((r - r_other).abs().mean()) > 1e-3  # it looks at the right image
    np.testing.assert_allclose(r_scaled.numpy(), 7.0 * r.numpy(), rtol=1e-3, atol=1e-5)
    with pytest.raises(ValueError, match='warped by D0'):
        nlr(left, d0, occ)


def test_refine_hands_the_nlr_the_pre_warped_right_image_when_the_residual_is_zero():
    torch.manual_seed(4)
    model = build_model('small_gated').eval()
    assert model.config.nlr_photometric and model.config.nlr_gated
    for p in model.rru.heads[-1].parameters():  # R_D = 0 (and R_O = 0.5) at every step
        torch.nn.init.zeros_(p)
    seen = {}
    model.nlr.register_forward_hook(lambda m, args, out: seen.update(args=args))
    left, warped = torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96)
    d_init = torch.full((1, 1, 64, 96), 7.0)
    with torch.no_grad():
        out = model.refine(left, warped, d_init, torch.zeros(1, 1, 64, 96), iters=2)
    assert torch.allclose(out.disparity_rru, d_init)
    assert float((seen['args'][3] - warped).abs().max()) < 1e-4


def test_gated_nlr_scales_the_residual_by_its_gate():
    torch.manual_seed(7)
    gated = NormalizedLocalRefinement(8, 1e-6, photometric=True, gated=True).eval()
    torch.nn.init.normal_(gated.head.weight, std=0.1)
    plain = NormalizedLocalRefinement(8, 1e-6, photometric=True).eval()
    state = gated.state_dict()
    state['head.weight'], state['head.bias'] = state['head.weight'][:1], state['head.bias'][:1]
    plain.load_state_dict(state)
    left, warped = torch.rand(1, 3, 32, 32), torch.rand(1, 3, 32, 32)
    d0, occ = torch.rand(1, 1, 32, 32) * 10 + 5, torch.rand(1, 1, 32, 32)
    with torch.no_grad():
        d, r, logits = gated(left, d0, occ, warped)
        _, r_plain, none = plain(left, d0, occ, warped)
    assert none is None and logits.shape == (1, 1, 32, 32)
    assert float(logits.std()) > 0  # a per-pixel gate
    torch.testing.assert_close(r, torch.sigmoid(logits) * r_plain)
    torch.testing.assert_close(d, d0 + r)


def test_base_estimators_at_level_3_give_1_8_outputs_and_train():
    from orstereo_ros.training.losses import LossWeights, orstereo_loss

    torch.manual_seed(0)
    model = build_model(ModelConfig(bde_level=3, bde_max_disparity=64))
    left, right = torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96)
    out = model(left, right, iters=2)
    assert out.d4.shape == (1, 1, 8, 12) and out.o4.shape == (1, 2, 8, 12)
    assert out.disparity.shape == (1, 1, 64, 96)
    assert model.bde.num_disp == 8  # 64 px at 1/8
    gt = torch.full((1, 1, 64, 96), 16.0)
    valid = torch.ones(1, 1, 64, 96, dtype=torch.bool)
    loss, terms = orstereo_loss(out, gt, valid, torch.zeros_like(valid), LossWeights())
    loss.backward()
    assert model.bde.classify.weight.grad.abs().sum() > 0
    assert terms['d4'] > 0
