"""The learned engine on CUDA (skipped without a GPU; scripts/gpu_check.sh runs these on the
first GPU machine at hand): fp32 matches the CPU, fp16 stays close, onnxruntime's CUDA and
TensorRT providers match torch."""

import numpy as np
import pytest
import torch

from orstereo_ros.engine.engine import EngineConfig, StereoEngine
from orstereo_ros.synth.render import RenderConfig, render_pair

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason='no CUDA device')

# Small sizes: phase 1 at 256 px wide, four 128-px phase-2 patches per 384x256 pair.
SMALL = dict(phase1_width=256, patch_size=128, patch_overlap=32, patch_batch=4)


@pytest.fixture(scope='module')
def pair():
    return render_pair(3, 256, 384, 48.0, RenderConfig(photometric=None))


def _run(pair, **settings):
    engine = StereoEngine.from_checkpoint(config=EngineConfig(**SMALL), **settings)
    return engine, engine.infer(pair.left, pair.right)


def test_cuda_fp32_matches_the_cpu(pair):
    _, cpu = _run(pair, device='cpu')
    engine, gpu = _run(pair, device='cuda', precision='fp32')
    assert engine.device.type == 'cuda' and {'phase1', 'phase2'} <= set(gpu.timings)
    assert float(np.abs(gpu.disparity - cpu.disparity).max()) < 0.05
    assert float(np.abs(gpu.occlusion - cpu.occlusion).max()) < 0.01


@pytest.mark.parametrize('precision', ['fp16', 'bf16'])
def test_cuda_reduced_precision_stays_close(pair, precision):
    _, fp32 = _run(pair, device='cuda', precision='fp32')
    engine, low = _run(pair, device='cuda', precision=precision)
    assert engine.precision == precision
    err = np.abs(low.disparity - fp32.disparity)
    assert np.isfinite(low.disparity).all()
    assert float(np.median(err)) < 0.1 and float(np.mean(err > 1.0)) < 0.01


def test_onnxruntime_gpu_providers_match_torch(pair):
    ort = pytest.importorskip('onnxruntime')
    if not {'CUDAExecutionProvider', 'TensorrtExecutionProvider'} & set(
            ort.get_available_providers()):
        pytest.skip('onnxruntime has no CUDA or TensorRT provider here')
    _, torch_res = _run(pair, device='cuda', precision='fp32')
    engine, ort_res = _run(pair, device='cuda', runtime='onnxruntime')
    assert engine.runner.provider in ('CUDAExecutionProvider', 'TensorrtExecutionProvider')
    assert float(np.abs(ort_res.disparity - torch_res.disparity).max()) < 0.05
