"""StereoEngine: the two-phase ORStereo inference (numpy in, numpy out), DESIGN.md §1.

Phase 1 runs the full network on the pair resized to `phase1_width` (inputs no wider stop
here). Phase 2 upsamples D (x W/W1) and O to full size, warps the full-size right image by D,
tiles left / warped right / D / O into `patch_size` patches with `patch_overlap`, runs FE +
RRU + NLR per patch in batches of `patch_batch`, and blends the overlaps. With `phase2_guard`
photometric (engine.guard), the refined disparity and last update are kept per pixel only
where they reconstruct the left image better than the upsampled phase 1 does; with
`sgbm_guard` photometric, phase 1's refinement of the sgbm initializer likewise against SGBM.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from orstereo_ros.engine.adaptive import confidence_map, select_tiles, tile_means
from orstereo_ros.engine.config import EngineConfig
from orstereo_ros.engine.feeds import phase1_shape
from orstereo_ros.engine.guard import blend, guard_sgbm, guard_weight
from orstereo_ros.engine.placement import CpuLimits, auto_device, cpu_limits
from orstereo_ros.engine.result import Retry, StereoResult, check_pair, to_rgb_float
from orstereo_ros.engine.runners import DTYPES, NetworkRunner, TorchRunner
from orstereo_ros.engine.sgbm import SgbmBackend, SgbmConfig
from orstereo_ros.engine.tiling import InputPadder, TilePlan
from orstereo_ros.errors import BackendError, CheckpointError, ConfigError, OutOfMemory
from orstereo_ros.model.checkpoint import load_checkpoint
from orstereo_ros.model.orstereo import SIZE_MULTIPLE, ORStereo
from orstereo_ros.model.warp import resize_disparity, warp_by_disparity

__all__ = ['DTYPES', 'EngineConfig', 'StereoEngine', 'build_runner', 'choose_runner',
           'default_weights_path', 'phase1_shape', 'resolve_device', 'set_torch_threads']

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / 'weights'
DEFAULT_WEIGHTS = 'orstereo_small.safetensors'


def default_weights_path() -> Path:
    """The shipped weights: orstereo_ros/weights/ inside the installed package (only there)."""
    return WEIGHTS_DIR / DEFAULT_WEIGHTS


def resolve_device(device: str) -> torch.device:
    """EngineConfig.device -> torch.device. 'auto': the first GPU this process was given
    (Ray's assignment inside a Ray task, CUDA_VISIBLE_DEVICES) when CUDA sees one, else the
    CPU (engine.placement.auto_device).

    Raises:
        ConfigError: CUDA requested but not available.
    """
    if device == 'auto':
        return torch.device(auto_device(torch.cuda.is_available())[0])
    if device.startswith('cuda') and not torch.cuda.is_available():
        raise ConfigError(f'device {device!r} requested but CUDA is not available')
    return torch.device(device)


def set_torch_threads(limits: CpuLimits | None = None) -> int:
    """Fit torch's intra-op threads to the CPUs this process may use (engine.placement): lowered
    to that count when above it (an explicit lower torch.set_num_threads stays), set to it
    with ORSTEREO_NUM_THREADS. Returns torch's thread count."""
    limits = limits or cpu_limits()
    if limits.source == 'override' or torch.get_num_threads() > limits.count:
        torch.set_num_threads(limits.count)
    return torch.get_num_threads()


def _gpu_provider_problem(runner: Any, config: EngineConfig, device: torch.device) -> str | None:
    """Why runtime auto runs torch rather than these onnxruntime sessions (on a GPU; on the CPU
    for precision fp16 only, which the CPU provider does not compute), or None."""
    if device.type != 'cuda':
        return 'precision fp16 on the CPU runs torch (a verification mode)' \
            if config.precision == 'fp16' else None
    if runner.provider == 'CPUExecutionProvider':
        return 'onnxruntime has no CUDA provider here (onnxruntime-gpu)'
    if config.precision != 'fp32' and runner.precision != config.precision:
        return f'onnxruntime runs {runner.precision} on {runner.provider}, not {config.precision}'
    return None


def choose_runner(model: ORStereo, config: EngineConfig, device: torch.device,
                  weights_path: Path | None, threads: int | None = None
                  ) -> tuple[NetworkRunner, str]:
    """The runner of config.runtime and, for runtime auto, why it was chosen ('' otherwise).

    auto: onnxruntime when it is installed, the ONNX models of config.onnx_dir (default: the
    shipped ones) were exported from `weights_path` (the sha256 in their metadata) and serve
    the config's passes, and on a GPU when onnxruntime has a GPU provider (and the config's
    precision); else torch. `threads`: onnxruntime's intra-op threads.

    Raises:
        ConfigError, BackendError: runtime onnxruntime that cannot run (OnnxRunner.load).
    """
    if config.runtime == 'torch':
        return TorchRunner(model, device, config.precision), ''
    from orstereo_ros.engine.onnx_runtime import OnnxRunner, short_reason

    if config.runtime == 'onnxruntime':
        return OnnxRunner.load(config, device, weights_path, threads), ''
    try:
        runner = OnnxRunner.load(config, device, weights_path, threads)
    except (ConfigError, BackendError) as err:
        reason = short_reason(err)
    else:
        reason = _gpu_provider_problem(runner, config, device)
        if reason is None:
            return runner, 'auto: the ONNX models match the weights'
    return TorchRunner(model, device, config.precision), f'auto: {reason}'


def build_runner(model: ORStereo, config: EngineConfig, device: torch.device,
                 weights_path: Path | None) -> NetworkRunner:
    """The runner of config.runtime (choose_runner): TorchRunner, or OnnxRunner
    (engine.onnx_runtime) over the ONNX models in config.onnx_dir, which must have been
    exported from `weights_path`.

    Raises:
        ConfigError, BackendError: see OnnxRunner.load.
    """
    return choose_runner(model, config, device, weights_path)[0]


class StereoEngine:
    """The learned backends (StereoBackend): owns the model, device, precision and the
    two-phase procedure.

    Args:
        model: the network (moved to the config's device).
        config: the settings (default EngineConfig()); `settings` change it (e.g. device='cpu').
        name: the backend's name (orstereo, orstereo_phase1).
        weights_path: the file `model` was loaded from (the onnxruntime runtime checks that
            its ONNX models were exported from it).
    """

    def __init__(self, model: ORStereo, config: EngineConfig | None = None,
                 name: str = 'orstereo', weights_path: Path | None = None,
                 **settings: Any) -> None:
        self.name = name
        self.config = (config or EngineConfig()).replace(**settings)
        self.device = resolve_device(self.config.device)
        self.model = model.to(self.device).eval()
        # Threads follow the CPUs this process may use (affinity, cgroup quota, Ray's
        # num_cpus; engine.placement), for torch and onnxruntime alike.
        self.cpus = cpu_limits()
        self.threads = set_torch_threads(self.cpus)
        self.runner, self._choice = choose_runner(self.model, self.config, self.device,
                                                  weights_path, self.cpus.count)
        self._describe()
        self._sgbm: SgbmBackend | None = None

    def _describe(self) -> None:
        """precision and runtime of the runner: runtime is what /diagnostics and the node's
        ready line show, e.g. 'onnxruntime (CPUExecutionProvider, 2 threads; auto: the ONNX
        models match the weights)' or 'torch (cuda:0 fp16)'."""
        # fp16 on any device (on the CPU a verification mode), bf16 on CUDA only.
        self.precision = self.runner.precision
        threads = getattr(self.runner, 'threads', None) if self.runner.runtime == 'onnxruntime' \
            else self.threads
        where = self.runner.provider
        if self.device.type == 'cpu' and threads:
            where += f', {threads} thread{"s" if threads > 1 else ""}'
        note = f'; {self._choice}' if self._choice else ''
        self.runtime = f'{self.runner.runtime} ({where}{note})'
        # onnxruntime on the CPU runs the network on its own threads; torch then computes
        # only the engine's maps between the passes (warps, tile choice, blend, guard,
        # confidence), elementwise or per-pixel ops with the same values on any thread
        # count, except the tile means of the tile choice (a sum: within 1 ulp, which
        # reorders two tiles only if their means agree to ~1e-7, as another machine's
        # thread count would). They run on one torch thread: with two OpenMP threads on
        # CPUs shared with other work, each op waits (spinning) for a preempted peer, 18x
        # slower per op here under load (docs/BENCHMARKS.md, issue 32).
        self._glue_threads = 1 if self.runner.runtime == 'onnxruntime' and \
            self.device.type == 'cpu' else None

    @contextmanager
    def _glue(self) -> Iterator[None]:
        """torch's threads for the engine's own maps (see _describe), restored after."""
        before = torch.get_num_threads()
        if self._glue_threads is None or self._glue_threads == before:
            yield
            return
        torch.set_num_threads(self._glue_threads)
        try:
            yield
        finally:
            torch.set_num_threads(before)

    @classmethod
    def from_checkpoint(cls, path: str | Path | None = None, config: EngineConfig | None = None,
                        name: str = 'orstereo', **settings: Any) -> StereoEngine:
        """Load weights (`path`, else the config's weights, else the shipped ones) and build an
        engine."""
        config = (config or EngineConfig()).replace(**settings)
        path = Path(path or config.weights or default_weights_path())
        if not path.is_file():
            raise CheckpointError(f'weights file not found: {path}')
        model, _ = load_checkpoint(path)
        return cls(model, config, name=name, weights_path=path)

    def configure(self, **changes: Any) -> None:
        """Change live settings (EngineConfig.reconfigure) for the next frame. With runtime auto
        on onnxruntime, settings its models do not serve (other iterations) switch to torch."""
        self.config = self.config.reconfigure(**changes)
        if self.config.runtime == 'auto' and self.runner.runtime == 'onnxruntime':
            from orstereo_ros.engine.onnx_runtime import short_reason

            try:
                self.runner.check(self.config)
            except ConfigError as err:
                self.runner = TorchRunner(self.model, self.device, self.config.precision)
                self._choice = f'auto: {short_reason(err)}'
                self._describe()

    # numpy API ------------------------------------------------------------------------------
    def infer(self, left: np.ndarray, right: np.ndarray) -> StereoResult:
        """Rectified pair -> StereoResult at full resolution (see StereoBackend.infer).

        On CUDA out-of-memory the frame is run again with half the patch_batch (down to 1),
        which stays in the config; StereoResult.retries lists each halving.
        """
        check_pair(left, right)
        retries: list[Retry] = []
        while True:
            try:
                with self._glue():
                    result = self._infer_pair(left, right)
            except torch.cuda.OutOfMemoryError as err:
                batch = self.config.patch_batch
                if batch <= 1:
                    raise OutOfMemory(f'CUDA out of memory at patch_batch 1: {err}',
                                      tuple(retries)) from err
                if self.device.type == 'cuda':
                    torch.cuda.empty_cache()
                self.config = self.config.replace(patch_batch=batch // 2)
                retries.append(Retry('out_of_memory', 'patch_batch', batch, batch // 2,
                                     f'CUDA out of memory at patch_batch {batch}; retrying '
                                     f'with patch_batch {batch // 2}'))
            else:
                result.retries = tuple(retries)
                return result

    def _infer_pair(self, left: np.ndarray, right: np.ndarray) -> StereoResult:
        t0 = time.perf_counter()
        host = to_rgb_float(left), to_rgb_float(right)
        lt, rt = (torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))[None]
                  .to(self.device) for x in host)
        disp, occ, update, timings, tiles, known = self._infer_parts(lt, rt, host)
        conf = self._confidence(lt, rt, disp, occ, update, known)
        out_d = disp[0, 0].float().cpu().numpy()
        out_o = occ[0, 0].float().cpu().numpy()
        out_c = conf[0, 0].float().cpu().numpy()
        timings['total'] = time.perf_counter() - t0
        return StereoResult(disparity=out_d, occlusion=out_o, timings=timings, confidence=out_c,
                            phase2_tiles=tiles)

    @torch.inference_mode()
    def _confidence(self, left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor,
                    occ: torch.Tensor, update: torch.Tensor, known: _Known | None = None
                    ) -> torch.Tensor:
        """(1,1,H,W) confidence in [0, 1] (engine.confidence): (1 - occlusion probability)
        x exp(-|last RRU update| / s_u) x exp(-photometric residual / s_p), 0 where the
        match falls outside the right image. The residual is the 5x5 mean of
        |left - right warped by the final disparity| (channel mean).

        `known`: the same map of the upsampled phase 1 (adaptive phase 2's tile scores) and
        the tiles refined; outside them (and the residual's 2 px beyond) disp, occ and update
        are phase 1's, so only the refined tiles are computed again, with the same values as
        over the whole image (_confidence_in)."""
        if known is not None:
            return _confidence_in(known, left, right, disp, occ, update)
        warped, in_view = warp_by_disparity(right, disp)
        return confidence_map(left, warped, in_view, occ, update)

    # torch API ------------------------------------------------------------------------------
    def _sync(self) -> None:
        if self.device.type == 'cuda':
            torch.cuda.synchronize(self.device)

    @torch.inference_mode()
    def infer_torch(self, left: torch.Tensor, right: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:
        """(1,3,H,W) float [0,1] on self.device -> disparity, occlusion prob (1,1,H,W), timings."""
        disp, occ, _, timings, _ = self.infer_parts(left, right)
        return disp, occ, timings

    @torch.inference_mode()
    def infer_parts(self, left: torch.Tensor, right: torch.Tensor,
                    host: tuple[np.ndarray, np.ndarray] | None = None
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, float],
                               tuple[int, int] | None]:
        """infer_torch, plus the size of the last RRU update (1,1,H,W), full-res px, and the
        phase-2 tiles refined out of all (None without phase 2). `host`: the same pair as
        (H, W, 3) float arrays, for the sgbm initializer (else it downloads the phase-1
        pair)."""
        with self._glue():
            return self._infer_parts(left, right, host)[:5]

    @torch.inference_mode()
    def _infer_parts(self, left: torch.Tensor, right: torch.Tensor,
                     host: tuple[np.ndarray, np.ndarray] | None = None
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, float],
                                tuple[int, int] | None, _Known | None]:
        """infer_parts, plus what adaptive phase 2 knows of the confidence (or None)."""
        cfg = self.config
        h, w = left.shape[-2:]
        timings: dict[str, float] = {}
        t = time.perf_counter()
        d1, o1, u1 = self.run_phase1(left, right, host, timings)
        self._sync()
        timings['phase1'] = time.perf_counter() - t
        if d1.shape[-1] == w:
            return d1, o1, u1, timings, None, None
        t = time.perf_counter()
        d_up, o_up, u_up = upsample_phase1(d1, o1, u1, (h, w))
        if not cfg.two_phase:
            self._sync()
            timings['upsample'] = time.perf_counter() - t
            return d_up, o_up, u_up, timings, None, None
        disp, occ, update, tiles, known = self._refine_tiled(left, right, d_up, o_up, u_up,
                                                             cfg.phase2_iterations, timings)
        self._sync()
        timings['phase2'] = time.perf_counter() - t
        return disp, occ, update, timings, tiles, known

    @torch.inference_mode()
    def run_phase1(self, left: torch.Tensor, right: torch.Tensor,
                   host: tuple[np.ndarray, np.ndarray] | None = None,
                   timings: dict[str, float] | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Phase 1 alone, as infer runs it: the pair resized to phase1_width (as it is when no
        wider), with the config's initializer (SGBM refined, or the network).

        Args:
            left, right: (1, 3, H, W) float RGB in [0, 1] on self.device.
            host: the same pair as (H, W, 3) float arrays, for the sgbm initializer (else it
                downloads the phase-1 pair).
            timings: if given, gets 'sgbm_init' (seconds) with initializer sgbm.

        Returns:
            disparity (phase-1 px), occlusion probability and |last RRU update| (phase-1 px),
            (1, 1, h1, w1) each, (h1, w1) = phase1_shape(H, W, phase1_width);
            upsample_phase1 brings them to (H, W) and full-resolution px, as phase 2 starts.
        """
        timings = {} if timings is None else timings
        cfg = self.config
        h, w = left.shape[-2:]
        size = phase1_shape(h, w, cfg.phase1_width)
        if size != (h, w):
            small_l, small_r = (F.interpolate(x, size=size, mode='bilinear', antialias=True,
                                              align_corners=False) for x in (left, right))
        else:
            small_l, small_r = left, right
        return self._phase1(small_l, small_r, max_disparity=cfg.max_disparity
                            * small_l.shape[-1] / w, timings=timings, host=host)

    def _phase1(self, left: torch.Tensor, right: torch.Tensor, max_disparity: float,
                timings: dict[str, float], host: tuple[np.ndarray, np.ndarray] | None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        cfg = self.config
        if cfg.initializer == 'sgbm':
            t = time.perf_counter()
            d0, o0 = self._sgbm_init(left, right, max_disparity, host)
            timings['sgbm_init'] = time.perf_counter() - t
            # Phase 1 is one pass over the whole (small) pair, as the network's own.
            warped, in_view = warp_by_disparity(right, d0)
            d, o, u = self._refine_whole(left, warped, d0, o0, cfg.phase1_iterations)
            if cfg.sgbm_guard == 'photometric':
                d, u = guard_sgbm(left, right, d0, o0, d, u, cfg.sgbm_guard_margin, warped,
                                  in_view)
            return d, o, u
        padder = InputPadder(*left.shape[-2:], multiple=SIZE_MULTIPLE)
        outs = self.runner.phase1(padder.pad(left), padder.pad(right), cfg.phase1_iterations)
        return tuple(padder.unpad(x) for x in outs)

    def _sgbm_init(self, left: torch.Tensor, right: torch.Tensor, max_disparity: float,
                   host: tuple[np.ndarray, np.ndarray] | None
                   ) -> tuple[torch.Tensor, torch.Tensor]:
        """SGBM on the phase-1 pair, on host arrays (`host` resized to the phase-1 size, or
        the pair downloaded when there is none); disparity and occlusion are uploaded once."""
        num = int(np.ceil(max(max_disparity, 16) / 16.0)) * 16
        if self._sgbm is None or self._sgbm.config.max_disparity != num:
            # no strict-uniqueness pass: only SGBM's disparity and occlusion are used here
            self._sgbm = SgbmBackend(SgbmConfig(max_disparity=num, strict_uniqueness_ratio=0))
        h, w = left.shape[-2:]
        if host is None:
            pair = [x[0].permute(1, 2, 0).float().cpu().numpy() for x in (left, right)]
        else:
            pair = [x if x.shape[:2] == (h, w) else
                    cv2.resize(x, (w, h), interpolation=cv2.INTER_AREA) for x in host]
        res = self._sgbm.infer(*pair)
        both = torch.from_numpy(np.stack([res.disparity, res.occlusion]))[None].to(self.device)
        return both[:, :1], both[:, 1:]

    def _refine_whole(self, left: torch.Tensor, warped: torch.Tensor, d_init: torch.Tensor,
                      o_init: torch.Tensor, iters: int
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """RRU + NLR over the whole image in one pass (padded to the network's multiple)."""
        padder = InputPadder(*left.shape[-2:], multiple=SIZE_MULTIPLE)
        outs = self.runner.refine(padder.pad(left), padder.pad(warped), padder.pad(d_init),
                                  padder.pad(o_init), iters)
        return tuple(padder.unpad(x) for x in outs)

    def _refine_tiled(self, left: torch.Tensor, right: torch.Tensor, d_init: torch.Tensor,
                      o_init: torch.Tensor, u_init: torch.Tensor, iters: int,
                      timings: dict[str, float] | None = None
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, tuple[int, int],
                                 _Known | None]:
        """Phase 2: warp right by d_init, then per-patch RRU + NLR from zero residual, blended,
        then the phase2_guard (engine.guard) between the result and d_init / u_init.

        With phase2_tiles 'adaptive' only the phase2_fraction of tiles that engine.adaptive
        picks are refined; the others are d_init / o_init / u_init (the upsampled phase 1),
        blended with the same tile weights. Returns disparity, occlusion probability, the last
        RRU update (full-res px), (tiles refined, tiles) and, for adaptive phase 2, the
        confidence of the upsampled phase 1 with the tiles refined (_Known; else None);
        timings['phase2_guard'] gets the guard's seconds (part of phase 2's)."""
        cfg = self.config
        h, w = left.shape[-2:]
        warped, in_view = warp_by_disparity(right, d_init)
        plan = TilePlan(h, w, cfg.patch_size, cfg.patch_overlap)
        n = len(plan)
        known = None
        if cfg.phase2_tiles == 'adaptive':
            # engine.adaptive.tile_scores, with its confidence map kept for _confidence
            conf = confidence_map(left, warped, in_view, o_init, u_init)
            chosen = select_tiles(tile_means(plan, conf), cfg.phase2_fraction)
            known = _Known(conf, ())
        else:
            chosen = list(range(n))
        if not chosen:
            return d_init, o_init, u_init, (0, n), known
        boxes = None  # the guard's regions: all of the image, or the tiles refined
        if h <= cfg.patch_size and w <= cfg.patch_size:
            d, o, u = self._refine_whole(left, warped, d_init, o_init, iters)
            tiles = (1, 1)
        else:
            # disparity, occlusion and update blended together (the same weights per channel)
            blender = plan.blender(3, self.device)
            # A runner with one shape per graph (fixed_batch: TensorRT, static models) gets
            # the last batch padded to patch_batch with copies of its last patch, whose
            # outputs are dropped (engine.feeds).
            fixed = getattr(self.runner, 'fixed_batch', False)
            for start in range(0, len(chosen), cfg.patch_batch):
                idx = chosen[start:start + cfg.patch_batch]
                fed = idx + idx[-1:] * (cfg.patch_batch - len(idx)) if fixed else idx
                d, o, u = self.runner.refine(plan.split(left, fed), plan.split(warped, fed),
                                             plan.split(d_init, fed), plan.split(o_init, fed),
                                             iters)
                k = len(idx)
                blender.add(torch.cat([d[:k], o[:k], u[:k]], dim=1), idx)
            fill = len(chosen) < n
            if fill:
                d, o, u = blender.results([d_init, o_init, u_init])
            else:
                dou = blender.result()
                d, o, u = dou[:, :1], dou[:, 1:2], dou[:, 2:]
            tiles = (len(chosen), n)
            if fill:
                p = cfg.patch_size
                boxes = [(y, min(y + p, h), x, min(x + p, w))
                         for y, x in (plan.origins[i] for i in chosen)]
        # where phase 2 may differ from phase 1: the tiles refined (None: anywhere)
        known = known._replace(boxes=tuple(boxes)) if known is not None and boxes else None
        if cfg.phase2_guard == 'photometric':
            self._sync()
            t = time.perf_counter()
            weight = guard_weight(left, right, d_init, d, cfg.phase2_guard_margin, o_init,
                                  warped_init=warped, in_view_init=in_view, boxes=boxes,
                                  change_scale=cfg.phase2_guard_change)
            if boxes is None:
                d, u = blend(weight, d_init, d), blend(weight, u_init, u)
            else:  # the weight is 0 outside the boxes, where d, u are d_init, u_init
                d, u = _blend_in(boxes, weight, d_init, d), _blend_in(boxes, weight, u_init, u)
            self._sync()
            if timings is not None:
                timings['phase2_guard'] = time.perf_counter() - t
        return d, o, u, tiles, known


class _Known(NamedTuple):
    """The confidence map (1,1,H,W) of the upsampled phase 1 and the regions (y0, y1, x0, x1)
    outside which the final disparity, occlusion and update are phase 1's."""

    confidence: torch.Tensor
    boxes: tuple[tuple[int, int, int, int], ...]


_RESIDUAL_HALO = 2  # the 5x5 window of confidence_map's photometric residual


def _confidence_in(known: _Known, left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor,
                   occ: torch.Tensor, update: torch.Tensor) -> torch.Tensor:
    """confidence_map of the final maps: known.confidence, computed again over each box and
    the residual's window beyond it. Each box is warped against the whole right image with
    the sample coordinates of the whole image (warp_by_disparity's arithmetic), on a crop
    with one more window of margin, so the values are those of the whole image."""
    h, w = disp.shape[-2:]
    out = known.confidence.clone()
    k = _RESIDUAL_HALO
    for y0, y1, x0, x1 in known.boxes:
        # kept: the box + k (its pixels' residual windows reach the box); computed: + 2k
        ka, kb, la, lb = max(0, y0 - k), min(h, y1 + k), max(0, x0 - k), min(w, x1 + k)
        ya, yb, xa, xb = max(0, ka - k), min(h, kb + k), max(0, la - k), min(w, lb + k)
        box = (..., slice(ya, yb), slice(xa, xb))
        warped, in_view = _warp_crop(right, disp[box], ya, xa)
        part = confidence_map(left[box], warped, in_view, occ[box], update[box])
        out[..., ka:kb, la:lb] = part[..., ka - ya:kb - ya, la - xa:lb - xa]
    return out


def _warp_crop(right: torch.Tensor, disp: torch.Tensor, y0: int, x0: int
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """warp_by_disparity(right, full disparity) at the crop `disp` (1,1,h,w) whose top-left
    pixel is (y0, x0) of the image: the same grid values, the whole right image sampled."""
    _, _, h, w = right.shape
    disp = disp.float()
    hc, wc = disp.shape[-2:]
    xs = torch.arange(x0, x0 + wc, device=right.device, dtype=disp.dtype).view(1, 1, 1, wc)
    ys = torch.arange(y0, y0 + hc, device=right.device, dtype=disp.dtype).view(1, 1, hc, 1)
    u = xs - disp
    gx = 2.0 * u / max(w - 1, 1) - 1.0
    gy = (2.0 * ys / max(h - 1, 1) - 1.0).expand_as(gx)
    grid = torch.cat([gx, gy], dim=1).permute(0, 2, 3, 1)
    warped = F.grid_sample(right.float(), grid, mode='bilinear', padding_mode='zeros',
                           align_corners=True).to(right.dtype)
    return warped, ((u >= 0) & (u <= w - 1)).to(right.dtype)


def _blend_in(boxes: list[tuple[int, int, int, int]], weight: torch.Tensor, init: torch.Tensor,
              refined: torch.Tensor) -> torch.Tensor:
    """guard.blend(weight, init, refined) where the weight is 0 and refined is init outside
    `boxes`: init there, the blend inside (overlapping boxes write the same values)."""
    out = init.float().clone()
    for y0, y1, x0, x1 in boxes:
        box = (..., slice(y0, y1), slice(x0, x1))
        out[box] = blend(weight[box], init[box], refined[box])
    return out


def upsample_phase1(disp: torch.Tensor, occ: torch.Tensor, update: torch.Tensor,
                    size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Phase-1 maps (1,1,h1,W1) -> (1,1,H,W): disparity and last update bilinear and x W/W1
    (full-res px), occlusion probability bilinear."""
    return (resize_disparity(disp, size),
            F.interpolate(occ, size=size, mode='bilinear', align_corners=False),
            resize_disparity(update, size))
