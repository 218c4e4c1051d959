"""Sparse-to-dense module (after KBNet, Wong and Soatto 2021): multi-scale min/max pooling of the
valid sparse depth, fused by 1x1 convolutions into a quasi-dense map and features."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _max_pool_rows(x: torch.Tensor, size: int) -> torch.Tensor:
    """Stride-1 'same' max pool along the last dim (padding counts as -inf)."""
    if torch.compiler.is_exporting():
        # max_pool1d specialises symbolic export sizes, so use a (1, size) 2-D pool; the explicit
        # -inf pad because ONNX MaxPool pads with the lowest finite float, which beats -inf.
        return F.max_pool2d(F.pad(x, (size // 2, size // 2), value=float("-inf")), (1, size), 1)
    shape = x.shape
    return F.max_pool1d(x.reshape(-1, 1, shape[-1]), size, 1, size // 2).reshape(shape)


def _max_pool_same(x: torch.Tensor, size: int) -> torch.Tensor:
    """Stride-1 'same' max pool with a size x size window, as two 1-D passes: O(2k), not O(k^2),
    and CPU max_pool1d is far faster than max_pool2d on one-channel maps."""
    x = _max_pool_rows(x, size)
    return _max_pool_rows(x.transpose(-1, -2), size).transpose(-1, -2)


def _nested_max_pools(x: torch.Tensor, sizes: tuple[int, ...]) -> dict[int, torch.Tensor]:
    """Max pools at every size, each grown from the next smaller one: a k2 window is a
    (k2 - k1 + 1) window of k1 windows, so the costs add up to the largest size, not the sum."""
    pools, done, current = {}, 1, x
    for size in sorted(set(sizes)):
        current = _max_pool_same(current, size - done + 1)
        pools[size], done = current, size
    return pools


def valid_min_max_pools(sparse: torch.Tensor, min_sizes: tuple[int, ...], max_sizes: tuple[int, ...]) -> torch.Tensor:
    """Min and max of the valid (> 0) depths in square windows; 0 where a window holds none.

    Empty pixels must not win a min-pool, so they enter as -inf in a max-pool of -depth.

    Args:
        sparse: (B, 1, H, W) metres, 0 = missing.
    Returns:
        (B, len(min_sizes) + len(max_sizes), H, W) metres, in the order of the sizes given.
    """
    valid = sparse > 0
    empty = torch.full_like(sparse, float("-inf"))
    mins = _nested_max_pools(torch.where(valid, -sparse, empty), min_sizes)
    maxs = _nested_max_pools(torch.where(valid, sparse, empty), max_sizes)
    stacked = torch.cat([-mins[k] for k in min_sizes] + [maxs[k] for k in max_sizes], dim=1)
    return torch.where(torch.isfinite(stacked), stacked, torch.zeros_like(stacked))


class SparseToDense(nn.Module):
    """Quasi-dense depth and features from sparse depth.

    The quasi-dense map is a per-pixel convex combination (softmax weights from 1x1 convs) of
    the sparse input and its non-empty pooled maps, so it stays within the observed depths and
    is 0 only where no point lies within the largest window.

    Shapes: sparse (B, 1, H, W) metres -> quasi_dense (B, 1, H, W) metres,
        features (B, out_channels, H, W).
    """

    def __init__(
        self,
        min_sizes: tuple[int, ...],
        max_sizes: tuple[int, ...],
        max_depth: float,
        out_channels: int = 8,
    ) -> None:
        super().__init__()
        self.min_sizes, self.max_sizes = tuple(min_sizes), tuple(max_sizes)
        self.max_depth = max_depth
        n_maps = 1 + len(self.min_sizes) + len(self.max_sizes)
        self.fuse = nn.Sequential(
            nn.Conv2d(2 * n_maps, 16, 1), nn.ReLU(inplace=True),
            nn.Conv2d(16, 16, 1), nn.ReLU(inplace=True),
        )
        self.weights = nn.Conv2d(16, n_maps, 1)
        self.features = nn.Conv2d(16, out_channels, 1)

    def forward(self, sparse: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        maps = torch.cat([sparse, valid_min_max_pools(sparse, self.min_sizes, self.max_sizes)], dim=1)
        present = maps > 0
        hidden = self.fuse(torch.cat([maps / self.max_depth, present.to(maps.dtype)], dim=1))
        logits = self.weights(hidden).masked_fill(~present, float("-inf"))
        any_present = present.any(dim=1, keepdim=True)
        # All-empty pixels would softmax to NaN; give them a dummy finite logit, then zero them.
        weights = torch.softmax(torch.where(any_present, logits, torch.zeros_like(logits)), dim=1)
        quasi_dense = (weights * maps).sum(dim=1, keepdim=True) * any_present
        return quasi_dense, self.features(hidden)


def fill_from_coarser(depth: torch.Tensor, strides: tuple[int, ...] = (32, 64, 128, 256, 512)) -> torch.Tensor:
    """Fill empty pixels (0) with the mean valid depth of the finest block around them that
    holds any, over blocks of each stride (a cheap, exportable nearest-region fill).

    Pixels still empty after the coarsest stride stay 0 (no valid depth within its block).

    Shapes: (B, 1, H, W) metres -> (B, 1, H, W) metres.
    """
    valid = (depth > 0).to(depth.dtype)
    filled = depth
    for stride in strides:
        # The block mean is a ratio of two pools, so how ceil_mode divides edge blocks cancels.
        total = F.avg_pool2d(depth * valid, stride, stride, ceil_mode=True)
        count = F.avg_pool2d(valid, stride, stride, ceil_mode=True)
        mean = total / count.clamp(min=1e-12)
        mean = F.interpolate(mean, scale_factor=float(stride), mode="nearest")[..., : depth.shape[-2], : depth.shape[-1]]
        filled = torch.where(filled > 0, filled, mean)
    return filled
