"""Checkpoints round-trip weights and config; bad files give CheckpointError."""

import pytest
import torch

from orstereo_ros.errors import CheckpointError
from orstereo_ros.model.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint
from orstereo_ros.model.config import ModelConfig
from orstereo_ros.model.orstereo import ORStereo, build_model


def test_checkpoint_round_trip_keeps_weights_config_and_info(tmp_path):
    torch.manual_seed(0)
    model = build_model('small')
    path = tmp_path / 'm.safetensors'
    save_checkpoint(path, model, {'step': 42})
    loaded, info = load_checkpoint(path)
    assert info == {'step': 42}
    assert loaded.config == model.config
    for (k, a), (k2, b) in zip(model.state_dict().items(), loaded.state_dict().items(),
                               strict=True):
        assert k == k2 and torch.equal(a, b)


def test_truncated_checkpoint_raises_a_clear_error(tmp_path):
    path = tmp_path / 'm.safetensors'
    save_checkpoint(path, build_model('small'))
    path.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match='corrupt or unreadable'):
        load_checkpoint(path)


def test_missing_checkpoint_raises(tmp_path):
    with pytest.raises(CheckpointError, match='not found'):
        read_checkpoint(tmp_path / 'none.safetensors')


def test_weights_that_do_not_match_the_config_raise(tmp_path):
    from safetensors.torch import save_file

    path = tmp_path / 'm.safetensors'
    save_checkpoint(path, build_model('small'))
    _, tensors, _ = read_checkpoint(path)
    other = ORStereo(ModelConfig(hidden_dim=24))
    meta = {'format': 'orstereo-checkpoint', 'format_version': '1',
            'config': __import__('json').dumps(other.config.to_dict()), 'info': '{}'}
    save_file(tensors, str(path), metadata=meta)
    with pytest.raises(CheckpointError, match='do not match'):
        load_checkpoint(path)


def test_file_that_is_not_an_orstereo_checkpoint_raises(tmp_path):
    from safetensors.torch import save_file

    path = tmp_path / 'x.safetensors'
    save_file({'a': torch.zeros(2)}, str(path))
    with pytest.raises(CheckpointError, match='not an orstereo checkpoint'):
        load_checkpoint(path)


def test_configs_saved_before_the_photometric_nlr_read_as_without_it():
    data = ModelConfig().to_dict()
    del data['nlr_photometric']
    assert ModelConfig.from_dict(data).nlr_photometric is False


def test_matching_weights_load_and_a_changed_module_starts_fresh(tmp_path):
    from orstereo_ros.model.checkpoint import load_matching_weights

    torch.manual_seed(5)
    source = ORStereo(ModelConfig(nlr_photometric=False))
    path = tmp_path / 'old.safetensors'
    save_checkpoint(path, source)
    target = ORStereo(ModelConfig(nlr_photometric=True))
    fresh = load_matching_weights(target, path)
    assert fresh == ['nlr.enc0.0.weight']  # its input grew by the warped-right features
    own, old = target.state_dict(), source.state_dict()
    assert all(torch.equal(own[k], old[k]) for k in own if k not in fresh)
