"""The refiner probe (experiments.refiner_probe): a refiner whose residual heads are zero
leaves every start where it was; the command prints one row per start."""

import pytest

from experiments.refiner_probe import main, probe, rendered_pairs
from orstereo_ros.model.checkpoint import save_checkpoint
from test.experiments.test_report import _identity_refiner


def test_an_identity_refiner_leaves_each_start_where_it_was():
    rows = probe(_identity_refiner(), rendered_pairs(1, 64, 96, 16.0), iters=2)
    assert set(rows) == {0.0, 3.0, -3.0, 1.5}
    for shift, row in rows.items():
        assert len(row) == 5 and row[0] == pytest.approx(abs(shift), abs=1e-5)
        assert row[-1] == pytest.approx(row[0], abs=1e-4)


def test_the_command_prints_one_row_per_start(tmp_path, capsys):
    save_checkpoint(tmp_path / 'w.safetensors', _identity_refiner(), {'step': 1})
    main([str(tmp_path / 'w.safetensors'), '--count', '1', '--size', '64', '96',
          '--max-disparity', '16', '--iters', '1'])
    lines = [x for x in capsys.readouterr().out.splitlines() if 'w.safetensors' in x]
    # the iteration's column is the level-1 estimate upsampled: D0 and D are exact
    assert len(lines) == 4 and lines[1].endswith('| GT +3 px (3.00) | 2.98 | 3.00 | 3.00 |')
