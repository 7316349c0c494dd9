"""Runtime onnxruntime (engine.onnx_runtime): StereoEngine over the shipped ONNX models gives
the disparities of runtime torch, and refuses, naming both sides, models it cannot use."""

import sys
from pathlib import Path

import numpy as np
import pytest

from orstereo_ros.engine.engine import EngineConfig, StereoEngine, default_weights_path
from orstereo_ros.engine.onnx_format import DEFAULT_ONNX_DIR
from orstereo_ros.engine.onnx_runtime import PROVIDER_ORDER, SPIN_ENTRY, choose_providers
from orstereo_ros.errors import BackendError, ConfigError
from orstereo_ros.model.checkpoint import save_checkpoint
from orstereo_ros.model.orstereo import build_model
from test.engine.test_onnx_export import ART, art_pair

# Phase 1 at 160 px wide, then all four 128-px patches (overlap 32) of the 224x160 pair.
SMALL = EngineConfig(device='cpu', phase1_width=160, patch_size=128, patch_overlap=32,
                     patch_batch=4, max_disparity=64, phase2_tiles='all')


@pytest.fixture(scope='module')
def pair():
    if not ART.is_dir():
        pytest.skip(f'no shared data at {ART}')
    return art_pair(224, 160)


@pytest.mark.parametrize('initializer, width, phases', [
    pytest.param('sgbm', 224, {'phase1', 'phase2'}, id='sgbm'),  # refine.onnx only
    pytest.param('network', 160, {'phase1'}, id='network'),  # phase1.onnx
])
def test_onnxruntime_gives_the_disparities_of_torch(pair, initializer, width, phases):
    config = SMALL.replace(initializer=initializer)
    pair = tuple(x[:, :width] for x in pair)
    want = StereoEngine.from_checkpoint(config=config).infer(*pair)
    engine = StereoEngine.from_checkpoint(config=config.replace(runtime='onnxruntime'))
    assert (engine.runner.runtime, engine.runner.provider, engine.precision) == (
        'onnxruntime', 'CPUExecutionProvider', 'fp32')
    got = engine.infer(*pair)
    assert phases <= set(got.timings) and ('phase2' in got.timings) == ('phase2' in phases)
    assert float(np.abs(got.disparity - want.disparity).max()) < 0.01
    assert float(np.abs(got.occlusion - want.occlusion).max()) < 1e-3
    assert float(np.abs(got.confidence - want.confidence).max()) < 1e-3


def test_cpu_sessions_run_their_threads_without_spinning_between_nodes():
    engine = StereoEngine.from_checkpoint(config=SMALL.replace(runtime='onnxruntime'))
    sessions = [m.session for m in engine.runner.models if m.session is not None]
    assert sessions and engine.runner.provider == 'CPUExecutionProvider'
    for session in sessions:
        assert session.get_session_options().get_session_config_entry(SPIN_ENTRY) == '0'


def test_with_onnxruntime_on_the_cpu_the_engines_maps_run_on_one_torch_thread(pair):
    """The network runs on onnxruntime's threads; torch's ops between the passes run on one
    thread (the same values), and torch's thread count is restored after the frame."""
    import torch

    engine = StereoEngine.from_checkpoint(config=SMALL.replace(runtime='onnxruntime'))
    torch_engine = StereoEngine.from_checkpoint(config=SMALL.replace(runtime='torch'))
    seen = {}
    for name, eng in (('onnxruntime', engine), ('torch', torch_engine)):
        refine = eng.runner.refine

        def spy(*args, refine=refine, name=name):
            seen[name] = torch.get_num_threads()
            return refine(*args)

        eng.runner.refine = spy
    before = torch.get_num_threads()
    got = engine.infer(*pair)
    assert seen['onnxruntime'] == 1 and torch.get_num_threads() == before
    torch_engine.infer(*pair)
    assert seen['torch'] == before == torch_engine.threads
    assert got.phase2_tiles == (4, 4)


def test_a_missing_onnx_dir_is_refused_naming_it_and_the_export_command(tmp_path):
    missing = tmp_path / 'nowhere'
    with pytest.raises(ConfigError, match=rf'onnx_dir {missing}: no such folder; export the '
                       rf'models with python -m orstereo_ros\.export --weights '
                       rf'{default_weights_path()} --out {missing}'):
        StereoEngine.from_checkpoint(config=SMALL.replace(runtime='onnxruntime',
                                                          onnx_dir=str(missing)))


