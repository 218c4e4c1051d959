"""3D positional encoding: back-projected pixel rays scaled by the quasi-dense depth (after
KBNet's calibrated back-projection), embedded and added to the RGBD feature."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from chadet_core.geometry.camera import backproject, scale_intrinsics

def downsample_valid_mean(depth: torch.Tensor, stride: int) -> torch.Tensor:
    """Mean of the non-zero depths in each stride x stride cell; 0 where the cell is empty.

    Shapes: (B, 1, H, W) -> (B, 1, H / stride, W / stride); H, W divisible by stride.
    """
    if stride == 1:
        return depth
    total = F.avg_pool2d(depth, stride)
    count = F.avg_pool2d((depth > 0).to(depth.dtype), stride)
    return torch.where(count > 0, total / count.clamp(min=1e-12), torch.zeros_like(total))


def feature_points(depth: torch.Tensor, K: torch.Tensor, stride: int) -> torch.Tensor:
    """Camera-frame xyz of each feature pixel at `stride`, with K rescaled to that grid.

    Args:
        depth: (B, 1, H, W) metres at input resolution (0 = unknown).
        K: (B, 3, 3) intrinsics of the input.
    Returns:
        (B, 3, H / stride, W / stride) metres; 0 where the depth is unknown.
    """
    coarse = downsample_valid_mean(depth, stride)
    return backproject(coarse, scale_intrinsics(K, 1.0 / stride, 1.0 / stride))


class PositionalEncoding3D(nn.Module):
    """Embeds [xyz / max_depth, known] with a 1x1 conv.

    Shapes: depth (B, 1, H, W), K (B, 3, 3) -> (B, channels, H / stride, W / stride).
    """

    def __init__(self, channels: int, stride: int, max_depth: float) -> None:
        super().__init__()
        self.stride, self.max_depth = stride, max_depth
        self.embed = nn.Conv2d(4, channels, 1)

    def forward(self, depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        xyz = feature_points(depth, K, self.stride)
        known = (xyz[:, 2:3] > 0).to(xyz.dtype)
        return self.embed(torch.cat([xyz / self.max_depth, known], dim=1))
