"""Convolutional building blocks shared by the encoders, the decoder and the upsampler.

Every convolution that feeds a non-linearity is followed by a BatchNorm. The paper names no
normalisation; without one, PyTorch's default initialisation shrinks the signal at every layer,
and after the ~40 layers between the coarsest decoder stage and the output the gradient there
was 1e-10, below Adam's eps (`chadet_core.training.health`). BatchNorm rather than LayerNorm or
GroupNorm because at inference it folds into the convolution before it (`fold_batchnorm_`: free
on the CPU and in ONNX), as in LeViT and EfficientViT, the lightweight hybrids CHADET's decoder
resembles.
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval


def init_conv_(module: nn.Module) -> None:
    """He (fan-out) initialisation of every convolution, Xavier of every linear layer below
    `module`, zero biases: unit-variance activations through ReLU layers, so signal and gradient reach both
    ends of the network (PyTorch's default scales each layer's variance by about 1/3)."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.Linear):
            # Xavier, not ViT's 0.02: with head widths of 8-32 that made the keys so small that
            # the softmax was uniform and the query (the depth branch's only way to the output)
            # got almost no gradient.
            nn.init.xavier_uniform_(m.weight)
            nn.init.zeros_(m.bias)


def fold_batchnorm_(module: nn.Module) -> nn.Module:
    """Fold every BatchNorm that directly follows a (transposed) convolution in an nn.Sequential
    into that convolution, in place, and return `module`. For inference only (eval statistics):
    the output is unchanged up to float rounding and every folded BatchNorm pass disappears.
    BatchNorms that follow no convolution (before the attention) stay."""
    for parent in list(module.modules()):
        if not isinstance(parent, nn.Sequential):
            continue
        for i in range(len(parent) - 1):
            conv, norm = parent[i], parent[i + 1]
            if isinstance(conv, (nn.Conv2d, nn.ConvTranspose2d)) and isinstance(norm, nn.BatchNorm2d):
                parent[i] = fuse_conv_bn_eval(conv.eval(), norm.eval(), transpose=isinstance(conv, nn.ConvTranspose2d))
                parent[i + 1] = nn.Identity()
    return module


class SqueezeExcite(nn.Module):
    """Channel re-weighting from global context (Hu et al. 2018).

    Shapes: (B, C, H, W) -> (B, C, H, W).
    """

    def __init__(self, channels: int, reduction: int = 4) -> None:
        super().__init__()
        hidden = max(4, channels // reduction)
        self.fc1 = nn.Conv2d(channels, hidden, 1)
        self.fc2 = nn.Conv2d(hidden, channels, 1)

    def reset_parameters(self) -> None:
        """Hidden units start active (bias 1): with as few as 4, a random init can leave all of
        them below zero for every image (the pooled input barely varies), and a dead ReLU never
        trains. Call after `init_conv_`."""
        nn.init.constant_(self.fc1.bias, 1.0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = x.mean(dim=(2, 3), keepdim=True)
        return x * torch.sigmoid(self.fc2(torch.relu(self.fc1(s))))


class DropPath(nn.Module):
    """Stochastic depth (Huang et al. 2016, as in timm): in training, a residual branch is
    dropped for a random `rate` of the samples and scaled by 1 / (1 - rate) for the others;
    the identity at inference.

    Shapes: (B, ...) -> (B, ...).
    """

    def __init__(self, rate: float = 0.0) -> None:
        super().__init__()
        self.rate = rate

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.rate == 0.0:
            return x
        keep = torch.rand((x.shape[0],) + (1,) * (x.ndim - 1), device=x.device) >= self.rate
        return x * keep.to(x.dtype) / (1.0 - self.rate)


class ConvNormAct(nn.Sequential):
    """conv -> norm -> ReLU. Shapes: (B, C_in, H, W) -> (B, C_out, H / stride, W / stride)."""

    def __init__(self, in_channels: int, out_channels: int, kernel: int, stride: int = 1, groups: int = 1) -> None:
        super().__init__(
            nn.Conv2d(in_channels, out_channels, kernel, stride, kernel // 2, groups=groups, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )


class DepthwiseBlock(nn.Module):
    """Encoder block: 3x3 depthwise conv -> 1x1 pointwise conv -> squeeze-and-excite.

    A residual is added when input and output shapes agree (stride 1, same width).
    Shapes: (B, C_in, H, W) -> (B, C_out, H / stride, W / stride).
    """

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1) -> None:
        super().__init__()
        self.depthwise = ConvNormAct(in_channels, in_channels, 3, stride, groups=in_channels)
        self.pointwise = ConvNormAct(in_channels, out_channels, 1)
        self.excite = SqueezeExcite(out_channels)
        self.residual = stride == 1 and in_channels == out_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.excite(self.pointwise(self.depthwise(x)))
        return x + y if self.residual else y


class ResidualRefine(nn.Module):
    """Residual correction: x + dw3x3(x), then + conv(x) (the decoder's feature refinement).

    `kernel` is the regular conv's size: 3 in the decoder stage, 1 in the upsample layer.
    Shapes: (B, C, H, W) -> (B, C, H, W).
    """

    def __init__(self, channels: int, kernel: int = 3) -> None:
        super().__init__()
        self.depthwise = ConvNormAct(channels, channels, 3, groups=channels)
        self.conv = ConvNormAct(channels, channels, kernel)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.depthwise(x)
        return x + self.conv(x)
