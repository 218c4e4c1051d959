"""The depthwise encoder used, with the same structure, for the RGB image and the depth map."""
from __future__ import annotations

import torch
from torch import nn

from chadet_core.model.blocks import DepthwiseBlock, InvertedResidual, Normalization


class DepthwiseEncoder(nn.Module):
    """A pyramid of depthwise blocks: one strided block per stage, then `blocks` stride-1 ones.
    `expansion` 1 is the paper's block (`DepthwiseBlock`), more an inverted residual
    (`InvertedResidual`) that widens the depthwise conv by that factor.

    Shapes: (B, C_in, H, W) -> list of (B, channels[k], H / 2^(k+1), W / 2^(k+1)), finest first.
    """

    def __init__(self, in_channels: int, channels: tuple[int, ...], blocks: int = 1,
                 norm: Normalization = "batch", expansion: int = 1) -> None:
        super().__init__()

        def block(cin: int, cout: int, stride: int = 1) -> nn.Module:
            if expansion == 1:
                return DepthwiseBlock(cin, cout, stride, norm)
            return InvertedResidual(cin, cout, stride, norm, expansion)

        stages = []
        previous = in_channels
        for width in channels:
            layers = [block(previous, width, stride=2)]
            layers += [block(width, width) for _ in range(blocks)]
            stages.append(nn.Sequential(*layers))
            previous = width
        self.stages = nn.ModuleList(stages)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        features = []
        for stage in self.stages:
            x = stage(x)
            features.append(x)
        return features
