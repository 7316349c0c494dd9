"""Model configuration (frozen dataclass) and the named size profiles."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from orstereo_ros.errors import ConfigError


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of an ORStereo network.

    Attributes:
        fe_channels: feature channels at levels 0..4 (level i is 1/2^i of full width).
        bde_level: feature level of the base estimators BDE and BME: 4 (1/16, the paper's) or
            3 (1/8: twice the disparity resolution, 8x the cost volume).
        bde_max_disparity: disparity range of the base cost volume, full-res pixels.
        bde_groups: groups of the group-wise correlation volume.
        bde_channels: channels of the 3-D aggregation convolutions.
        bme_channels: channels of the occlusion encoder-decoder.
        rru_level: feature level of the RRU: 1 (1/2, the paper's; its residual reaches full
            resolution by x2 convex upsampling) or 2 (1/4, as RAFT-Stereo; a learned x4 convex
            upsampling, a quarter of the GRU's cost). corr_levels must be >= rru_level.
        hidden_dim: ConvGRU hidden state channels.
        context_dim: constant context channels.
        motion_dim: channels of the motion features (correlation, D, S_O) fed to the GRU.
        corr_radius: 1-D correlation radius at each of levels 1..4 (2r+1 taps).
        corr_levels: feature levels used by the multi-level correlation.
        nlr_channels: channels of the NLR module G (level 0 and its encoder).
        nlr_eps: epsilon of P and Q (paper: 1e-6).
        nlr_photometric: the NLR also sees the right image warped by D0 (our addition: the
            paper's G sees the left image and D0 only, so it cannot check D0 photometrically).
        nlr_gated: the NLR also predicts where D0 is wrong, a gate g in (0, 1), and applies
            D = D0 + g R_D (ours, after "Detect, Replace, Refine", Gidaris & Komodakis 2017);
            the gate is trained to flag pixels of D0 more than 1 px off.
        nlr_cost_radius: with nlr_photometric, the NLR also sees a full-resolution cost of
            its left features against the warped right features at whole-pixel shifts
            -r..r of D0 (ours: the RRU matches at 1/2 resolution and coarser only; 0: off).
    """

    fe_channels: tuple[int, int, int, int, int] = (8, 16, 24, 48, 64)
    bde_level: int = 4
    bde_max_disparity: int = 256
    bde_groups: int = 8
    bde_channels: int = 16
    bme_channels: int = 32
    rru_level: int = 1
    hidden_dim: int = 32
    context_dim: int = 16
    motion_dim: int = 32
    corr_radius: int = 4
    corr_levels: tuple[int, ...] = (1, 2, 3, 4)
    nlr_channels: int = 16
    nlr_eps: float = 1e-6
    nlr_photometric: bool = False
    nlr_gated: bool = False
    nlr_cost_radius: int = 0

    def __post_init__(self) -> None:
        if len(self.fe_channels) != 5 or min(self.fe_channels) < 1:
            raise ConfigError(f'fe_channels must be 5 positive ints, got {self.fe_channels}')
        if self.bde_level not in (3, 4):
            raise ConfigError(f'bde_level must be 3 or 4, got {self.bde_level}')
        if self.bde_max_disparity < 16 or self.bde_max_disparity % 16:
            raise ConfigError(f'bde_max_disparity must be a positive multiple of 16, got '
                              f'{self.bde_max_disparity}')
        base_channels = self.fe_channels[self.bde_level]
        if base_channels % self.bde_groups:
            raise ConfigError(f'fe_channels[{self.bde_level}]={base_channels} must divide into '
                              f'bde_groups={self.bde_groups}')
        if self.rru_level not in (1, 2):
            raise ConfigError(f'rru_level must be 1 or 2, got {self.rru_level}')
        allowed = set(range(self.rru_level, 5))
        if not set(self.corr_levels) <= allowed or not self.corr_levels:
            raise ConfigError(f'corr_levels must be a subset of {self.rru_level}..4 (rru_level '
                              f'{self.rru_level}), got {self.corr_levels}')
        if self.corr_radius < 1:
            raise ConfigError(f'corr_radius must be >= 1, got {self.corr_radius}')
        if self.nlr_cost_radius < 0 or (self.nlr_cost_radius and not self.nlr_photometric):
            raise ConfigError('nlr_cost_radius must be >= 0, and needs nlr_photometric; got '
                              f'{self.nlr_cost_radius} (nlr_photometric={self.nlr_photometric})')

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (tuples as lists), for checkpoints."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Inverse of to_dict; unknown keys are an error."""
        names = {f.name for f in fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ConfigError(f'unknown model config keys {sorted(unknown)}')
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


# Named profiles: 'small' trains on a 2-core CPU; 'base' is for GPUs. Both have the paper's NLR.
MODEL_PROFILES: dict[str, ModelConfig] = {
    'small': ModelConfig(),
    'base': ModelConfig(fe_channels=(16, 32, 48, 96, 128), bde_channels=32, bme_channels=64,
                        hidden_dim=96, context_dim=64, motion_dim=96, nlr_channels=32),
    # 'small' with the gated, photometric NLR (ours, experimental: see docs/MODEL_CARD.md).
    'small_gated': ModelConfig(nlr_photometric=True, nlr_gated=True),
}


def get_profile(name: str) -> ModelConfig:
    """Look up a named profile."""
    try:
        return MODEL_PROFILES[name]
    except KeyError:
        raise ConfigError(f'unknown model profile {name!r}; expected one of '
                          f'{sorted(MODEL_PROFILES)}') from None
