"""fp16 that cannot overflow (docs/DEPLOYMENT.md, "fp16"): the NLR's statistics of a 4K
patch's disparities overflow float16 in the exported graph's formula and not in the pre-scaled
one (which is the same bits in float32); precision fp16 on the CPU is a verification mode that
runs the network in float16 (float32 disparities, their statistics and warps), and on a
rendered 4K pair with over 1000 px of disparity it has no non-finite value and stays within
0.2 px of fp32; the shipped refine graph converted to float16 stays finite on such a patch."""

import logging
import time

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from orstereo_ros.engine.engine import EngineConfig, StereoEngine, default_weights_path
from orstereo_ros.engine.onnx_format import DEFAULT_ONNX_DIR
from orstereo_ros.engine.runners import CPU_FP16_NOTE, HalfConvolutions, TorchRunner
from orstereo_ros.metrics import disparity_metrics
from orstereo_ros.model.checkpoint import load_checkpoint
from orstereo_ros.model.orstereo import probability_to_logits
from orstereo_ros.model.refinement import STAT_SCALE, normalize_disparity
from orstereo_ros.model.warp import warp_by_disparity
from orstereo_ros.synth.render import RenderConfig, render_pair

# make_set --full-range: every pair's range is 0.95-1.0 x max_disparity, the nearest shape at it
FULL_RANGE = RenderConfig(disparity_fraction=(0.95, 1.0), front_at_max=1.0)
MAX_DISPARITY = 1250.0


def graph_std(x: torch.Tensor) -> torch.Tensor:
    """The spread as the exported graphs compute it, in x's dtype:
    ReduceMean(Mul(x - m, x - m)) -> Sqrt."""
    dev = x - x.mean(dim=(1, 2, 3), keepdim=True)
    return (dev * dev).mean(dim=(1, 2, 3), keepdim=True).sqrt()


def test_the_graph_formula_overflows_fp16_at_4k_and_the_prescaled_one_does_not():
    # a 512 x 512 patch whose disparities span 100-900 px (the reproduction)
    d = torch.linspace(100, 900, 512 * 512).view(1, 1, 512, 512)
    want = float(d.std(unbiased=False))
    assert torch.isinf(graph_std(d.half())).all()  # the formula before: (x - m)^2 > 65504
    got = graph_std((d * STAT_SCALE).half()).float() / STAT_SCALE  # what the graphs do now
    assert torch.isfinite(got).all() and abs(float(got) - want) < 1e-3 * want
    # deviations up to 8160 px (8192-px-wide images) still fit
    wide = torch.linspace(0, 8160 * 2, 4096).view(1, 1, 64, 64)
    assert torch.isfinite(graph_std((wide * STAT_SCALE).half())).all()


def test_prescaled_statistics_are_the_same_bits_in_float32():
    d = torch.rand(2, 1, 96, 128) * 1200.0 + 3.0
    d_bar, m, s = normalize_disparity(d, 1e-6)
    m0 = d.mean(dim=(1, 2, 3), keepdim=True)
    s0 = d.std(dim=(1, 2, 3), keepdim=True, unbiased=False)
    assert torch.equal(m, m0) and torch.equal(s, s0)
    assert torch.equal(d_bar, (d - m0) / (s0 + 1e-6))
    # fp16 disparities: statistics and D̄0 in float32
    assert all(t.dtype == torch.float32 for t in normalize_disparity(d.half(), 1e-6))


def test_occlusion_logits_stay_finite_in_fp16():
    p = torch.tensor([0.0, 0.5, 1.0]).view(1, 1, 1, 3)
    assert torch.equal(probability_to_logits(p), torch.cat([torch.log1p(-p.clamp(1e-4, 1 - 1e-4)),
                                                            torch.log(p.clamp(1e-4, 1 - 1e-4))],
                                                           dim=1))  # float32: unchanged
    assert torch.isinf(torch.log1p(-p.half().clamp(1e-4, 1 - 1e-4))).any()  # 1 - 1e-4 -> 1
    assert torch.isfinite(probability_to_logits(p.half())).all()


def test_half_convolutions_sum_fp16_products_in_float32():
    torch.manual_seed(0)
    conv = torch.nn.Conv2d(8, 4, 3, padding=1).half()
    x = torch.randn(1, 8, 16, 16).half()
    with HalfConvolutions():
        y = conv(x)
    want = F.conv2d(x.float(), conv.weight.float(), conv.bias.float(), padding=1).half()
    assert y.dtype == torch.float16 and torch.equal(y, want)


def test_fp16_on_the_cpu_is_a_logged_verification_mode(caplog):
    model, _ = load_checkpoint(default_weights_path())
    with caplog.at_level(logging.WARNING, logger='orstereo_ros.engine'):
        runner = TorchRunner(model, torch.device('cpu'), 'fp16')
    assert CPU_FP16_NOTE in caplog.text and 'verification mode' in CPU_FP16_NOTE
    assert runner.precision == 'fp16' and runner.provider == 'cpu fp16 (verification mode)'
    assert runner.model.dtype == torch.float16 and model.dtype == torch.float32  # a copy
    assert TorchRunner(model, torch.device('cpu'), 'bf16').precision == 'fp32'


