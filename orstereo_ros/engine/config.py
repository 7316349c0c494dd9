"""EngineConfig: every backend setting, with its metadata (settings.Setting) and its one
validator. The node's engine parameters, config/orstereo.yaml, docs/NODE.md and the CLIs'
--params-file all come from here (no torch needed)."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from orstereo_ros.errors import ConfigError
from orstereo_ros.settings import Setting, setting, settings_of

__all__ = ['ENGINE_SETTINGS', 'INITIALIZERS', 'ITERATIONS', 'PHASE2_GUARDS', 'PHASE2_TILES',
           'PRECISIONS', 'REMOVED', 'RUNTIMES', 'SIZE_STEP', 'SPECS', 'EngineConfig',
           'overlap_problem', 'refuse_removed']

PRECISIONS = ('fp32', 'fp16', 'bf16')
INITIALIZERS = ('network', 'sgbm')
PHASE2_TILES = ('all', 'adaptive')
PHASE2_GUARDS = ('photometric', 'none')  # not 'off': YAML reads off as false
RUNTIMES = ('auto', 'torch', 'onnxruntime')
SIZE_STEP = 32  # = model.orstereo.SIZE_MULTIPLE (test/engine checks)
ITERATIONS = (1, 64)


@dataclass(frozen=True, kw_only=True)
class EngineConfig:
    """The settings of a stereo backend. Static ones (live=False) are read when the backend is
    built; live ones may change between frames (StereoBackend.configure). The sgbm backend
    uses max_disparity only. Each field's Setting holds its range and description."""

    weights: str = setting('', 'safetensors checkpoint of the learned backends; empty = the '
                           'shipped weights (orstereo_ros/weights/ in the installed package)',
                           live=False)
    device: str = setting('auto', 'torch device; auto = the first GPU this process was given '
                          '(Ray\'s assignment in a Ray task, CUDA_VISIBLE_DEVICES) when CUDA '
                          'sees one, else cpu (a Ray task with num_gpus 0 runs on the CPU)',
                          choices=('auto', 'cpu', 'cuda', 'cuda:N'),
                          pattern=r'auto|cpu|cuda(:\d+)?', live=False)
    precision: str = setting('fp32', 'inference precision: fp16 runs the network in float16 '
                             '(disparities and their statistics in float32; on the CPU a slow '
                             'verification mode), bf16 autocast on CUDA (the CPU runs fp32)',
                             choices=PRECISIONS, live=False)
    runtime: str = setting('auto', 'what runs the network: torch (PyTorch, eager), '
                           'onnxruntime (the ONNX models of onnx_dir, written by '
                           'python -m orstereo_ros.export; TensorRT, CUDA or CPU provider, '
                           'the first installed) or auto (onnxruntime when it is installed, '
                           'the models were exported from these weights (sha256) for these '
                           'iterations and, on a GPU, it has a GPU provider; else torch; '
                           '/diagnostics says which ran and why)', choices=RUNTIMES,
                           live=False)
    onnx_dir: str = setting('', 'folder of the ONNX models for runtime onnxruntime; empty = '
                            'the ones shipped with the weights (orstereo_ros/weights/onnx/)',
                            live=False)
    phase1_width: int = setting(1024, 'width of the phase-1 pass (px); narrower inputs run '
                                'phase 1 only', low=64, high=8192, step=SIZE_STEP)
    patch_size: int = setting(512, 'phase-2 patch side (px)', low=64, high=4096,
                              step=SIZE_STEP)
    patch_overlap: int = setting(32, 'overlap of neighbouring phase-2 patches (px, at most '
                                 'patch_size/2)', low=0, high=2048)
    phase1_iterations: int = setting(4, 'RRU iterations of phase 1', low=ITERATIONS[0],
                                     high=ITERATIONS[1])
    phase2_iterations: int = setting(4, 'RRU iterations of phase 2 (per patch)',
                                     low=ITERATIONS[0], high=ITERATIONS[1])
    patch_batch: int = setting(4, 'phase-2 patches per forward pass (bounds GPU memory; '
                               'halved on CUDA out-of-memory, and this parameter follows)',
                               low=1, high=256)
    phase2_tiles: str = setting('adaptive', 'phase-2 tiles refined: all, or adaptive (the '
                                'phase2_fraction of them where phase 1 is most confident; the '
                                'others keep the upsampled phase 1, blended with the same tile '
                                'weights)', choices=PHASE2_TILES)
    # 0.1 (session 25; 0.25 before): on the rendered 4K set the EPE is the same to 0.01 %
    # (phase 2's gain there is that small with any fraction), the harm lower, and at 4K on
    # the CPU it is one patch batch (4 of 40 tiles) instead of three (docs/BENCHMARKS.md)
    phase2_fraction: float = setting(0.1, 'adaptive phase 2: the fraction of tiles refined '
                                     '(rounded up; 0 = none, 1 = all)', low=0.0, high=1.0)
    phase2_guard: str = setting('photometric', 'phase-2 guard: photometric (per pixel, the '
                                'phase-2 disparity is kept only where its 7x7-window SSIM + L1 '
                                'reconstruction error (luminance) is below that of the '
                                'upsampled phase 1 by phase2_guard_margin (growing with '
                                'the change: phase2_guard_change), blended in over '
                                'one more margin; phase 1 where a match is out of view) or '
                                'none (phase 2 as it comes)', choices=PHASE2_GUARDS)
    phase2_guard_margin: float = setting(0.0025, 'photometric phase-2 guard: how much lower the '
                                         'phase-2 window error must be (units of 0.85 x (1 - '
                                         'SSIM) / 2 + 0.15 x L1 on [0, 1] intensities; 0 = any '
                                         'improvement)', low=0.0, high=1.0)
    phase2_guard_change: float = setting(1.0, 'photometric phase-2 guard: the margin grows '
                                         'with the size of phase 2\'s change of the '
                                         'disparity, phase2_guard_margin x (1 + abs(change) / '
                                         'this), so a larger change needs more evidence '
                                         '(full-resolution px; 0 = a constant margin)',
                                         low=0.0, high=4096.0)
    initializer: str = setting('sgbm', 'phase-1 initial disparity: sgbm (OpenCV SGBM, refined '
                               'by RRU + NLR) or network (BDE + BME)', choices=INITIALIZERS)
    sgbm_guard: str = setting('photometric', 'with initializer sgbm: photometric (per pixel, the '
                              'refinement of SGBM is kept only where its 7x7-window '
                              'reconstruction error is below SGBM\'s by sgbm_guard_margin, as '
                              'phase2_guard judges phase 2; SGBM where the refinement is no '
                              'better, the refinement where SGBM found no match) or none (the '
                              'refinement as it comes)', choices=PHASE2_GUARDS)
    sgbm_guard_margin: float = setting(0.005, 'photometric sgbm guard: how much lower the '
                                       'refined window error must be (the units of '
                                       'phase2_guard_margin; 0 = any improvement)', low=0.0,
                                       high=1.0)
    max_disparity: int = setting(256, 'disparity search range at full resolution (px); sgbm '
                                 'rounds it up to a multiple of 16', low=1, high=4096)
    # Not a setting: set by the backend's name (orstereo_phase1 stops after phase 1).
    two_phase: bool = True

    def __post_init__(self) -> None:
        for spec in ENGINE_SETTINGS:
            reason = spec.check(getattr(self, spec.name))
            if reason is not None:
                raise ConfigError(reason)
        reason = overlap_problem(self.patch_size, self.patch_overlap)
        if reason is not None:
            raise ConfigError(reason)

    def replace(self, **changes: Any) -> EngineConfig:
        """A copy with `changes`, validated.

        Raises:
            ConfigError: an unknown name or a value the validator rejects.
        """
        refuse_removed(changes)
        unknown = sorted(set(changes) - _FIELDS)
        if unknown:
            raise ConfigError(f'unknown engine setting {unknown[0]!r}; expected one of '
                              f'{sorted(_FIELDS)}')
        return dataclasses.replace(self, **changes)

    def reconfigure(self, **changes: Any) -> EngineConfig:
        """replace() for a backend that is running: live settings only.

        Raises:
            ConfigError: as replace(), or a static setting (build a new backend for it).
        """
        static = sorted(n for n in changes if n in _STATIC)
        if static:
            raise ConfigError(f'{static[0]}: not live (read when the backend is built)')
        return self.replace(**changes)

    def settings(self) -> dict[str, Any]:
        """{name: value} of the settings (the fields that are parameters)."""
        return {spec.name: getattr(self, spec.name) for spec in ENGINE_SETTINGS}


