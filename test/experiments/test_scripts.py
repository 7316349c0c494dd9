"""Every experiment is one script, `python -m experiments.<name>` from the repository root,
outside the installed package: each parses its command line (--help) and has a __main__ guard."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

import experiments

EXPERIMENTS_DIR = Path(experiments.__file__).parent
REPO = EXPERIMENTS_DIR.parent
SCRIPTS = ('ablation', 'throughput', 'profile_step', 'report', 'curve', 'refiner_probe')
LIBRARIES = ('checkpoint_scores', 'proxy_agreement')  # what report uses


def test_the_experiments_are_these_and_outside_the_package():
    assert {p.stem for p in EXPERIMENTS_DIR.glob('*.py')} == {'__init__', *SCRIPTS, *LIBRARIES}
    assert EXPERIMENTS_DIR == REPO / 'experiments'
    training = REPO / 'orstereo_ros' / 'training'
    assert not any((training / f'{name}.py').exists() for name in (
        *SCRIPTS, *LIBRARIES, 'arms', 'step_profile', 'throughput_arms', 'validation_curve'))


@pytest.mark.parametrize('name', SCRIPTS)
def test_each_script_parses_its_command_line(name, capsys):
    module = importlib.import_module(f'experiments.{name}')
    with pytest.raises(SystemExit) as exc:
        module.main(['--help'])
    assert exc.value.code == 0
    assert 'usage:' in capsys.readouterr().out
    assert "if __name__ == '__main__':" in (EXPERIMENTS_DIR / f'{name}.py').read_text()


def test_python_m_experiments_runs_from_the_repository_root():
    out = subprocess.run([sys.executable, '-m', 'experiments.curve', '--help'], cwd=REPO,
                         capture_output=True, text=True, timeout=120, check=True)
    assert 'usage:' in out.stdout