def test_a_folder_without_models_is_refused_naming_it(tmp_path):
    with pytest.raises(ConfigError, match=rf'onnx_dir {tmp_path} holds no exported models'):
        StereoEngine.from_checkpoint(config=SMALL.replace(runtime='onnxruntime',
                                                          onnx_dir=str(tmp_path)))


def test_models_of_other_weights_are_refused_naming_both_files(tmp_path):
    other = tmp_path / 'retrained.safetensors'
    save_checkpoint(other, build_model('small'))
    with pytest.raises(ConfigError) as info:
        StereoEngine.from_checkpoint(other, SMALL.replace(runtime='onnxruntime'))
    msg = str(info.value)
    assert f'{DEFAULT_ONNX_DIR}' in msg and 'exported from weights orstereo_small.safetensors' \
        in msg and f"not from the engine's {other}" in msg


@pytest.mark.parametrize('setting', ['phase1_iterations', 'phase2_iterations'])
def test_models_for_other_iterations_are_refused_naming_both_counts(setting):
    with pytest.raises(ConfigError, match=rf'exported for other RRU iterations \(refine\.onnx: '
                       rf'4\) than the 3 the engine runs \({setting} 3\)'):
        StereoEngine.from_checkpoint(config=SMALL.replace(runtime='onnxruntime',
                                                          **{setting: 3}))


def test_the_network_initializer_at_other_iterations_names_the_phase1_model():
    with pytest.raises(ConfigError, match=r'phase1 models .* \(phase1\.onnx: 4\) than the 2'):
        StereoEngine.from_checkpoint(config=SMALL.replace(
            runtime='onnxruntime', initializer='network', phase1_iterations=2))


def test_a_live_change_of_iterations_is_refused_at_the_next_pass(pair):
    engine = StereoEngine.from_checkpoint(config=SMALL.replace(runtime='onnxruntime'))
    engine.configure(phase2_iterations=2)
    with pytest.raises(ConfigError, match=r'than the 2 the engine runs'):
        engine.infer(*pair)


def test_without_onnxruntime_the_error_names_the_runtime_and_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, 'onnxruntime', None)
    with pytest.raises(BackendError, match=r'runtime onnxruntime needs the onnxruntime '
                       r'package.*pip install onnxruntime.*or set runtime: torch'):
        StereoEngine.from_checkpoint(config=SMALL.replace(runtime='onnxruntime'))


def test_an_engine_without_its_weights_file_cannot_check_the_models():
    with pytest.raises(ConfigError, match='checks its models against the weights file'):
        StereoEngine(build_model('small'), SMALL.replace(runtime='onnxruntime'))


def test_providers_are_tensorrt_then_cuda_then_cpu():
    everything = ['CPUExecutionProvider', 'AzureExecutionProvider', 'CUDAExecutionProvider',
                  'TensorrtExecutionProvider']
    assert choose_providers(everything, gpu=True) == list(PROVIDER_ORDER)
    assert choose_providers(everything[:3], gpu=True) == ['CUDAExecutionProvider',
                                                          'CPUExecutionProvider']
    assert choose_providers(everything, gpu=False) == ['CPUExecutionProvider']


def test_no_usable_provider_is_a_backend_error():
    with pytest.raises(BackendError, match=r"offers none of \['CPUExecutionProvider'\]"):
        choose_providers(['CUDAExecutionProvider'], gpu=False)


def test_the_default_onnx_dir_is_the_shipped_one_next_to_the_weights():
    assert DEFAULT_ONNX_DIR == default_weights_path().parent / 'onnx'
    assert Path(DEFAULT_ONNX_DIR, 'refine.onnx').is_file()


def test_the_checks_need_only_onnxruntime(monkeypatch):
    monkeypatch.setitem(sys.modules, 'onnx', None)  # metadata from an unoptimised session
    engine = StereoEngine.from_checkpoint(config=SMALL.replace(runtime='onnxruntime'))
    assert engine.runner.provider == 'CPUExecutionProvider'
    with pytest.raises(ConfigError, match=r'than the 3 the engine runs'):
        StereoEngine.from_checkpoint(config=SMALL.replace(runtime='onnxruntime',
                                                          phase2_iterations=3))
