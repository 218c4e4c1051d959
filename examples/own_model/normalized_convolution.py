"""A depth-completion network written outside CHADET-Viz, to show the contract any model meets to
run beside CHADET (`chadet-viz eval --ckpt`, `chadet-viz folder --compare`).

The contract: a `torch.nn.Module` whose `forward(image, sparse, K)` takes image (B, 3, H, W) in
[0, 1], sparse depth (B, 1, H, W) in metres (0 = missing) and intrinsics K (B, 3, 3), and returns
metric depth (B, 1, H, W), finite and non-negative. A factory with no arguments builds it:

    PYTHONPATH=examples/own_model chadet-viz eval --dataset synthetic-street \\
        --ckpt normalized_convolution:build --ckpt pullpush

or, through this folder's hubconf.py (torch.hub's own entry-point file):

    chadet-viz eval --dataset synthetic-street --ckpt examples/own_model:normalized_convolution

This one learns nothing: multi-scale normalised convolution (Knutsson and Westin 1993), each pixel
the mean of the points in the smallest of a few windows that holds any (or of all the frame's
points), the points kept as measured. A learned network loads its weights in its factory instead.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class NormalizedConvolution(nn.Module):
    """Shapes: image (B, 3, H, W), sparse (B, 1, H, W) metres, K (B, 3, 3) -> depth (B, 1, H, W)
    metres (0 only for a frame without any point)."""

    def __init__(self, windows: tuple[int, ...] = (5, 11, 23, 47, 95)) -> None:
        super().__init__()
        self.windows = windows

    def forward(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        valid = (sparse > 0).to(sparse.dtype)
        depth = torch.where(valid > 0, sparse, torch.zeros_like(sparse))
        filled = valid > 0
        for window in self.windows:
            total, count = _box_sum(sparse * valid, window), _box_sum(valid, window)
            here = (count > 0.5) & ~filled
            depth = torch.where(here, total / count.clamp(min=1e-12), depth)
            filled = filled | here
        # Pixels no window reached take the mean of all the frame's points.
        mean = (sparse * valid).sum(dim=(1, 2, 3), keepdim=True) / valid.sum(dim=(1, 2, 3), keepdim=True).clamp(min=1)
        return torch.where(filled, depth, mean.expand_as(depth))


def _box_sum(x: torch.Tensor, window: int) -> torch.Tensor:
    """Sum over the window x window box centred on each pixel (odd `window`; zeros outside the
    image), from an integral image: the same cost for any window. In float64, since the
    difference of two large running sums would lose float32's digits."""
    r = window // 2
    integral = F.pad(x.double(), (r + 1, r, r + 1, r)).cumsum(-1).cumsum(-2)
    box = (integral[..., window:, window:] - integral[..., :-window, window:]
           - integral[..., window:, :-window] + integral[..., :-window, :-window])
    return box.to(x.dtype)


def build() -> NormalizedConvolution:
    """The entry point: `--ckpt normalized_convolution:build`."""
    return NormalizedConvolution()
