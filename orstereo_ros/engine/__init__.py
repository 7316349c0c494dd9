"""Stereo backends (numpy in, numpy out) and a factory that builds them by name."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from orstereo_ros.engine.result import StereoBackend, StereoResult
from orstereo_ros.engine.sgbm import SgbmBackend, SgbmConfig
from orstereo_ros.errors import ConfigError

__all__ = ['BACKENDS', 'StereoBackend', 'StereoResult', 'create_backend']


def _sgbm(max_disparity: int = 256, **_: Any) -> StereoBackend:
    return SgbmBackend(SgbmConfig(max_disparity=max_disparity))


# name -> factory(**options). The learned backends register themselves in engine.engine.
BACKENDS: dict[str, Callable[..., StereoBackend]] = {'sgbm': _sgbm}


def create_backend(name: str, **options: Any) -> StereoBackend:
    """Build a backend by name ('sgbm', 'orstereo', 'orstereo_phase1').

    Options a backend does not use are ignored, so one option set (the node's parameters)
    can build any backend: max_disparity (sgbm); weights, device, precision, phase1_width,
    patch_size, patch_overlap, rru_iterations, patch_batch (orstereo).
    """
    if name not in BACKENDS and name.startswith('orstereo'):
        import orstereo_ros.engine.engine  # noqa: F401  (registers the learned backends)
    try:
        factory = BACKENDS[name]
    except KeyError:
        msg = f'unknown backend {name!r}; expected one of {sorted(BACKENDS)}'
        raise ConfigError(msg) from None
    return factory(**options)
