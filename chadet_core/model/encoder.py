"""The depthwise encoder used, with the same structure, for the RGB image and the depth map."""
from __future__ import annotations

import torch
from torch import nn

from chadet_core.model.blocks import DepthwiseBlock


class DepthwiseEncoder(nn.Module):
    """A pyramid of depthwise blocks (`DepthwiseBlock`): one strided block per stage, then
    `blocks` stride-1 ones.

    Shapes: (B, C_in, H, W) -> list of (B, channels[k], H / 2^(k+1), W / 2^(k+1)), finest first.
    """

    def __init__(self, in_channels: int, channels: tuple[int, ...], blocks: int = 1) -> None:
        super().__init__()
        stages = []
        previous = in_channels
        for width in channels:
            stages.append(nn.Sequential(DepthwiseBlock(previous, width, 2),
                                        *(DepthwiseBlock(width, width) for _ in range(blocks))))
            previous = width
        self.stages = nn.ModuleList(stages)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        features = []
        for stage in self.stages:
            x = stage(x)
            features.append(x)
        return features
