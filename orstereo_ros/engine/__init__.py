"""Stereo backends (numpy in, numpy out) and a factory that builds them by name."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from orstereo_ros.engine.result import StereoBackend, StereoResult
from orstereo_ros.engine.sgbm import SgbmBackend, SgbmConfig
from orstereo_ros.errors import BackendError, ConfigError

__all__ = ['BACKENDS', 'StereoBackend', 'StereoResult', 'create_backend']


def _sgbm(max_disparity: int = 256, **_: Any) -> StereoBackend:
    return SgbmBackend(SgbmConfig(max_disparity=max_disparity))


# name -> factory(**options). The learned backends register themselves in engine.engine.
BACKENDS: dict[str, Callable[..., StereoBackend]] = {'sgbm': _sgbm}


def _register_learned(name: str) -> None:
    """Import engine.engine (which registers the learned backends): torch is imported there
    only, so that sgbm and everything above it run where torch is not installed."""
    try:
        import orstereo_ros.engine.engine  # noqa: F401
    except ImportError as err:
        torch = (err.name or '').partition('.')[0] == 'torch'
        msg = (f'backend {name!r} needs {"PyTorch, which" if torch else "a module that"} '
               f'cannot be imported ({err}); install it (README) or use backend sgbm')
        raise BackendError(msg) from err


def create_backend(name: str, **options: Any) -> StereoBackend:
    """Build a backend by name ('sgbm', 'orstereo', 'orstereo_phase1').

    Options a backend does not use are ignored, so one option set (the node's parameters)
    can build any backend: max_disparity (sgbm); weights, device, precision, phase1_width,
    patch_size, patch_overlap, rru_iterations, patch_batch (orstereo).

    Raises:
        ConfigError: an unknown name.
        BackendError: a learned backend without PyTorch (the sgbm backend needs none).
    """
    if name not in BACKENDS and name.startswith('orstereo'):
        _register_learned(name)
    try:
        factory = BACKENDS[name]
    except KeyError:
        msg = f'unknown backend {name!r}; expected one of {sorted(BACKENDS)}'
        raise ConfigError(msg) from None
    return factory(**options)
