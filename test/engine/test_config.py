"""EngineConfig is the one source of the engine's settings: metadata, the one validator, live
flags, the removed rru_iterations; the backend contract and registry; the engine's own CUDA
out-of-memory retry; the sgbm initializer on host arrays."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from orstereo_ros.engine import BACKEND, BACKENDS, create_backend
from orstereo_ros.engine.config import ENGINE_SETTINGS, PRECISIONS, SIZE_STEP, EngineConfig
from orstereo_ros.engine.engine import DTYPES, StereoEngine
from orstereo_ros.engine.result import to_rgb_float
from orstereo_ros.engine.sgbm import SgbmBackend, SgbmEngine
from orstereo_ros.engine.tiling import TilePlan
from orstereo_ros.errors import ConfigError, OutOfMemory
from orstereo_ros.model.orstereo import SIZE_MULTIPLE, build_model
from orstereo_ros.synth.render import RenderConfig, render_pair


def test_every_field_but_two_phase_is_a_setting_with_a_description_and_default():
    names = [s.name for s in ENGINE_SETTINGS]
    assert names == ['weights', 'device', 'precision', 'runtime', 'onnx_dir', 'phase1_width',
                     'patch_size', 'patch_overlap', 'phase1_iterations', 'phase2_iterations',
                     'patch_batch', 'phase2_tiles', 'phase2_fraction', 'phase2_guard',
                     'phase2_guard_margin', 'phase2_guard_change', 'initializer', 'sgbm_guard',
                     'sgbm_guard_margin', 'max_disparity']
    cfg = EngineConfig()
    assert all(s.description and getattr(cfg, s.name) == s.default for s in ENGINE_SETTINGS)
    assert [s.name for s in ENGINE_SETTINGS if not s.live] == ['weights', 'device', 'precision',
                                                               'runtime', 'onnx_dir']
    assert (SIZE_STEP, set(PRECISIONS)) == (SIZE_MULTIPLE, set(DTYPES))


def test_the_registry_is_the_backend_parameter_s_choices():
    assert BACKEND.choices == tuple(BACKENDS) == ('orstereo', 'orstereo_phase1', 'sgbm')
    assert isinstance(create_backend('sgbm', max_disparity=32), SgbmEngine)


@pytest.mark.parametrize(('changes', 'message'), [
    ({'patch_overlap': 300}, 'patch_overlap: expected <= patch_size/2 = 256, got 300'),
    ({'patch_size': 100}, 'patch_size: expected a multiple of 32, got 100'),
    ({'phase2_iterations': 0}, 'phase2_iterations: expected a value in [1, 64], got 0'),
    ({'initializer': 'magic'}, "initializer: expected one of ['network', 'sgbm'], got 'magic'"),
    ({'device': 'gpu'}, "device: expected auto, cpu, cuda or cuda:N, got 'gpu'"),
    ({'patch_batch': 2.0}, 'patch_batch: expected an integer, got 2.0'),
    ({'patch_sise': 64}, "unknown engine setting 'patch_sise'"),
])
def test_a_bad_value_gets_the_one_message_of_its_rule(changes, message):
    with pytest.raises(ConfigError) as err:
        EngineConfig().replace(**changes)
    assert str(err.value).startswith(message)


def test_the_tiler_checks_the_overlap_with_the_same_rule_and_words():
    with pytest.raises(ConfigError) as err:
        TilePlan(100, 100, patch=64, overlap=40)
    assert str(err.value) == 'patch_overlap: expected <= patch_size/2 = 32, got 40'


def test_a_running_backend_takes_live_settings_only():
    backend = create_backend('sgbm', max_disparity=32)
    backend.configure(max_disparity=48, patch_batch=2)
    assert (backend.config.max_disparity, backend.config.patch_batch) == (48, 2)
    with pytest.raises(ConfigError, match=r'^device: not live'):
        backend.configure(device='cpu')
    with pytest.raises(ConfigError, match='patch_overlap'):
        backend.configure(patch_overlap=300)
    assert backend.config.max_disparity == 48  # a rejected change leaves the config alone


def test_removed_rru_iterations_names_the_two_settings_to_use():
    removed = (r'^rru_iterations was removed: set phase1_iterations and phase2_iterations '
               r'instead \(rru_iterations: \[n1, n2\] was phase1_iterations: n1, '
               r'phase2_iterations: n2\)$')
    with pytest.raises(ConfigError, match=removed):
        EngineConfig().replace(rru_iterations=[3, 2])
    with pytest.raises(ConfigError, match=removed):
        create_backend('sgbm', rru_iterations=5)
    with pytest.raises(ConfigError, match=removed):
        create_backend('sgbm', max_disparity=32).configure(rru_iterations=[4])


def _engine(**settings) -> StereoEngine:
    torch.manual_seed(0)
    cfg = EngineConfig(phase1_width=64, patch_size=64, patch_overlap=16, phase1_iterations=1,
                       phase2_iterations=1, patch_batch=4, device='cpu')
    return StereoEngine(build_model('small'), cfg.replace(**settings))


def _oom_first(engine: StereoEngine, fail: int) -> list[int]:
    """Make the model raise CUDA out-of-memory on its first `fail` refine calls; returns the
    engine's patch_batch at each call."""
    batches: list[int] = []
    refine = engine.model.refine

    def refine_or_oom(*args, **kwargs):
        batches.append(engine.config.patch_batch)
        if len(batches) <= fail:
            raise torch.cuda.OutOfMemoryError('CUDA out of memory. Tried to allocate 2.00 GiB')
        return refine(*args, **kwargs)

    engine.model.refine = refine_or_oom
    return batches


