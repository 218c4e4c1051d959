"""Inverse warping of a neighbouring frame into frame t, the core of the photometric loss.

Every pixel of frame t is back-projected with its depth, moved into the source camera by the
relative pose and projected there; the source image is sampled bilinearly at that position.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from chadet_core.errors import UserInputError
from chadet_core.geometry.camera import backproject, project


def inverse_warp(
    source: torch.Tensor,
    depth: torch.Tensor,
    K: torch.Tensor,
    T_t_to_s: torch.Tensor,
    min_depth: float = 1e-3,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reconstruct frame t from a source frame s.

    Both frames come from the same camera, so one K serves for back-projection and projection.
    Gradients flow to `depth` and `T_t_to_s` (through the sampling positions) and to `source`.

    Args:
        source: (B, C, H, W) source image I_s.
        depth: (B, 1, H, W) depth of frame t, metres.
        K: (B, 3, 3) intrinsics of both frames.
        T_t_to_s: (B, 4, 4) rigid transform mapping points in camera t to camera s.
        min_depth: a point must be at least this far in front of camera s (metres) to count.
    Returns:
        warped: (B, C, H, W) I_{s->t}, the source sampled where each pixel of t lands.
        valid: (B, 1, H, W) bool, True where that position lies inside the source image
            (pixel centres [0, W-1] x [0, H-1], so bilinear sampling reads only real pixels) and
            the point is in front of camera s. Outside it `warped` holds border values.
    """
    b, _, h, w = depth.shape
    if source.shape[0] != b or source.shape[-2:] != (h, w):
        raise UserInputError(f"source image {tuple(source.shape)} does not match depth {tuple(depth.shape)}")
    if K.shape != (b, 3, 3) or T_t_to_s.shape != (b, 4, 4):
        raise UserInputError(f"expected K (B, 3, 3) and pose (B, 4, 4) for B={b}, got {tuple(K.shape)}, {tuple(T_t_to_s.shape)}")
    T = T_t_to_s.to(depth.dtype)
    points_t = backproject(depth, K).reshape(b, 3, h * w)
    points_s = T[:, :3, :3] @ points_t + T[:, :3, 3:]
    uv, z = project(points_s, K)
    u, v = uv[:, 0], uv[:, 1]
    valid = (z[:, 0] > min_depth) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    # align_corners=True puts -1 / +1 on the centres of the first / last pixel, matching the
    # pixel-centre convention of `geometry`.
    grid = torch.stack([2 * u / (w - 1) - 1, 2 * v / (h - 1) - 1], dim=-1).reshape(b, h, w, 2)
    warped = F.grid_sample(source, grid.to(source.dtype), mode="bilinear", padding_mode="border", align_corners=True)
    return warped, valid.reshape(b, 1, h, w)
