"""The report of a checkpoint: its rendered-validation numbers for a refiner that is exactly
the identity, and the command line (with the held-out agreement)."""

import numpy as np
import pytest
import torch

from orstereo_ros.model.checkpoint import save_checkpoint
from orstereo_ros.model.orstereo import build_model
from orstereo_ros.training.checkpoint_scores import OCCLUSION_COLUMN, checkpoint_scores
from orstereo_ros.training.data import SampleConfig, validation_set
from orstereo_ros.training.report import main

CFG = SampleConfig(height=64, width=128, max_disparity=24)


def _identity_refiner():
    """A network whose RRU and NLR add no disparity residual."""
    torch.manual_seed(0)
    model = build_model('small')
    for module in (model.rru.heads, model.nlr.head):
        for p in module.parameters():
            torch.nn.init.zeros_(p)
    return model


def test_an_identity_refiner_keeps_gt_exactly_and_phase_2_changes_nothing():
    scores = checkpoint_scores(_identity_refiner(), validation_set(CFG, 2), iters=2)
    assert scores['refine from GT'] == (0.0, 0.0)
    start, refined = scores['phase 2 x2: start'], scores['phase 2 x2: refined']
    assert start[0] > 0 and refined == pytest.approx(start, abs=1e-4)
    assert np.isfinite(scores['network alone'][0])
    assert 0.0 <= scores[OCCLUSION_COLUMN][0] <= 1.0


def test_report_prints_one_row_per_checkpoint(tmp_path, capsys):
    save_checkpoint(tmp_path / 'w.safetensors', _identity_refiner(), {'step': 12})
    (tmp_path / 'train_config.json').write_text(
        '{"sample": {"height": 64, "width": 128, "max_disparity": 24}}')
    main([str(tmp_path / 'w.safetensors'), '--count', '1', '--iters', '1'])
    row = next(line for line in capsys.readouterr().out.splitlines() if 'w.safetensors' in line)
    cells = [c.strip() for c in row.split('|')[1:-1]]
    assert cells[1] == '12' and cells[3] == '0.00 / 0.0' and cells[-2] == '1.000'
    assert 0.0 <= float(cells[-1]) <= 1.0  # the network alone's occlusion IoU
