"""Tile plans: split an image into overlapping patches and blend them back (the inverse)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from orstereo_ros.engine.config import overlap_problem
from orstereo_ros.errors import ConfigError


def tile_starts(size: int, patch: int, overlap: int) -> list[int]:
    """Start offsets along one axis so that patches of `patch` with at least `overlap`
    overlap cover [0, size); the last patch ends exactly at `size` (size >= patch)."""
    if size <= patch:
        return [0]
    stride = patch - overlap
    starts = list(range(0, size - patch, stride))
    starts.append(size - patch)
    return starts


@dataclass(frozen=True)
class TilePlan:
    """Overlapping patches over an (H, W) image.

    Images smaller than a patch are padded (replicate) up to it by `split`, and `blend`
    crops back. Blending is a weighted average; with `taper`, weights fall linearly to a
    small value across the overlap band so seams are smooth (uniform weights otherwise).
    """

    height: int
    width: int
    patch: int
    overlap: int
    taper: bool = True

    def __post_init__(self) -> None:
        if self.patch < 1:
            raise ConfigError(f'patch size must be positive, got {self.patch}')
        reason = overlap_problem(self.patch, self.overlap) if self.overlap >= 0 else \
            f'patch_overlap: expected a value >= 0, got {self.overlap}'
        if reason is not None:
            raise ConfigError(reason)

    @property
    def padded_size(self) -> tuple[int, int]:
        return max(self.height, self.patch), max(self.width, self.patch)

    @property
    def origins(self) -> list[tuple[int, int]]:
        """(y, x) top-left corners in the padded image, row-major."""
        ph, pw = self.padded_size
        return [(y, x) for y in tile_starts(ph, self.patch, self.overlap)
                for x in tile_starts(pw, self.patch, self.overlap)]

    def __len__(self) -> int:
        return len(self.origins)

    def pad(self, image: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> padded to at least one patch in each axis."""
        ph, pw = self.padded_size
        if (ph, pw) == (self.height, self.width):
            return image
        return F.pad(image, (0, pw - self.width, 0, ph - self.height), mode='replicate')

    def split(self, image: torch.Tensor, indices: list[int] | None = None) -> torch.Tensor:
        """(1, C, H, W) -> (N, C, patch, patch) for the given tile indices (default all)."""
        padded = self.pad(image)
        origins = self.origins
        idx = range(len(origins)) if indices is None else indices
        p = self.patch
        return torch.cat([padded[:, :, y:y + p, x:x + p] for y, x in (origins[i] for i in idx)])

    def weight(self, device: torch.device | None = None, dtype: torch.dtype = torch.float32
               ) -> torch.Tensor:
        """(patch, patch) blending weight of one tile."""
        p = self.patch
        w1 = torch.ones(p, device=device, dtype=dtype)
        if self.taper and self.overlap > 0:
            ramp = torch.linspace(0.05, 1.0, self.overlap, device=device, dtype=dtype)
            w1[:self.overlap] = ramp
            w1[-self.overlap:] = ramp.flip(0)
        return w1[:, None] * w1[None, :]

    def coverage(self, device: torch.device | None = None) -> torch.Tensor:
        """(1, 1, *padded_size): the sum of every tile's weight at each pixel."""
        p = self.patch
        ph, pw = self.padded_size
        w = self.weight(device)
        total = torch.zeros(1, 1, ph, pw, device=device)
        for y, x in self.origins:
            total[0, 0, y:y + p, x:x + p] += w
        return total

    def blender(self, channels: int, device: torch.device | None = None) -> TileBlender:
        """An accumulator that `add`s processed tiles and returns the blended image."""
        return TileBlender(self, channels, device)


class TileBlender:
    """Accumulates weighted tiles; `result()` returns (1, C, H, W) cropped to the image."""

    def __init__(self, plan: TilePlan, channels: int, device: torch.device | None) -> None:
        ph, pw = plan.padded_size
        self.plan = plan
        self.sum = torch.zeros(1, channels, ph, pw, device=device)
        self.norm = torch.zeros(1, 1, ph, pw, device=device)
        self.w = plan.weight(device)
        self.added: list[int] = []  # tile indices added, in order (repeats kept)

    def add(self, tiles: torch.Tensor, indices: list[int]) -> None:
        """tiles: (N, C, patch, patch) for the given tile indices."""
        p = self.plan.patch
        origins = self.plan.origins
        for tile, i in zip(tiles, indices, strict=True):
            y, x = origins[i]
            self.sum[0, :, y:y + p, x:x + p] += tile.float() * self.w
            self.norm[0, :, y:y + p, x:x + p] += self.w
        self.added.extend(indices)

    def _coverage(self, y: int, x: int) -> torch.Tensor:
        """(1, 1, patch, patch): coverage() over the tile at (y, x) only, the same sums in the
        same order (the tiles that overlap it, in plan order)."""
        p = self.plan.patch
        total = torch.zeros(1, 1, p, p, device=self.norm.device)
        for ty, tx in self.plan.origins:
            ya, yb, xa, xb = max(y, ty), min(y, ty) + p, max(x, tx), min(x, tx) + p
            if ya < yb and xa < xb:
                total[0, 0, ya - y:yb - y, xa - x:xb - x] += \
                    self.w[ya - ty:yb - ty, xa - tx:xb - tx]
        return total

    def result(self, fill: torch.Tensor | None = None) -> torch.Tensor:
        """The blended image (1, C, H, W).

        Args:
            fill: (1, C, H, W) or None. The tiles that were not added count as tiles of
                `fill`, with the same weights, so a seam between an added tile and a filled
                one is tapered like any other; pixels that no added tile covers are `fill`
                exactly (computed over the added tiles only: the rest is a copy of fill).
        """
        if fill is None:
            out = self.sum / self.norm.clamp_min(1e-12)
            return out[:, :, :self.plan.height, :self.plan.width]
        return self.results([fill])[0]

    def results(self, fills: list[torch.Tensor]) -> list[torch.Tensor]:
        """result(fill) of the channels in parts: fills (1, C_i, H, W) with the C_i summing
        to the blender's channels -> their blended images (1, C_i, H, W)."""
        fills = [self.plan.pad(f).float() for f in fills]
        outs = [f.clone() for f in fills]
        p = self.plan.patch
        origins = self.plan.origins
        for i in dict.fromkeys(self.added):
            y, x = origins[i]
            box = (..., slice(y, y + p), slice(x, x + p))
            norm = self.norm[box]
            total = self._coverage(y, x)
            rest = (total - norm).clamp_min(0.0)
            c = 0
            for out, f in zip(outs, fills, strict=True):
                k = out.shape[1]
                part = f[box]
                out[box] = torch.where(norm > 0, (self.sum[:, c:c + k, y:y + p, x:x + p]
                                                  + part * rest) / total, part)
                c += k
        return [out[:, :, :self.plan.height, :self.plan.width] for out in outs]


@dataclass(frozen=True)
class InputPadder:
    """Pad (B, C, H, W) on the right/bottom to multiples of `multiple` (replicate); unpad."""

    height: int
    width: int
    multiple: int = 32

    @property
    def padding(self) -> tuple[int, int]:
        m = self.multiple
        return (-self.height) % m, (-self.width) % m

    def pad(self, x: torch.Tensor) -> torch.Tensor:
        ph, pw = self.padding
        return F.pad(x, (0, pw, 0, ph), mode='replicate') if ph or pw else x

    def unpad(self, x: torch.Tensor) -> torch.Tensor:
        return x[..., :self.height, :self.width]
