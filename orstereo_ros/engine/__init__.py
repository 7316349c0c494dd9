"""Stereo backends: the contract they meet (StereoBackend, engine.result), the registry of them
by name, and create_backend. numpy in, numpy out; torch is imported by the learned backends
only, so sgbm and everything above it run where torch is not installed."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from orstereo_ros.engine.config import EngineConfig
from orstereo_ros.engine.result import Retry, StereoBackend, StereoResult
from orstereo_ros.engine.sgbm import SgbmEngine
from orstereo_ros.errors import BackendError, ConfigError
from orstereo_ros.settings import Setting

__all__ = ['BACKEND', 'BACKENDS', 'EngineConfig', 'Retry', 'StereoBackend', 'StereoResult',
           'create_backend']


def _learned(name: str) -> Callable[[EngineConfig], StereoBackend]:
    """Factory of a learned backend: imports engine.engine (and torch) when first called."""

    def build(config: EngineConfig) -> StereoBackend:
        try:
            from orstereo_ros.engine.engine import StereoEngine
        except ImportError as err:
            torch = (err.name or '').partition('.')[0] == 'torch'
            msg = (f'backend {name!r} needs {"PyTorch, which" if torch else "a module that"} '
                   f'cannot be imported ({err}); install it (README) or use backend sgbm')
            raise BackendError(msg) from err
        config = config.replace(two_phase=name != 'orstereo_phase1')
        return StereoEngine.from_checkpoint(config=config, name=name)

    return build


# name -> factory(EngineConfig). Every backend is registered here, nowhere else.
BACKENDS: dict[str, Callable[[EngineConfig], StereoBackend]] = {
    'orstereo': _learned('orstereo'),
    'orstereo_phase1': _learned('orstereo_phase1'),
    'sgbm': SgbmEngine,
}

BACKEND = Setting('backend', 'orstereo', 'stereo matcher: orstereo (learned, two-phase), '
                  'orstereo_phase1 or sgbm (OpenCV, no weights, no PyTorch); a learned backend '
                  'that cannot be built (no PyTorch, unloadable weights) falls back to sgbm '
                  '(reported on /diagnostics)', choices=tuple(BACKENDS), live=False)


def create_backend(name: str, config: EngineConfig | None = None, **settings: Any
                   ) -> StereoBackend:
    """Build the backend `name` with `config` (default EngineConfig()) and `settings` changes
    (EngineConfig names, e.g. max_disparity=64, device='cpu').

    Raises:
        ConfigError: an unknown name or setting, or a value the validator rejects.
        BackendError: a learned backend without PyTorch (the sgbm backend needs none).
    """
    try:
        factory = BACKENDS[name]
    except KeyError:
        msg = f'unknown backend {name!r}; expected one of {sorted(BACKENDS)}'
        raise ConfigError(msg) from None
    return factory((config or EngineConfig()).replace(**settings))
