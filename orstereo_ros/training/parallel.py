"""Data-parallel training on CPU cores: one process per rank, gloo over a file store.

On a small CPU, two processes of one thread each train faster than one process of two
threads: no OpenMP barrier waits on a thread that the scheduler took away, and each process
keeps its own caches (docs/TRAINING_LOG.md, session 9). Every rank runs training.loop's
Trainer on batch_size / processes samples; DistributedDataParallel averages the gradients,
so the ranks' weights stay identical, and rank 0 writes the run folder.

SIGTERM or SIGINT to this (parent) process is passed on to the ranks, which stop together
at the end of their step; rank 0 then saves the checkpoint.
"""

from __future__ import annotations

import signal
import tempfile
import time
from dataclasses import replace
from datetime import timedelta
from pathlib import Path

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from orstereo_ros.training.loop import TrainConfig, Trainer

# A rank blocked on a collective whose peer died gives up after this.
COLLECTIVE_TIMEOUT = timedelta(minutes=10)


def _rank_main(rank: int, cfg: TrainConfig, store: str, weights_dir: str = '') -> None:
    """One rank: join the group, train, leave. SIGTERM/SIGINT end training after the step.
    With weights_dir, every rank writes its final weights there (rank<N>.pt), so that a test
    can check that the ranks agree."""
    trainer: Trainer | None = None
    early = []  # a signal before the trainer exists

    def stop(signum: int, frame: object) -> None:
        if trainer is None:
            early.append(signum)
        else:
            trainer.stop_requested = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    dist.init_process_group('gloo', store=dist.FileStore(store, cfg.processes), rank=rank,
                            world_size=cfg.processes, timeout=COLLECTIVE_TIMEOUT)
    try:
        trainer = Trainer(cfg, rank=rank)
        trainer.stop_requested = bool(early)
        trainer.run()
        if weights_dir:
            torch.save(trainer.model.state_dict(), Path(weights_dir) / f'rank{rank}.pt')
    finally:
        dist.destroy_process_group()


def train_data_parallel(cfg: TrainConfig, weights_dir: str = '') -> None:
    """Train cfg with cfg.processes CPU processes (weights_dir: see _rank_main).

    Raises:
        RuntimeError: a rank failed (its traceback is on stderr).
    """
    ctx = mp.get_context('spawn')
    cfg = replace(cfg, device='cpu')
    with tempfile.TemporaryDirectory(prefix='orstereo_ddp_') as tmp:
        store = str(Path(tmp) / 'store')
        # The ranks ignore SIGINT/SIGTERM until their handlers are set: a signal now reaches
        # them through the forwarding below only.
        previous = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
        procs = [ctx.Process(target=_rank_main, args=(rank, cfg, store, weights_dir), daemon=False)
                 for rank in range(cfg.processes)]
        for p in procs:
            p.start()

        def forward(signum: int, frame: object) -> None:
            for p in procs:
                if p.is_alive():
                    p.terminate()  # SIGTERM: the rank finishes its step, rank 0 saves

        try:
            for s in previous:
                signal.signal(s, forward)
            _wait(procs)
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
    failed = [rank for rank, p in enumerate(procs) if p.exitcode != 0]
    if failed:
        raise RuntimeError(f'data-parallel training: rank(s) {failed} failed (exit codes '
                           f'{[procs[r].exitcode for r in failed]}); see the traceback above')


def _wait(procs: list, grace_s: float = 10.0) -> None:
    """Join every rank; when one fails, the others (stuck on a collective) are killed after
    `grace_s`."""
    failed_at = None
    while any(p.is_alive() for p in procs):
        if failed_at is None and any(p.exitcode not in (None, 0) for p in procs):
            failed_at = time.monotonic()
        if failed_at is not None and time.monotonic() - failed_at > grace_s:
            for p in procs:
                if p.is_alive():
                    p.kill()
        time.sleep(0.2)
    for p in procs:
        p.join()
