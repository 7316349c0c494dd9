"""Speed and memory of the stereo backends: `python -m orstereo_ros.benchmark [backends]`.

Prints a Markdown table of per-stage seconds and peak memory for the ORStereo engine (each
profile; timing does not depend on the weights, so untrained profiles are timed with random
weights) and the SGBM backend, at several sizes, on CPU and on CUDA (fp32 / fp16) when
present. Ratios are against SGBM at the same size and disparity range, run in the same
process. CPU peak memory is the RSS high-water mark above the pre-run level, sampled every
5 ms; CUDA peak memory is torch.cuda.max_memory_allocated.

Engine settings are the node's parameters (--params-file config/orstereo.yaml, -p NAME:=VALUE,
then --patch-batch), checked as the node checks them; each device and precision is timed.
"""

from __future__ import annotations

import argparse
import platform
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from orstereo_ros.benchmarks.memory import PeakMemory
from orstereo_ros.engine.engine import EngineConfig, StereoEngine, default_weights_path
from orstereo_ros.engine.sgbm import SgbmBackend, SgbmConfig
from orstereo_ros.errors import ConfigError
from orstereo_ros.model.checkpoint import load_checkpoint
from orstereo_ros.model.config import MODEL_PROFILES
from orstereo_ros.model.orstereo import build_model, count_parameters
from orstereo_ros.ros import params as P
from orstereo_ros.synth.render import render_pair

SIZES = {'540p': (540, 960), '1080p': (1080, 1920), '4k': (2160, 3840)}


def measure(fn: Callable[[], Any], device: str, repeats: int) -> tuple[dict[str, float], float]:
    """Best-of-`repeats` timings and peak memory in MB (PeakMemory, RSS sampled every 5 ms).
    On CUDA one warm-up call comes first (allocator, kernels); on CPU the first call is
    measured, so its allocations count."""
    if device == 'cuda':
        fn()
        torch.cuda.synchronize()
    best: dict[str, float] | None = None
    peak = 0.0
    for _ in range(repeats):
        with PeakMemory(device == 'cuda', interval_s=0.005) as mem:
            res = fn()
        peak = max(peak, mem.peak_mb)
        if best is None or res.timings['total'] < best['total']:
            best = dict(res.timings)
    assert best is not None
    return best, peak


def load_engine(profile: str, device: str, precision: str, cfg: EngineConfig) -> StereoEngine:
    """The config's weights (else the shipped ones) for the profile they were trained as,
    else random weights."""
    cfg = cfg.replace(device=device, precision=precision)
    path = cfg.weights or default_weights_path()
    if Path(path).is_file():
        model, _ = load_checkpoint(path)
        if model.config == MODEL_PROFILES[profile]:
            return StereoEngine(model, cfg)
    torch.manual_seed(0)
    return StereoEngine(build_model(profile), cfg)


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface."""
    p = argparse.ArgumentParser(prog='python -m orstereo_ros.benchmark [backends]',
                                description=__doc__.splitlines()[0])
    p.add_argument('--sizes', nargs='+', default=list(SIZES), choices=list(SIZES))
    p.add_argument('--profiles', nargs='+', default=list(MODEL_PROFILES),
                   choices=list(MODEL_PROFILES))
    p.add_argument('--devices', nargs='+', default=None, help='default: cpu, and cuda if present')
    p.add_argument('--max-disparity', type=int, default=256,
                   help='SGBM range at 4K; scaled with the width for smaller sizes')
    p.add_argument('--repeats', type=int, default=1)
    p.add_argument('--patch-batch', type=int, help='default: the parameters\' (4)')
    p.add_argument('--threads', type=int, default=None)
    p.add_argument('--skip-cpu-orstereo', nargs='*', default=[],
                   help='sizes at which to skip ORStereo on CPU (slow)')
    P.add_arguments(p)
    return p


def engine_config(args: argparse.Namespace) -> EngineConfig:
    """The EngineConfig of a command line, as the node would run it (device and precision
    are then set per measurement).

    Raises:
        ConfigError: a value the node's check rejects (or an unreadable --params-file).
    """
    return P.engine_config(P.values_from_args(args, patch_batch=args.patch_batch))


def main(argv: list[str] | None = None) -> None:
    """Parse, check the engine settings (exit on a bad one), print the table."""
    args = build_parser().parse_args(argv)
    try:
        cfg = engine_config(args)
    except ConfigError as err:
        raise SystemExit(f'benchmark: {err}') from None
    run_cli(args, cfg)


def run_cli(a: argparse.Namespace, cfg: EngineConfig) -> None:
    """Print the table for a parsed command line (cfg: engine_config(a))."""
    if a.threads:
        torch.set_num_threads(a.threads)
    devices = a.devices or (['cpu', 'cuda'] if torch.cuda.is_available() else ['cpu'])
    cpu = platform.processor() or platform.machine()
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else 'none'
    print(f'machine: {cpu}, {torch.get_num_threads()} torch threads; GPU: {gpu}; '
          f'torch {torch.__version__}')
    for prof in a.profiles:
        print(f'profile {prof}: {count_parameters(build_model(prof))} parameters')
    print()
    print('| size | backend | device | precision | phase 1 s | phase 2 s | total s | '
          'x SGBM time | peak memory MB |')
    print('|---|---|---|---|---|---|---|---|---|')
    for size in a.sizes:
        h, w = SIZES[size]
        pair = render_pair(1, h, w, 1000.0 * w / 3840)
        ndisp = int(np.ceil(a.max_disparity * w / 3840 / 16)) * 16
        sgbm = SgbmBackend(SgbmConfig(max_disparity=max(16, ndisp)))
        t_sgbm, m_sgbm = measure(lambda s=sgbm, q=pair: s.infer(q.left, q.right), 'cpu',
                                 a.repeats)
        print(f'| {w}x{h} | sgbm ({ndisp} disp) | cpu | - | - | - | {t_sgbm["total"]:.3f} | '
              f'1.00 | {m_sgbm:.0f} |', flush=True)
        for device in devices:
            if device == 'cpu' and size in a.skip_cpu_orstereo:
                continue
            precisions = ['fp32'] if device == 'cpu' else ['fp32', 'fp16']
            for prof in a.profiles:
                for prec in precisions:
                    eng = load_engine(prof, device, prec, cfg)
                    t, m = measure(lambda e=eng, q=pair: e.infer(q.left, q.right), device,
                                   a.repeats)
                    print(f'| {w}x{h} | orstereo-{prof} | {device} | {prec} | '
                          f'{t.get("phase1", 0):.3f} | {t.get("phase2", 0):.3f} | '
                          f'{t["total"]:.3f} | {t["total"] / t_sgbm["total"]:.2f} | '
                          f'{m:.0f} |', flush=True)
                    del eng
                    if device == 'cuda':
                        torch.cuda.empty_cache()
