"""runtime auto (the default, issue 32): onnxruntime when the ONNX models were exported from the
weights in use (the sha256 in their metadata) and serve the settings, else torch, and the
engine's runtime string says which ran and why."""

from __future__ import annotations

import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save_file

from orstereo_ros.engine import create_backend
from orstereo_ros.engine.config import RUNTIMES
from orstereo_ros.engine.engine import (
    EngineConfig,
    StereoEngine,
    _gpu_provider_problem,
    default_weights_path,
)
from orstereo_ros.engine.onnx_format import DEFAULT_ONNX_DIR
from orstereo_ros.model.orstereo import build_model
from orstereo_ros.synth.render import render_pair

# Phase 1 at 160 px, then 128-px patches (as test_onnx_runtime): quick on a CPU.
SMALL = EngineConfig(device='cpu', phase1_width=160, patch_size=128, patch_overlap=32,
                     patch_batch=4, max_disparity=64, phase2_tiles='all')
MATCH = 'auto: the ONNX models match the weights'


def test_auto_is_the_default_and_a_choice():
    assert EngineConfig().runtime == 'auto' and 'auto' in RUNTIMES


def test_auto_runs_onnxruntime_with_the_shipped_weights_and_models():
    engine = StereoEngine.from_checkpoint(config=SMALL)
    assert (engine.runner.runtime, engine.runner.provider) == ('onnxruntime',
                                                               'CPUExecutionProvider')
    assert engine.runtime.startswith('onnxruntime (CPUExecutionProvider, ')
    assert engine.runtime.endswith(f'; {MATCH})')
    # the registry's default backend is the same engine
    backend = create_backend('orstereo', device='cpu')
    assert backend.runner.runtime == 'onnxruntime' and MATCH in backend.runtime


def test_auto_gives_the_disparities_of_torch():
    pair = render_pair(3, 160, 224, 40.0)
    want = StereoEngine.from_checkpoint(config=SMALL.replace(runtime='torch')).infer(
        pair.left, pair.right)
    got = StereoEngine.from_checkpoint(config=SMALL).infer(pair.left, pair.right)
    # the runtimes differ by about 1e-4 px; the guards' ramps (1 / margin) magnify that
    # where a refinement is several px from its start (measured 0.018 px at one pixel)
    assert float(np.abs(got.disparity - want.disparity).max()) < 0.05
    assert float(np.abs(got.disparity - want.disparity).mean()) < 1e-4


def _changed_copy(path, tmp_path):
    """The shipped weights with one tensor changed (same names, shapes and metadata)."""
    with safe_open(str(default_weights_path()), framework='pt') as f:
        tensors = {k: f.get_tensor(k) for k in f.keys()}
        metadata = f.metadata()
    name = sorted(k for k, v in tensors.items() if v.is_floating_point())[0]
    tensors[name] = tensors[name] + 1e-3
    out = tmp_path / path
    save_file(tensors, str(out), metadata=metadata)
    return out


def test_auto_runs_torch_when_the_weights_are_not_the_models_ones(tmp_path):
    other = _changed_copy('changed.safetensors', tmp_path)
    engine = StereoEngine.from_checkpoint(other, SMALL)
    assert engine.runner.runtime == 'torch'
    assert engine.runtime.startswith('torch (cpu, ')
    assert f'auto: the ONNX models in {DEFAULT_ONNX_DIR} are of other weights' in engine.runtime


def test_auto_runs_torch_without_onnxruntime(monkeypatch):
    monkeypatch.setitem(sys.modules, 'onnxruntime', None)
    engine = StereoEngine.from_checkpoint(config=SMALL)
    assert engine.runner.runtime == 'torch'
    assert engine.runtime.endswith('; auto: onnxruntime is not installed)')


def test_auto_runs_torch_for_an_onnx_dir_without_models_and_for_a_model_without_a_file(
        tmp_path):
    engine = StereoEngine.from_checkpoint(config=SMALL.replace(onnx_dir=str(tmp_path)))
    assert engine.runner.runtime == 'torch'
    assert f'auto: no ONNX models in {tmp_path}' in engine.runtime
    engine = StereoEngine(build_model('small'), SMALL)
    assert engine.runtime.endswith('; auto: no weights file to check the ONNX models against)')


def test_auto_runs_torch_for_iterations_the_models_were_not_exported_for():
    engine = StereoEngine.from_checkpoint(config=SMALL.replace(phase2_iterations=3))
    assert engine.runner.runtime == 'torch'
    assert 'auto: the ONNX refine models are for other RRU iterations (refine.onnx: 4) than ' \
        'phase2_iterations 3' in engine.runtime


def test_a_live_change_the_models_do_not_serve_switches_auto_to_torch():
    engine = StereoEngine.from_checkpoint(config=SMALL)
    engine.configure(phase2_iterations=2)
    assert engine.runner.runtime == 'torch' and 'phase2_iterations 2' in engine.runtime
    pair = render_pair(4, 160, 224, 40.0)
    assert np.isfinite(engine.infer(pair.left, pair.right).disparity).all()


def test_on_a_gpu_auto_wants_a_gpu_provider_and_the_precision():
    cuda = torch.device('cuda:0')  # only named: no GPU needed
    cpu_sessions = SimpleNamespace(provider='CPUExecutionProvider', precision='fp32')
    assert _gpu_provider_problem(cpu_sessions, SMALL, torch.device('cpu')) is None
    assert 'no CUDA provider' in _gpu_provider_problem(cpu_sessions, SMALL, cuda)
    cuda_sessions = SimpleNamespace(provider='CUDAExecutionProvider', precision='fp32')
    assert _gpu_provider_problem(cuda_sessions, SMALL, cuda) is None
    fp16 = SMALL.replace(precision='fp16')
    assert 'not fp16' in _gpu_provider_problem(cuda_sessions, fp16, cuda)
    trt = SimpleNamespace(provider='TensorrtExecutionProvider', precision='fp16')
    assert _gpu_provider_problem(trt, fp16, cuda) is None


def test_explicit_runtimes_say_no_auto():
    engine = StereoEngine.from_checkpoint(config=SMALL.replace(runtime='torch'))
    assert engine.runtime.startswith('torch (cpu, ') and 'auto' not in engine.runtime
    engine = StereoEngine.from_checkpoint(config=SMALL.replace(runtime='onnxruntime'))
    assert engine.runtime.startswith('onnxruntime (CPUExecutionProvider, ')
    assert 'auto' not in engine.runtime


@pytest.mark.parametrize('initializer', ['sgbm', 'network'])
def test_only_the_sessions_of_the_passes_run_are_opened(initializer):
    engine = StereoEngine.from_checkpoint(config=SMALL.replace(initializer=initializer))
    opened = {m.path.name for m in engine.runner.models if m.session is not None}
    assert opened == ({'refine.onnx'} if initializer == 'sgbm' else
                      {'refine.onnx', 'phase1.onnx'})
