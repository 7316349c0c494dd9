"""StereoEngine: the two-phase ORStereo inference (numpy in, numpy out), DESIGN.md §1.

Phase 1 runs the full network on the pair resized to `phase1_width` (inputs no wider stop
here). Phase 2 upsamples D (x W/W1) and O to full size, warps the full-size right image by D,
tiles left / warped right / D / O into `patch_size` patches with `patch_overlap`, runs FE +
RRU + NLR per patch in batches of `patch_batch`, and blends the overlaps.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from orstereo_ros.engine import BACKENDS
from orstereo_ros.engine.confidence import ConfidenceScales
from orstereo_ros.engine.result import StereoResult, check_pair, to_rgb_float
from orstereo_ros.engine.sgbm import SgbmBackend, SgbmConfig
from orstereo_ros.engine.tiling import InputPadder, TilePlan
from orstereo_ros.errors import CheckpointError, ConfigError
from orstereo_ros.model.checkpoint import load_checkpoint
from orstereo_ros.model.orstereo import SIZE_MULTIPLE, ORStereo, ORStereoOutput
from orstereo_ros.model.warp import resize_disparity, warp_by_disparity

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / 'weights'
DEFAULT_WEIGHTS = 'orstereo_small.safetensors'
PRECISIONS = {'fp32': torch.float32, 'fp16': torch.float16, 'bf16': torch.bfloat16}
INITIALIZERS = ('network', 'sgbm')


def default_weights_path() -> Path:
    """The shipped weights: orstereo_ros/weights/ inside the installed package (only there)."""
    return WEIGHTS_DIR / DEFAULT_WEIGHTS


@dataclass(frozen=True)
class EngineConfig:
    """Inference settings (all changeable between frames with `StereoEngine.configure`).

    Attributes:
        phase1_width: width of the phase-1 pass; narrower inputs run phase 1 only.
        patch_size: phase-2 patch side, a multiple of 32.
        patch_overlap: overlap between neighbouring patches, pixels.
        phase1_iterations, phase2_iterations: RRU iterations in each phase.
        patch_batch: patches per forward in phase 2 (bounds peak memory).
        two_phase: False stops after phase 1 and upsamples (the phase-1-only baseline).
        initializer: 'sgbm' (OpenCV SGBM on the phase-1 pair, then refined by RRU + NLR; the
            default, DESIGN.md §5) or 'network' (the network's own BDE + BME).
        max_disparity: full-resolution disparity range for the sgbm initializer.
    """

    phase1_width: int = 1024
    patch_size: int = 512
    patch_overlap: int = 32
    phase1_iterations: int = 4
    phase2_iterations: int = 4
    patch_batch: int = 4
    two_phase: bool = True
    initializer: str = 'sgbm'
    max_disparity: int = 256

    def __post_init__(self) -> None:
        if self.phase1_width < 64 or self.phase1_width % SIZE_MULTIPLE:
            raise ConfigError(f'phase1_width must be a multiple of {SIZE_MULTIPLE} and >= 64, '
                              f'got {self.phase1_width}')
        if self.patch_size < 64 or self.patch_size % SIZE_MULTIPLE:
            raise ConfigError(f'patch_size must be a multiple of {SIZE_MULTIPLE} and >= 64, '
                              f'got {self.patch_size}')
        if not 0 <= self.patch_overlap <= self.patch_size // 2:
            raise ConfigError(f'patch_overlap must be in [0, patch_size/2={self.patch_size // 2}]'
                              f', got {self.patch_overlap}')
        for name in ('phase1_iterations', 'phase2_iterations', 'patch_batch'):
            if getattr(self, name) < 1:
                raise ConfigError(f'{name} must be >= 1, got {getattr(self, name)}')
        if self.initializer not in INITIALIZERS:
            raise ConfigError(f'initializer must be one of {INITIALIZERS}, got '
                              f'{self.initializer!r}')
        if self.max_disparity < 1:
            raise ConfigError(f'max_disparity must be >= 1, got {self.max_disparity}')


def resolve_device(device: str) -> torch.device:
    """'auto' | 'cuda' | 'cuda:N' | 'cpu' -> torch.device (auto falls back to CPU)."""
    if device == 'auto':
        return torch.device('cuda' if torch.cuda.is_available() else 'cpu')
    if device.startswith('cuda') and not torch.cuda.is_available():
        raise ConfigError(f'device {device!r} requested but CUDA is not available')
    if not (device == 'cpu' or device.startswith('cuda')):
        raise ConfigError(f"device must be 'auto', 'cpu' or 'cuda[:N]', got {device!r}")
    return torch.device(device)


class StereoEngine:
    """Owns the model, device, precision and the two-phase procedure."""

    def __init__(self, model: ORStereo, config: EngineConfig | None = None,
                 device: str = 'auto', precision: str = 'fp32', name: str = 'orstereo') -> None:
        if precision not in PRECISIONS:
            raise ConfigError(f'precision must be one of {sorted(PRECISIONS)}, got {precision!r}')
        self.name = name
        self.config = config or EngineConfig()
        self.device = resolve_device(device)
        # Reduced precision only on CUDA; on CPU the engine runs fp32.
        self.precision = precision if self.device.type == 'cuda' else 'fp32'
        self.model = model.to(self.device).eval()
        self._sgbm: SgbmBackend | None = None

    @classmethod
    def from_checkpoint(cls, path: str | Path | None = None, **kwargs: Any) -> StereoEngine:
        """Load weights (default: the shipped ones) and build an engine."""
        path = Path(path) if path else default_weights_path()
        if not path.is_file():
            raise CheckpointError(f'weights file not found: {path}')
        model, _ = load_checkpoint(path)
        return cls(model, **kwargs)

    def configure(self, **changes: Any) -> None:
        """Change EngineConfig fields (validated) for the next frame."""
        self.config = replace(self.config, **changes)

    # numpy API ------------------------------------------------------------------------------
    def infer(self, left: np.ndarray, right: np.ndarray) -> StereoResult:
        """Rectified pair -> StereoResult at full resolution (see StereoBackend.infer)."""
        check_pair(left, right)
        t0 = time.perf_counter()
        lt = torch.from_numpy(np.ascontiguousarray(to_rgb_float(left).transpose(2, 0, 1)))
        rt = torch.from_numpy(np.ascontiguousarray(to_rgb_float(right).transpose(2, 0, 1)))
        lt, rt = lt[None].to(self.device), rt[None].to(self.device)
        disp, occ, update, timings = self._infer_parts(lt, rt)
        conf = self._confidence(lt, rt, disp, occ, update)
        out_d = disp[0, 0].float().cpu().numpy()
        out_o = occ[0, 0].float().cpu().numpy()
        out_c = conf[0, 0].float().cpu().numpy()
        timings['total'] = time.perf_counter() - t0
        return StereoResult(disparity=out_d, occlusion=out_o, timings=timings, confidence=out_c)

    @torch.inference_mode()
    def _confidence(self, left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor,
                    occ: torch.Tensor, update: torch.Tensor) -> torch.Tensor:
        """(1,1,H,W) confidence in [0, 1] (engine.confidence): (1 - occlusion probability)
        x exp(-|last RRU update| / s_u) x exp(-photometric residual / s_p), 0 where the
        match falls outside the right image. The residual is the 5x5 mean of
        |left - right warped by the final disparity| (channel mean)."""
        warped, in_view = warp_by_disparity(right, disp)
        residual = F.avg_pool2d((left - warped).abs().mean(dim=1, keepdim=True), 5, stride=1,
                                padding=2, count_include_pad=False)
        conf = (1.0 - occ.clamp(0.0, 1.0)) * torch.exp(-update.abs() / ConfidenceScales.update_px)
        conf = conf * torch.exp(-residual / ConfidenceScales.photometric)
        return (conf * in_view.float()).clamp(0.0, 1.0)

    # torch API ------------------------------------------------------------------------------
    def _sync(self) -> None:
        if self.device.type == 'cuda':
            torch.cuda.synchronize(self.device)

    def _autocast(self) -> Any:
        if self.precision == 'fp32':
            return torch.autocast(self.device.type, enabled=False)
        return torch.autocast(self.device.type, dtype=PRECISIONS[self.precision])

    @torch.inference_mode()
    def infer_torch(self, left: torch.Tensor, right: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:
        """(1,3,H,W) float [0,1] on self.device -> disparity, occlusion prob (1,1,H,W), timings."""
        disp, occ, _, timings = self._infer_parts(left, right)
        return disp, occ, timings

    @torch.inference_mode()
    def _infer_parts(self, left: torch.Tensor, right: torch.Tensor
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, float]]:
        """infer_torch, plus the size of the last RRU update (1,1,H,W), full-res px."""
        cfg = self.config
        h, w = left.shape[-2:]
        timings: dict[str, float] = {}
        t = time.perf_counter()
        if w > cfg.phase1_width:
            h1 = max(SIZE_MULTIPLE, int(round(h * cfg.phase1_width / w)))
            small_l = F.interpolate(left, size=(h1, cfg.phase1_width), mode='bilinear',
                                    antialias=True, align_corners=False)
            small_r = F.interpolate(right, size=(h1, cfg.phase1_width), mode='bilinear',
                                    antialias=True, align_corners=False)
        else:
            small_l, small_r = left, right
        d1, o1, u1 = self._phase1(small_l, small_r, max_disparity=cfg.max_disparity
                                  * small_l.shape[-1] / w, timings=timings)
        self._sync()
        timings['phase1'] = time.perf_counter() - t
        if small_l.shape[-1] == w:
            return d1, o1, u1, timings
        t = time.perf_counter()
        d_up = resize_disparity(d1, (h, w))
        o_up = F.interpolate(o1, size=(h, w), mode='bilinear', align_corners=False)
        if not cfg.two_phase:
            u_up = resize_disparity(u1, (h, w))
            self._sync()
            timings['upsample'] = time.perf_counter() - t
            return d_up, o_up, u_up, timings
        disp, occ, update = self._refine_tiled(left, right, d_up, o_up, cfg.phase2_iterations)
        self._sync()
        timings['phase2'] = time.perf_counter() - t
        return disp, occ, update, timings

    def _phase1(self, left: torch.Tensor, right: torch.Tensor, max_disparity: float,
                timings: dict[str, float]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        cfg = self.config
        if cfg.initializer == 'sgbm':
            t = time.perf_counter()
            d0, o0 = self._sgbm_init(left, right, max_disparity)
            timings['sgbm_init'] = time.perf_counter() - t
            return self._refine_tiled(left, right, d0, o0, cfg.phase1_iterations)
        padder = InputPadder(*left.shape[-2:], multiple=SIZE_MULTIPLE)
        with self._autocast():
            out = self.model(padder.pad(left), padder.pad(right), iters=cfg.phase1_iterations)
        return (padder.unpad(out.disparity).float(), padder.unpad(out.occlusion_prob).float(),
                padder.unpad(_last_update(out, out.disparity.shape[-2:])))

    def _sgbm_init(self, left: torch.Tensor, right: torch.Tensor, max_disparity: float
                   ) -> tuple[torch.Tensor, torch.Tensor]:
        num = int(np.ceil(max(max_disparity, 16) / 16.0)) * 16
        if self._sgbm is None or self._sgbm.config.max_disparity != num:
            # no strict-uniqueness pass: only SGBM's disparity and occlusion are used here
            self._sgbm = SgbmBackend(SgbmConfig(max_disparity=num, strict_uniqueness_ratio=0))
        to_np = [(x[0].permute(1, 2, 0).float().cpu().numpy() * 255 + 0.5).astype(np.uint8)
                 for x in (left, right)]
        res = self._sgbm.infer(*to_np)
        d = torch.from_numpy(res.disparity)[None, None].to(self.device)
        o = torch.from_numpy(res.occlusion)[None, None].to(self.device)
        return d, o

    def _refine_tiled(self, left: torch.Tensor, right: torch.Tensor, d_init: torch.Tensor,
                      o_init: torch.Tensor, iters: int
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Warp right by d_init, then per-patch RRU + NLR from zero residual, blended.
        Returns disparity, occlusion probability and the last RRU update (full-res px)."""
        cfg = self.config
        h, w = left.shape[-2:]
        warped, _ = warp_by_disparity(right, d_init)
        if h <= cfg.patch_size and w <= cfg.patch_size:
            # One patch holds the whole image: pad to the network's multiple, not to a patch.
            padder = InputPadder(h, w, multiple=SIZE_MULTIPLE)
            with self._autocast():
                out = self.model.refine(padder.pad(left), padder.pad(warped),
                                        padder.pad(d_init), padder.pad(o_init), iters=iters)
            return (padder.unpad(out.disparity).float(), padder.unpad(out.occlusion_prob).float(),
                    padder.unpad(_last_update(out, out.disparity.shape[-2:])))
        plan = TilePlan(h, w, cfg.patch_size, cfg.patch_overlap)
        blend_d = plan.blender(1, self.device)
        blend_o = plan.blender(1, self.device)
        blend_u = plan.blender(1, self.device)
        n = len(plan)
        for start in range(0, n, cfg.patch_batch):
            idx = list(range(start, min(n, start + cfg.patch_batch)))
            with self._autocast():
                out = self.model.refine(plan.split(left, idx), plan.split(warped, idx),
                                        plan.split(d_init, idx), plan.split(o_init, idx),
                                        iters=iters)
            blend_d.add(out.disparity.float(), idx)
            blend_o.add(out.occlusion_prob.float(), idx)
            blend_u.add(_last_update(out, out.disparity.shape[-2:]), idx)
        return blend_d.result(), blend_o.result(), blend_u.result()


def _last_update(out: ORStereoOutput, size: tuple[int, int]) -> torch.Tensor:
    """|disparity change of the last RRU iteration|, level-1 -> level-0 px, at `size`
    (zeros after a single iteration: there is no previous one to compare with)."""
    its = out.d1_iterations
    if len(its) < 2:
        return torch.zeros_like(out.disparity, dtype=torch.float32)
    step = (its[-1] - its[-2]).float().abs()
    return F.interpolate(step, size=size, mode='bilinear', align_corners=False) * 2.0


def _orstereo_factory(two_phase: bool, name: str):
    def factory(weights: str | None = None, device: str = 'auto', precision: str = 'fp32',
                phase1_width: int = 1024, patch_size: int = 512, patch_overlap: int = 32,
                rru_iterations: int | tuple[int, int] = 4, patch_batch: int = 4,
                max_disparity: int = 256, initializer: str = 'sgbm', **_: Any
                ) -> StereoEngine:
        n1, n2 = (rru_iterations, rru_iterations) if isinstance(rru_iterations, int) \
            else tuple(rru_iterations)
        cfg = EngineConfig(phase1_width=phase1_width, patch_size=patch_size,
                           patch_overlap=patch_overlap, phase1_iterations=n1,
                           phase2_iterations=n2, patch_batch=patch_batch, two_phase=two_phase,
                           initializer=initializer, max_disparity=max_disparity)
        return StereoEngine.from_checkpoint(weights or None, config=cfg, device=device,
                                            precision=precision, name=name)
    return factory


BACKENDS['orstereo'] = _orstereo_factory(True, 'orstereo')
BACKENDS['orstereo_phase1'] = _orstereo_factory(False, 'orstereo_phase1')