ENGINE_SETTINGS: tuple[Setting, ...] = settings_of(EngineConfig)
_FIELDS = {f.name for f in dataclasses.fields(EngineConfig)}
_STATIC = {s.name for s in ENGINE_SETTINGS if not s.live}

# Removed settings -> the error that names what to use instead (refuse_removed).
REMOVED: dict[str, str] = {
    'rru_iterations': 'rru_iterations was removed: set phase1_iterations and '
                      'phase2_iterations instead (rru_iterations: [n1, n2] was '
                      'phase1_iterations: n1, phase2_iterations: n2)',
}


def refuse_removed(names: Iterable[str]) -> None:
    """Raise for the first of `names` that is a removed setting (REMOVED).

    Raises:
        ConfigError: what to set instead.
    """
    for name in names:
        if name in REMOVED:
            raise ConfigError(REMOVED[name])


def overlap_problem(patch_size: int, patch_overlap: int) -> str | None:
    """The one rule between patch_size and patch_overlap: why they do not fit, or None."""
    if patch_overlap > patch_size // 2:
        return (f'patch_overlap: expected <= patch_size/2 = {patch_size // 2}, got '
                f'{patch_overlap}')
    return None


SPECS: dict[str, Setting] = {s.name: s for s in ENGINE_SETTINGS}
