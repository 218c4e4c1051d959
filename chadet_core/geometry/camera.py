"""Pinhole camera geometry shared by the model, the losses and the point clouds.

Convention: pixel (u, v) is the centre of column u, row v; K maps camera xyz to pixels.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch


def scale_intrinsics(K: torch.Tensor, sx: float, sy: float) -> torch.Tensor:
    """K for an image resized by (sx, sy), with pixel centres kept aligned.

    A feature pixel at stride r covers input pixels [u*r, (u+1)*r); its centre is u*r + (r-1)/2,
    so c' = (c + 0.5) * s - 0.5 rather than c * s.

    Args:
        K: (B, 3, 3).
        sx, sy: new width / old width, new height / old height.
    Returns:
        (B, 3, 3).
    """
    K = K.clone()
    K[:, 0, 0] *= sx
    K[:, 1, 1] *= sy
    K[:, 0, 2] = (K[:, 0, 2] + 0.5) * sx - 0.5
    K[:, 1, 2] = (K[:, 1, 2] + 0.5) * sy - 0.5
    return K


@lru_cache(maxsize=32)
def _pixel_grid(height: int, width: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    v, u = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype),
        torch.arange(width, device=device, dtype=dtype),
        indexing="ij",
    )
    return torch.stack([u, v, torch.ones_like(u)], dim=0).reshape(3, -1)


def pixel_grid(height: int, width: int, device: torch.device, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(3, H*W) homogeneous pixel coordinates [u, v, 1], cached per size and device."""
    if torch.compiler.is_exporting():
        # Exported sizes are symbolic (unhashable): build the grid in the graph.
        return _pixel_grid.__wrapped__(height, width, device, dtype)
    return _pixel_grid(height, width, torch.device(device), dtype)


def inverse_3x3(K: torch.Tensor) -> torch.Tensor:
    """Inverse of (B, 3, 3) matrices by the adjugate: plain tensor arithmetic, because ONNX has
    no matrix-inverse operator (used when exporting; eager code keeps torch.linalg.inv)."""
    a, b, c = K[:, 0, 0], K[:, 0, 1], K[:, 0, 2]
    d, e, f = K[:, 1, 0], K[:, 1, 1], K[:, 1, 2]
    g, h, i = K[:, 2, 0], K[:, 2, 1], K[:, 2, 2]
    cofactors = torch.stack([
        e * i - f * h, c * h - b * i, b * f - c * e,
        f * g - d * i, a * i - c * g, c * d - a * f,
        d * h - e * g, b * g - a * h, a * e - b * d,
    ], dim=1).reshape(-1, 3, 3)
    det = a * cofactors[:, 0, 0] + b * cofactors[:, 1, 0] + c * cofactors[:, 2, 0]
    return cofactors / det[:, None, None]


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Camera-frame points from a depth map: xyz = K^-1 [u, v, 1]^T * z.

    Args:
        depth: (B, 1, H, W) metres.
        K: (B, 3, 3) intrinsics of `depth`.
    Returns:
        (B, 3, H, W) xyz in metres (camera frame: x right, y down, z forward).
    """
    b, _, h, w = depth.shape
    K = K.to(depth.dtype)
    K_inv = inverse_3x3(K) if torch.compiler.is_exporting() else torch.linalg.inv(K)
    rays = K_inv @ pixel_grid(h, w, depth.device, depth.dtype)
    return (rays * depth.reshape(b, 1, h * w)).reshape(b, 3, h, w)


def project(points: torch.Tensor, K: torch.Tensor, eps: float = 1e-6) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixels of camera-frame points.

    Args:
        points: (B, 3, N) xyz.
        K: (B, 3, 3).
    Returns:
        uv (B, 2, N) and z (B, 1, N).
    """
    pix = K.to(points.dtype) @ points
    z = pix[:, 2:3]
    return pix[:, :2] / z.clamp(min=eps), z


def relative_pose(pose_t: np.ndarray, pose_s: np.ndarray) -> np.ndarray:
    """T_{t->s} = inv(P_s) P_t for (4, 4) camera-to-world poses: maps camera-t points into camera s."""
    return np.linalg.inv(pose_s) @ pose_t
