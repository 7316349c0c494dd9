"""FE: a five-level simplified-ResNet feature pyramid, levels 0..4 (level 4 = 1/16)."""

from __future__ import annotations

import torch
from torch import nn


def conv(cin: int, cout: int, stride: int = 1, k: int = 3) -> nn.Sequential:
    """Conv + LeakyReLU."""
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2), nn.LeakyReLU(0.1, inplace=True))


class ResidualBlock(nn.Module):
    """Two 3x3 convolutions with an identity shortcut."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, 1, 1)
        self.conv2 = nn.Conv2d(channels, channels, 3, 1, 1)
        self.act = nn.LeakyReLU(0.1, inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(x + self.conv2(self.act(self.conv1(x))))


class FeatureExtractor(nn.Module):
    """Image (B, 3, H, W) in [0, 1] -> features [F0 (H), F1 (H/2), .., F4 (H/16)]."""

    def __init__(self, channels: tuple[int, int, int, int, int]) -> None:
        super().__init__()
        c = channels
        self.level0 = conv(3, c[0])
        self.levels = nn.ModuleList(
            nn.Sequential(conv(c[i - 1], c[i], stride=2), ResidualBlock(c[i])) for i in range(1, 5))

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        x = self.level0(image - 0.5)
        feats = [x]
        for level in self.levels:
            x = level(x)
            feats.append(x)
        return feats
