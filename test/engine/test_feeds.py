"""engine.feeds (issue 32): the shapes a frame feeds the graphs are those StereoEngine feeds its
runner, at 1080p and 4K; the TensorRT provider options hold exactly them as profiles, with a
cache keyed by weights, file, shape, precision and TensorRT version; the last patch batch is
padded without changing the result; IOBinding gives the outputs of a plain run. No GPU: the
TensorRT provider is faked around real CPU sessions, IOBinding runs on the CPU provider."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from orstereo_ros.engine.engine import EngineConfig, StereoEngine, default_weights_path
from orstereo_ros.engine.feeds import (
    Feed,
    frame_feeds,
    phase2_tiles,
    profile_text,
    tensorrt_cache_dir,
    tensorrt_options,
)
from orstereo_ros.engine.onnx_format import DEFAULT_ONNX_DIR, INPUTS, OUTPUTS, weights_sha256
from orstereo_ros.engine.ort_binding import BoundPass
from orstereo_ros.synth.render import RenderConfig, render_pair

SIZES = {'1080p': (1080, 1920), '4k': (2160, 3840)}
# Phase 1 at 160 px wide, then the four 128-px patches (overlap 32) of a 160x224 pair, in
# batches of 3: the last one is partial (1 patch).
SMALL = EngineConfig(device='cpu', phase1_width=160, patch_size=128, patch_overlap=32,
                     patch_batch=3, max_disparity=64, phase2_tiles='all')


class Recorder:
    """A runner that records the input shapes of every pass and returns constant maps of the
    right shape: the engine's own code decides what it feeds (the network's numbers do not
    matter for shapes, and a 4K frame of the real network takes minutes on this CPU)."""

    runtime, provider, precision = 'recorder', 'cpu', 'fp32'

    def __init__(self, fixed_batch: bool) -> None:
        self.fixed_batch = fixed_batch
        self.fed: list[tuple[str, dict[str, tuple[int, ...]]]] = []

    def _out(self, graph: str, args: tuple[torch.Tensor, ...]):
        self.fed.append((graph, {n: tuple(a.shape) for n, a in zip(INPUTS[graph], args,
                                                                     strict=True)}))
        b, _, h, w = args[0].shape
        return (torch.full((b, 1, h, w), 8.0), torch.full((b, 1, h, w), 0.1),
                torch.zeros(b, 1, h, w))

    def phase1(self, left, right, iters):
        return self._out('phase1', (left, right))

    def refine(self, left, warped_right, d_init, occ_prob, iters):
        return self._out('refine', (left, warped_right, d_init, occ_prob))


def _parse_profile(text: str) -> dict[str, tuple[int, ...]]:
    shapes = {}
    for item in text.split(','):
        name, _, dims = item.partition(':')
        assert name not in shapes, f'{name}: more than one profile'
        shapes[name] = tuple(int(d) for d in dims.split('x'))
    return shapes


def test_the_feeds_of_the_default_settings_at_1080p_and_4k():
    cfg = EngineConfig()
    phase1 = Feed('refine', 4, 1, 576, 1024, 'phase1')
    patches = Feed('refine', 4, 4, 512, 512, 'phase2')
    for size, refined, tiles, last in (('1080p', 2, 12, 2), ('4k', 4, 40, 4)):
        assert phase2_tiles(*SIZES[size], cfg) == (refined, tiles)
        assert frame_feeds(*SIZES[size], cfg) == (phase1, patches)
        unpadded = frame_feeds(*SIZES[size], cfg, fixed_batch=False)
        assert unpadded[-1] == Feed('refine', 4, last, 512, 512, 'phase2')
    assert frame_feeds(1080, 1920, cfg.replace(initializer='network', phase2_tiles='all')) == (
        Feed('phase1', 4, 1, 576, 1024, 'phase1'), patches)
    assert frame_feeds(480, 640, cfg) == (Feed('refine', 4, 1, 480, 640, 'phase1'),)  # no phase 2
    assert frame_feeds(1080, 1920, cfg.replace(two_phase=False)) == (phase1,)
    assert frame_feeds(1080, 1920, cfg.replace(phase2_fraction=0.0)) == (phase1,)


@pytest.mark.parametrize('size', list(SIZES))
@pytest.mark.parametrize('settings', [
    pytest.param({}, id='defaults'),  # sgbm initializer, adaptive: 2 of 4 at 1080p, 4 at 4K
    pytest.param({'initializer': 'network', 'phase2_tiles': 'all', 'patch_batch': 7},
                 id='network-all-batch7'),  # 12 and 40 tiles: 7 + 5, 5 x 7 + 5
])
def test_the_engine_feeds_exactly_the_tensorrt_profiles(size, settings):
    h, w = SIZES[size]
    cfg = EngineConfig(device='cpu', **settings)
    engine = StereoEngine.from_checkpoint(config=cfg)
    engine.runner = recorder = Recorder(fixed_batch=True)
    rng = np.random.default_rng(0)
    left = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    engine.infer(left, np.roll(left, -16, axis=1))
    feeds = frame_feeds(h, w, cfg)
    want = {(f.graph, tuple(f.shapes.items())) for f in feeds}
    assert {(g, tuple(s.items())) for g, s in recorder.fed} == want
    for feed in feeds:
        options = tensorrt_options(feed, Path('/cache/x/y'), 0, fp16=True)
        profiles = {options[f'trt_profile_{k}_shapes'] for k in ('min', 'opt', 'max')}
        assert profiles == {profile_text(feed)}
        assert _parse_profile(profile_text(feed)) == feed.shapes
        assert options['trt_fp16_enable'] is True and options['trt_engine_cache_enable']
    # a runner without fixed_batch gets the last batch as it is (another shape, where the
    # last batch is partial)
    engine.runner = plain = Recorder(fixed_batch=False)
    engine.infer(left, np.roll(left, -16, axis=1))
    unpadded = frame_feeds(h, w, cfg, fixed_batch=False)
    got = {(g, tuple(s.items())) for g, s in plain.fed}
    assert got == {(f.graph, tuple(f.shapes.items())) for f in unpadded}
    refined, _ = phase2_tiles(h, w, cfg)
    assert (got != want) == bool(refined % cfg.patch_batch)


def test_the_engine_cache_is_keyed_by_weights_file_shape_precision_and_tensorrt():
    feed = Feed('refine', 4, 4, 512, 512, 'phase2')
    base = dict(root=Path('/c'), feed=feed, weights_sha256='a' * 64, model_sha256='b' * 64,
                fp16=True, trt_version='10.3.0')
    first = tensorrt_cache_dir(**base)
    assert first == Path('/c/aaaaaaaaaaaa-bbbbbbbbbbbb/refine4-4x512x512-fp16-trt10.3.0')
    others = [dict(weights_sha256='c' * 64), dict(model_sha256='c' * 64), dict(fp16=False),
              dict(trt_version='8.6.2'), dict(feed=Feed('refine', 4, 1, 576, 1024, 'phase1'))]
    dirs = {tensorrt_cache_dir(**{**base, **change}) for change in others}
    assert first not in dirs and len(dirs) == len(others)
    options = tensorrt_options(feed, first, 1, fp16=False, static=True)  # export --camera
    assert not any(k.startswith('trt_profile') for k in options)
    assert options['trt_engine_cache_path'] == str(first) and options['device_id'] == 1
    assert options['trt_timing_cache_path'] == '/c/timing'


@pytest.fixture(scope='module')
def pair():
    p = render_pair(7, 160, 224, 40.0, RenderConfig(photometric=None))
    return p.left, p.right


def test_padding_the_last_batch_leaves_the_result_unchanged(pair):
    engine = StereoEngine.from_checkpoint(config=SMALL)
    want = engine.infer(*pair)
    engine.runner.fixed_batch = True
    got = engine.infer(*pair)
    # another batch size rounds the convolutions differently (about 1e-6); the guards' ramps
    # (1 / margin) magnify that where a refinement is px from its start
    for name in ('disparity', 'occlusion', 'confidence'):
        diff = np.abs(getattr(got, name) - getattr(want, name))
        assert float(diff.max()) < 1e-3 and float(diff.mean()) < 1e-6, name


class FakeTensorrt:
    """onnxruntime as if it had the TensorRT and CUDA providers: every InferenceSession is a
    real CPU one; the provider options each was given and the shapes each ran are kept."""

    def __init__(self, ort, monkeypatch) -> None:
        self.opened: list[tuple[str, list[dict]]] = []
        self.ran: dict[int, set[tuple]] = {}
        real = ort.InferenceSession
        fake = self

        class Session:
            def __init__(self, path, sess_options=None, providers=None,
                         provider_options=None, **kwargs):
                self._real = real(path, sess_options, providers=['CPUExecutionProvider'])
                self.index = len(fake.opened)
                if providers and providers[0] == 'TensorrtExecutionProvider':
                    fake.opened.append((Path(path).name, provider_options))
                    fake.ran[self.index] = set()

            def run(self, names, feed):
                if self.index in fake.ran:
                    fake.ran[self.index].add(tuple((k, v.shape) for k, v in feed.items()))
                return self._real.run(names, feed)

            def __getattr__(self, name):
                return getattr(self._real, name)

        monkeypatch.setattr(ort, 'InferenceSession', Session)
        monkeypatch.setattr(ort, 'get_available_providers', lambda: [
            'TensorrtExecutionProvider', 'CUDAExecutionProvider', 'CPUExecutionProvider'])


def test_tensorrt_sessions_get_exactly_the_shapes_they_run(pair, monkeypatch, tmp_path):
    ort = pytest.importorskip('onnxruntime')
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path))
    fake = FakeTensorrt(ort, monkeypatch)
    # device auto without CUDA: torch on the CPU, onnxruntime asked for its GPU providers
    config = SMALL.replace(device='auto', runtime='onnxruntime', precision='fp16')
    engine = StereoEngine.from_checkpoint(config=config)
    assert engine.runner.fixed_batch and not engine.runner.bind
    assert fake.opened == []  # TensorRT sessions are per shape: none before a shape is known
    h, w = pair[0].shape[:2]
    feeds = frame_feeds(h, w, config)
    assert [f.batch for f in feeds] == [1, 3]
    built = engine.runner.prepare(h, w, engine.config)
    assert list(built) == list(feeds) and len(fake.opened) == len(feeds)
    engine.infer(*pair)
    engine.infer(*pair)
    assert len(fake.opened) == len(feeds)  # no session (engine) for any other shape
    # one cache folder for these weights and this file, one engine folder per shape in it
    (keyed,) = (tmp_path / 'orstereo_ros' / 'tensorrt').iterdir()
    assert keyed.name.startswith(weights_sha256(default_weights_path())[:12])
    assert len(list(keyed.iterdir())) == len(feeds)
    for index, (name, options) in enumerate(fake.opened):
        assert name == 'refine.onnx'
        trt = options[0]
        profile = _parse_profile(trt['trt_profile_min_shapes'])
        assert trt['trt_profile_opt_shapes'] == trt['trt_profile_max_shapes'] == \
            trt['trt_profile_min_shapes']
        assert trt['trt_fp16_enable'] is True and Path(trt['trt_engine_cache_path']).is_dir()
        assert fake.ran[index] == {tuple(profile.items())}
    assert {tuple(_parse_profile(o[0]['trt_profile_min_shapes']).items())
            for _, o in fake.opened} == {tuple(f.shapes.items()) for f in feeds}


def test_iobinding_gives_the_outputs_of_a_plain_run_and_reuses_its_buffers(pair):
    ort = pytest.importorskip('onnxruntime')
    session = ort.InferenceSession(str(DEFAULT_ONNX_DIR / 'refine.onnx'),
                                   providers=['CPUExecutionProvider'])
    feed = Feed('refine', 4, 2, 64, 96, 'phase2')
    bound = BoundPass(session, feed.shapes, OUTPUTS, torch.device('cpu'))
    addresses = [b.data_ptr() for b in bound.inputs.values()]
    for seed in (0, 1):
        torch.manual_seed(seed)
        args = [torch.rand(s) for s in feed.shapes.values()]
        args[2] = args[2] * 20
        want = session.run(list(OUTPUTS), {n: a.numpy() for n, a in zip(INPUTS['refine'], args,
                                                                         strict=True)})
        got = bound.run(args)
        for g, w in zip(got, want, strict=True):
            assert g.shape == w.shape and float((g - torch.from_numpy(w)).abs().max()) < 1e-5
    assert [b.data_ptr() for b in bound.inputs.values()] == addresses


def test_the_runner_with_iobinding_gives_the_disparities_of_numpy_feeds(pair):
    engine = StereoEngine.from_checkpoint(config=SMALL.replace(runtime='onnxruntime'))
    want = engine.infer(*pair)
    engine.runner.bind = True  # as on CUDA / TensorRT
    got = engine.infer(*pair)
    first = engine.runner.bindings
    again = engine.infer(*pair)
    assert engine.runner.bindings == first and len(first) == 3  # phase 1, 3 and 1 patches
    for res in (got, again):
        assert float(np.abs(res.disparity - want.disparity).max()) < 1e-4
        assert float(np.abs(res.occlusion - want.occlusion).max()) < 1e-5