def test_the_engine_halves_patch_batch_on_cuda_out_of_memory_and_says_so():
    pair = render_pair(5, 64, 160, 20.0, RenderConfig(photometric=None))
    engine = _engine(initializer='network')
    batches = _oom_first(engine, fail=2)
    result = engine.infer(pair.left, pair.right)
    assert batches[:3] == [4, 2, 1] and engine.config.patch_batch == 1
    assert [(r.setting, r.previous, r.value) for r in result.retries] == \
        [('patch_batch', 4, 2), ('patch_batch', 2, 1)]
    assert result.retries[0].message == ('CUDA out of memory at patch_batch 4; retrying with '
                                         'patch_batch 2')
    assert engine.infer(pair.left, pair.right).retries == ()  # the smaller batch stays


def test_out_of_memory_at_patch_batch_one_raises_with_the_retries():
    pair = render_pair(5, 64, 160, 20.0, RenderConfig(photometric=None))
    engine = _engine(initializer='network', patch_batch=2)
    _oom_first(engine, fail=10)
    with pytest.raises(OutOfMemory, match='^CUDA out of memory at patch_batch 1: ') as err:
        engine.infer(pair.left, pair.right)
    assert [(r.previous, r.value) for r in err.value.retries] == [(2, 1)]


def test_the_sgbm_initializer_matches_the_host_pair_at_the_phase1_size():
    pair = render_pair(5, 64, 160, 20.0, RenderConfig(photometric=None))
    engine = _engine(initializer='sgbm', max_disparity=40)
    seen = []
    infer = SgbmBackend.infer

    def spy(self, left, right):
        seen.append((left, right))
        return infer(self, left, right)

    SgbmBackend.infer = spy
    try:
        res = engine.infer(pair.left, pair.right)
    finally:
        SgbmBackend.infer = infer
    assert 'sgbm_init' in res.timings and res.disparity.shape == (64, 160)
    (left, right), = seen
    h1 = round(64 * 64 / 160)  # the phase-1 size: 64 px wide
    assert isinstance(left, np.ndarray) and left.shape == (max(32, h1), 64, 3)
    expected = cv2.resize(to_rgb_float(pair.left), (64, max(32, h1)),
                          interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(left, expected)
