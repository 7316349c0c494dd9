"""Data-parallel training on CPU processes: ranks that agree, one log, and a clean stop."""

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from orstereo_ros.model.checkpoint import load_checkpoint
from orstereo_ros.training.data import SampleConfig
from orstereo_ros.training.loop import TrainConfig
from orstereo_ros.training.parallel import train_data_parallel

REPO = Path(__file__).resolve().parents[2]


def _cfg(run_dir, **changes):
    options = dict(run_dir=str(run_dir), sample=SampleConfig(height=64, width=96,
                   max_disparity=24), batch_size=2, iters=2, max_steps=3, warmup_steps=1,
                   minutes=5, validate_every=2, workers=0, threads=1, device='cpu',
                   processes=2)
    return TrainConfig(**{**options, **changes})


def test_two_ranks_train_the_same_weights_and_rank_0_alone_writes_the_run(tmp_path):
    run = tmp_path / 'run'
    train_data_parallel(_cfg(run), weights_dir=str(tmp_path))
    ranks = [torch.load(tmp_path / f'rank{r}.pt') for r in (0, 1)]
    assert all(torch.equal(ranks[0][k], ranks[1][k]) for k in ranks[0])
    model, info = load_checkpoint(run / 'last.safetensors')
    assert info['step'] == 3
    assert all(torch.equal(v, ranks[0][k].contiguous()) for k, v in model.state_dict().items())
    with (run / 'log.csv').open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r['step']) for r in rows] == [1, 2, 3]
    assert rows[1]['val-full-epe'] != '' and rows[0]['val-full-epe'] == ''


def test_processes_must_divide_the_batch_and_train_on_cpu():
    with pytest.raises(ValueError, match='divide batch_size'):
        TrainConfig(batch_size=3, processes=2)
    with pytest.raises(ValueError, match='for CPUs'):
        TrainConfig(batch_size=2, processes=2, device='cuda')


def test_sigterm_to_the_cli_stops_every_rank_and_saves_the_checkpoint(tmp_path):
    run = tmp_path / 'run'
    cmd = [sys.executable, '-m', 'orstereo_ros.train', '--run-dir', str(run), '--processes',
           '2', '--batch-size', '2', '--height', '64', '--width', '96', '--max-disparity',
           '24', '--iters', '2', '--workers', '0', '--threads', '1', '--device', 'cpu',
           '--minutes', '5', '--checkpoint-minutes', '0.001', '--validate-every', '1000']
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env={**os.environ, 'PYTHONPATH': str(REPO)})
    deadline = time.monotonic() + 120
    while not (run / 'last.safetensors').is_file() and time.monotonic() < deadline:
        time.sleep(0.5)
    assert (run / 'last.safetensors').is_file(), proc.communicate(timeout=30)[0]
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, out
    step = load_checkpoint(run / 'last.safetensors')[1]['step']
    assert f'saved step {step}' in out and step >= 1
    with (run / 'log.csv').open() as f:
        assert int(list(csv.DictReader(f))[-1]['step']) == step
