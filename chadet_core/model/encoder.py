"""The depthwise encoder used, with the same structure, for the RGB image and the depth map."""
from __future__ import annotations

import torch
from torch import nn

from chadet_core.model.blocks import ConvNormAct, DepthwiseBlock, ExcitePlacement, InvertedResidual, Normalization


class DepthwiseEncoder(nn.Module):
    """A pyramid of depthwise blocks: one strided block per stage, then `blocks` stride-1 ones.
    `expansion` 1 is the paper's block (`DepthwiseBlock`), more an inverted residual
    (`InvertedResidual`) that widens the depthwise conv by that factor, its squeeze-excite where
    `excite` says.

    With `stem`, the first strided block is a dense 3x3 convolution instead, as in MobileNet
    and EfficientNet: a depthwise conv on 3 RGB channels (or the depth encoder's 9) keeps only
    that many filtered maps, each through a ReLU, so everything the network learns of the
    input at stride 2 passed through 3 (or 9) channels.

    Shapes: (B, C_in, H, W) -> list of (B, channels[k], H / 2^(k+1), W / 2^(k+1)), finest first.
    """

    def __init__(self, in_channels: int, channels: tuple[int, ...], blocks: int = 1,
                 norm: Normalization = "batch", expansion: int = 1, stem: bool = False,
                 excite: ExcitePlacement = "hidden") -> None:
        super().__init__()

        def block(cin: int, cout: int, stride: int = 1) -> nn.Module:
            if expansion == 1:
                return DepthwiseBlock(cin, cout, stride, norm)
            return InvertedResidual(cin, cout, stride, norm, expansion, excite)

        stages = []
        previous = in_channels
        for width in channels:
            first_is_stem = stem and not stages
            strided = ConvNormAct(previous, width, 3, norm, stride=2) if first_is_stem else block(previous, width, 2)
            stages.append(nn.Sequential(strided, *(block(width, width) for _ in range(blocks))))
            previous = width
        self.stages = nn.ModuleList(stages)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        features = []
        for stage in self.stages:
            x = stage(x)
            features.append(x)
        return features
