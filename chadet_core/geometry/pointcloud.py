"""Coloured point clouds back-projected from a depth map, thinned to a point budget.

A 1216x352 depth map back-projects to ~430k points, far more than a viewer needs and ~6 MB a
frame in a recording. The cloud is thinned in two steps: a regular pixel grid first (cheap, and
enough to keep ~2x the budget), then open3d's voxel grid, which evens out the density (near
the camera a depth map is much denser than far away) and averages colours per voxel.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from chadet_core.atomic import atomic_write
from chadet_core.errors import UserInputError
from chadet_core.geometry.camera import backproject

#: Aim the voxel size at this fraction of the budget, so the estimate usually lands under it.
_TARGET_FILL = 0.85
#: A plane crosses a cube of edge v in 1.5 v^2 on average (over orientations), not v^2.
_CUBE_SECTION = 1.5


@dataclass
class PointCloud:
    """Points in metres and their colours.

    Attributes:
        positions: (N, 3) float32, in the world frame when a pose was given, else the camera's.
        colors: (N, 3) uint8 RGB.
        voxel_size: edge of the voxel grid that thinned the cloud (m); 0 when it was not thinned.
    """

    positions: np.ndarray
    colors: np.ndarray
    voxel_size: float = 0.0

    def __len__(self) -> int:
        return len(self.positions)

    def evenly_thinned(self, budget: int) -> "PointCloud":
        """At most `budget` points, every k-th one: a voxel-thinned cloud stays even, and this
        costs no second voxel pass."""
        if len(self) <= budget:
            return self
        keep = np.linspace(0, len(self) - 1, budget).round().astype(np.int64)
        return PointCloud(self.positions[keep], self.colors[keep], self.voxel_size)

    def save_ply(self, path: str | Path, overwrite: bool = False) -> None:
        """Write a binary .ply (atomically; an existing file only with `overwrite`)."""
        import open3d as o3d

        cloud = _to_open3d(self.positions, self.colors)

        def write(tmp: str) -> None:
            # open3d reports a short write (a full disk) as success, and reading the file back
            # gives the full count: check the size (double x, y, z and uchar r, g, b per point).
            written = o3d.io.write_point_cloud(tmp, cloud, format="ply")
            data = Path(tmp).read_bytes()
            header = data.find(b"end_header\n") + len(b"end_header\n")
            if not written or header < len(b"end_header\n") or len(data) != header + len(cloud.points) * _PLY_POINT_BYTES:
                raise OSError(f"{path}: open3d could not write the point cloud")

        atomic_write(Path(path), write, overwrite)


#: Bytes a point takes in open3d's binary .ply: x, y, z as doubles and r, g, b as uchar.
_PLY_POINT_BYTES = 3 * 8 + 3


def _to_open3d(positions: np.ndarray, colors: np.ndarray):
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(positions.astype(np.float64)))
    cloud.colors = o3d.utility.Vector3dVector(colors.astype(np.float64) / 255.0)
    return cloud


def estimate_voxel_size(depth: np.ndarray, focal: float, target: int) -> float:
    """Voxel edge (m) that should leave about `target` occupied voxels.

    A pixel at depth z covers a square of side a = z / focal on a surface facing the camera; a
    surface crosses a voxel of edge v in about 1.5 v^2, so such a voxel holds about
    (v / a)^2 / 1.5 pixels, or one when v is small. The voxel count sum(min(1, 1.5 (a / v)^2))
    decreases with v and is solved by bisection. Slanted surfaces (the road) give each pixel a
    larger footprint than assumed, so the real count is higher: callers check it.

    Args:
        depth: (N,) depths of the pixels to voxelise, metres, all > 0.
        focal: focal length in pixels of the grid those pixels were taken from.
        target: wanted number of voxels (< N).
    """
    footprint = np.asarray(depth, dtype=np.float64) / focal
    # A subsample estimates the sum well and keeps the bisection cheap for any image size.
    step = max(1, len(footprint) // 20_000)
    sample, scale = footprint[::step], len(footprint) / len(footprint[::step])
    low = float(sample.min())
    high = float(np.sqrt(_CUBE_SECTION * scale * np.sum(sample**2) / target))
    for _ in range(30):
        mid = np.sqrt(low * high)
        count = scale * np.minimum(1.0, _CUBE_SECTION * (sample / mid) ** 2).sum()
        low, high = (mid, high) if count > target else (low, mid)
    return high


def point_cloud(
    depth: np.ndarray,
    rgb: np.ndarray,
    K: np.ndarray,
    pose: np.ndarray | None = None,
    max_points: int = 50_000,
    max_depth: float | None = None,
) -> PointCloud:
    """Back-project `depth` with its colours and thin the cloud to at most `max_points`.

    Args:
        depth: (H, W) metres; pixels <= 0 or not finite are skipped.
        rgb: (H, W, 3) uint8.
        K: (3, 3) intrinsics of `depth`.
        pose: (4, 4) camera-to-world; points are returned in the world frame when given.
        max_points: point budget (>= 1).
        max_depth: also skip pixels farther than this (e.g. sky a network filled in).
    """
    if max_points < 1:
        raise UserInputError(f"max_points must be >= 1, got {max_points}")
    if depth.shape != rgb.shape[:2]:
        raise UserInputError(f"depth is {depth.shape} but rgb is {rgb.shape[:2]}")
    valid = np.isfinite(depth) & (depth > 0)
    if max_depth is not None:
        valid &= depth <= max_depth
    n_valid = int(valid.sum())
    if n_valid == 0:
        return PointCloud(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8))

    # Keep 1-4x the budget on the grid: enough for the voxel grid to choose from, few enough that
    # it stays fast (voxelising all 430k pixels of a KITTI frame costs ~0.15 s, 100k ~25 ms).
    stride = max(1, int(np.sqrt(n_valid / max_points)))
    # Pixel (u', v') of the strided grid is pixel (stride u', stride v') of the image.
    K_grid = np.diag([1.0 / stride, 1.0 / stride, 1.0]) @ K
    grid_depth = np.ascontiguousarray(depth[::stride, ::stride], dtype=np.float32)
    keep = valid[::stride, ::stride]
    xyz = backproject(torch.from_numpy(grid_depth)[None, None], torch.from_numpy(K_grid)[None])[0]
    positions = xyz.permute(1, 2, 0).numpy()[keep]
    colors = rgb[::stride, ::stride][keep]

    voxel = 0.0
    if len(positions) > max_points:
        positions, colors, voxel = _voxel_thin(positions, colors, K_grid[0, 0], max_points)
    if pose is not None:
        pose = np.asarray(pose, dtype=np.float64)
        positions = positions @ pose[:3, :3].T.astype(np.float32) + pose[:3, 3].astype(np.float32)
    return PointCloud(np.ascontiguousarray(positions, dtype=np.float32), np.ascontiguousarray(colors, dtype=np.uint8), voxel)


def _voxel_thin(positions: np.ndarray, colors: np.ndarray, focal: float, max_points: int) -> tuple[np.ndarray, np.ndarray, float]:
    """open3d voxel downsampling at the estimated voxel size, then an even subsample for
    whatever is still over budget. One voxel pass only: each costs ~35 ms on a KITTI frame's
    100k grid points, and a second, corrected pass took the app's point clouds from 45 to 80 ms."""
    cloud = _to_open3d(positions, colors)
    voxel = estimate_voxel_size(positions[:, 2], focal, int(_TARGET_FILL * max_points))
    thinned = cloud.voxel_down_sample(voxel)
    out_positions = np.asarray(thinned.points, dtype=np.float32)
    out_colors = np.clip(np.asarray(thinned.colors) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if len(out_positions) > max_points:
        pick = np.linspace(0, len(out_positions) - 1, max_points).astype(np.int64)
        out_positions, out_colors = out_positions[pick], out_colors[pick]
    return out_positions, out_colors, voxel
