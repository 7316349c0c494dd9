"""python -m orstereo_ros.benchmark: one entry for every benchmark of orstereo_ros/benchmarks/."""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest

from orstereo_ros import benchmark

BENCHMARKS_DIR = Path(benchmark.__file__).with_name('benchmarks')


def test_every_benchmark_module_is_listed_and_has_a_main():
    modules = {p.stem for p in BENCHMARKS_DIR.glob('*.py')} - {'__init__', 'memory'}
    assert set(benchmark.BENCHMARKS) == modules
    for name in modules:
        assert callable(importlib.import_module(f'orstereo_ros.benchmarks.{name}').main)


def test_a_name_runs_that_benchmark(capsys):
    assert benchmark.main(['render', '--sizes', '48x64', '--count', '2']) == 0
    assert capsys.readouterr().out.startswith('48x64: ')


def test_help_lists_the_benchmarks_then_the_default_ones_options(capsys):
    with pytest.raises(SystemExit) as exc:
        benchmark.main(['--help'])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert all(f'  {name} ' in out for name in benchmark.BENCHMARKS)
    assert '--sizes' in out.split('backends options:')[1]
