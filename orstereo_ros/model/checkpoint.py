"""Checkpoints: one safetensors file holding weights, the model config and a format version.

safetensors never executes pickled code; the config travels as JSON in the file's metadata.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import torch

from orstereo_ros.errors import CheckpointError
from orstereo_ros.model.config import ModelConfig
from orstereo_ros.model.orstereo import ORStereo

FORMAT_VERSION = 1
FORMAT_NAME = 'orstereo-checkpoint'


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file (a checkpoint's identity in provenance and ONNX exports)."""
    digest = hashlib.sha256()
    with open(path, 'rb') as f:
        for block in iter(lambda: f.read(1 << 20), b''):
            digest.update(block)
    return digest.hexdigest()


def save_checkpoint(path: str | Path, model: ORStereo, info: dict[str, Any] | None = None
                    ) -> None:
    """Write model weights + config (+ free-form JSON info, e.g. training steps) atomically."""
    from safetensors.torch import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {'format': FORMAT_NAME, 'format_version': str(FORMAT_VERSION),
            'config': json.dumps(model.config.to_dict()), 'info': json.dumps(info or {})}
    tensors = {k: v.detach().to('cpu').contiguous() for k, v in model.state_dict().items()}
    tmp = path.with_suffix(path.suffix + '.tmp')
    save_file(tensors, str(tmp), metadata=meta)
    tmp.replace(path)


def read_checkpoint(path: str | Path) -> tuple[ModelConfig, dict[str, torch.Tensor],
                                               dict[str, Any]]:
    """Read (config, state_dict, info) or raise CheckpointError naming the file and problem."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file, safe_open

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f'checkpoint not found: {path}')
    try:
        with safe_open(str(path), framework='pt') as f:
            meta = f.metadata() or {}
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError, RuntimeError) as err:
        raise CheckpointError(f'corrupt or unreadable checkpoint {path}: {err}') from err
    if meta.get('format') != FORMAT_NAME:
        found = meta.get('format')
        raise CheckpointError(f'{path} is not an orstereo checkpoint (format={found!r})')
    version = meta.get('format_version')
    if version != str(FORMAT_VERSION):
        raise CheckpointError(f'{path}: checkpoint format version {version}, this code reads '
                              f'{FORMAT_VERSION}')
    try:
        config = ModelConfig.from_dict(json.loads(meta['config']))
        info = json.loads(meta.get('info', '{}'))
    except (KeyError, ValueError, TypeError) as err:
        raise CheckpointError(f'{path}: bad config in checkpoint metadata: {err}') from err
    return config, tensors, info


def load_checkpoint(path: str | Path, map_location: str | torch.device = 'cpu'
                    ) -> tuple[ORStereo, dict[str, Any]]:
    """Build the model the checkpoint describes and load its weights (strict)."""
    config, tensors, info = read_checkpoint(path)
    model = ORStereo(config)
    try:
        model.load_state_dict(tensors, strict=True)
    except RuntimeError as err:
        raise CheckpointError(f'{path}: weights do not match the config: {err}') from err
    return model.to(map_location), info


def load_matching_weights(model: ORStereo, path: str | Path) -> list[str]:
    """Copy into model every tensor of the checkpoint whose name and shape match; return the
    names of the model's tensors left as they were (a fine-tune whose architecture differs
    in some modules starts those fresh)."""
    _, tensors, _ = read_checkpoint(path)
    own = model.state_dict()
    matching = {k: v for k, v in tensors.items() if k in own and own[k].shape == v.shape}
    model.load_state_dict(matching, strict=False)
    return sorted(set(own) - set(matching))
