"""Convolutional building blocks shared by the encoders, the decoder and the upsampler."""
from __future__ import annotations

import torch
from torch import nn


class SqueezeExcite(nn.Module):
    """Channel re-weighting from global context (Hu et al. 2018).

    Shapes: (B, C, H, W) -> (B, C, H, W).
    """

    def __init__(self, channels: int, reduction: int = 4) -> None:
        super().__init__()
        hidden = max(4, channels // reduction)
        self.fc1 = nn.Conv2d(channels, hidden, 1)
        self.fc2 = nn.Conv2d(hidden, channels, 1)
        # With as few as 4 hidden units, PyTorch's default init can leave all of them below zero
        # for every image (the pooled input barely varies), and a dead ReLU never trains.
        nn.init.constant_(self.fc1.bias, 1.0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = x.mean(dim=(2, 3), keepdim=True)
        return x * torch.sigmoid(self.fc2(torch.relu(self.fc1(s))))


class DepthwiseBlock(nn.Module):
    """Encoder block: 3x3 depthwise conv -> 1x1 pointwise conv -> squeeze-and-excite.

    A residual is added when input and output shapes agree (stride 1, same width).
    Shapes: (B, C_in, H, W) -> (B, C_out, H / stride, W / stride).
    """

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1) -> None:
        super().__init__()
        self.depthwise = nn.Conv2d(in_channels, in_channels, 3, stride, 1, groups=in_channels)
        self.pointwise = nn.Conv2d(in_channels, out_channels, 1)
        self.excite = SqueezeExcite(out_channels)
        self.residual = stride == 1 and in_channels == out_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.depthwise(x).relu_()
        y = self.excite(self.pointwise(y).relu_())
        return x + y if self.residual else y


class ResidualRefine(nn.Module):
    """Residual correction: x + dw3x3(x), then + conv(x) (the decoder's feature refinement).

    `kernel` is the regular conv's size: 3 in the decoder stage, 1 in the upsample layer.
    Shapes: (B, C, H, W) -> (B, C, H, W).
    """

    def __init__(self, channels: int, kernel: int = 3) -> None:
        super().__init__()
        self.depthwise = nn.Conv2d(channels, channels, 3, 1, 1, groups=channels)
        self.conv = nn.Conv2d(channels, channels, kernel, 1, kernel // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.depthwise(x).relu_()
        return x + self.conv(x).relu_()