def test_runtime_auto_runs_fp16_on_the_cpu_in_torch():
    engine = StereoEngine.from_checkpoint(device='cpu', runtime='auto', precision='fp16')
    assert (engine.runner.runtime, engine.precision) == ('torch', 'fp16')
    assert 'verification mode' in engine.runtime


def test_fp16_network_initializer_stays_close_to_fp32():
    """The phase-1 network (BDE soft-argmin, BME, pre-warped correlation) in fp16."""
    pair = render_pair(3, 256, 384, 48.0, RenderConfig(photometric=None))
    cfg = EngineConfig(device='cpu', runtime='torch', initializer='network', phase1_width=384,
                       two_phase=False)
    out = {p: StereoEngine.from_checkpoint(config=cfg, precision=p).infer(pair.left, pair.right)
           for p in ('fp32', 'fp16')}
    assert all(np.isfinite(getattr(out['fp16'], k)).all()
               for k in ('disparity', 'occlusion', 'confidence'))
    err = np.abs(out['fp16'].disparity - out['fp32'].disparity)
    assert float(err.mean()) < 0.05 and float(err.max()) < 1.0  # measured 0.008, 0.14


@pytest.fixture(scope='module')
def pair4k():
    pair = render_pair(0, 2160, 3840, MAX_DISPARITY, FULL_RANGE)
    assert pair.disp_left.max() > 1000  # 34-1172 px
    return pair


def test_fp16_on_the_cpu_at_4k_has_no_nan_and_stays_within_0_2_px_of_fp32(pair4k):
    """The default engine (torch, the pair's range): 4 of the 40 tiles are refined; they span
    up to 1126 px with a spread above 256 px (the case the old graph formula overflowed on),
    and phase 1 runs at its 1024 px."""
    cfg = EngineConfig(device='cpu', runtime='torch', max_disparity=int(MAX_DISPARITY))
    res, seconds = {}, {}
    for precision in ('fp32', 'fp16'):
        engine = StereoEngine.from_checkpoint(config=cfg, precision=precision)
        assert engine.precision == precision
        t = time.perf_counter()
        res[precision] = engine.infer(pair4k.left, pair4k.right)
        seconds[precision] = time.perf_counter() - t
    fp16, fp32 = res['fp16'], res['fp32']
    assert fp16.phase2_tiles == fp32.phase2_tiles == (4, 40)
    for key in ('disparity', 'occlusion', 'confidence'):
        assert np.isfinite(getattr(fp16, key)).all(), key
    diff = float(np.abs(fp16.disparity - fp32.disparity).mean())
    epe = {p: disparity_metrics(r.disparity, pair4k.disp_left, pair4k.valid,
                                ~pair4k.occlusion)['epe_noc'] for p, r in res.items()}
    print(f'4K fp16 vs fp32: mean |difference| {diff:.4f} px; EPE noc fp32 {epe["fp32"]:.3f}, '
          f'fp16 {epe["fp16"]:.3f} px; {seconds["fp32"]:.0f} s fp32, {seconds["fp16"]:.0f} s fp16')
    assert diff < 0.2  # measured 0.003
    assert abs(epe['fp16'] - epe['fp32']) < 0.2


def test_the_shipped_refine_graph_in_fp16_stays_finite_on_a_4k_patch(pair4k):
    """refine.onnx converted to float16 (onnxruntime's converter, I/O float32), on the 512-px
    patch of the 4K pair whose disparities spread most (143-1149 px), from GT + 2 px. The
    file exported before the pre-scaling gave inf for every pixel here. onnxruntime's CPU
    provider computes some float16 nodes in float32, so this checks overflow, not precision."""
    ort = pytest.importorskip('onnxruntime')
    onnx = pytest.importorskip('onnx')
    from onnxruntime.transformers.float16 import convert_float_to_float16

    gt = pair4k.disp_left
    p = 512
    _, y, x = max((gt[y:y + p, x:x + p].std(), y, x) for y in range(0, gt.shape[0] - p + 1, 256)
                  for x in range(0, gt.shape[1] - p + 1, 256))
    assert gt[y:y + p, x:x + p].std() > 256  # deviations whose squares overflow fp16

    def bchw(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1), np.float32) / 255)[None]

    d = torch.from_numpy(gt)[None, None] + 2.0
    warped = warp_by_disparity(bchw(pair4k.right), d)[0]
    crop = (..., slice(y, y + p), slice(x, x + p))
    occ = torch.from_numpy(pair4k.occlusion.astype(np.float32))[None, None]
    feed = {'left': bchw(pair4k.left)[crop], 'warped_right': warped[crop], 'd_init': d[crop],
            'occ_prob': occ[crop]}
    feed = {k: np.ascontiguousarray(v.numpy()) for k, v in feed.items()}
    path = DEFAULT_ONNX_DIR / 'refine.onnx'
    options = ort.SessionOptions()
    options.log_severity_level = 3
    fp16 = convert_float_to_float16(onnx.load(str(path)), keep_io_types=True)
    got = ort.InferenceSession(fp16.SerializeToString(), options,
                               providers=['CPUExecutionProvider']).run(None, feed)
    want = ort.InferenceSession(str(path), options,
                                providers=['CPUExecutionProvider']).run(None, feed)
    assert all(np.isfinite(o).all() for o in got)
    assert float(np.abs(got[0] - want[0]).mean()) < 0.2  # measured 0.002
