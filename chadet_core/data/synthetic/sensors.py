"""Sparse depth as real sensors produce it.

Street: a 64-beam spinning LiDAR (HDL-64E-like, as on the KITTI car) mounted above and behind
the camera, ray-cast against the same scene from its own origin, its returns projected into
the image. Because the LiDAR sees past the edges of objects that the camera sees in front,
some projected points land on foreground pixels with the depth of the background behind: the
"see-through" points of real KITTI. We do what the KITTI projection does: keep every return,
resolving only exact pixel collisions (nearest wins), with no visibility filtering.

Room: visual-odometry-like points: image corners (Shi-Tomasi, as a VIO front end tracks)
carrying the exact depth there, like VOID's 150 / 500 / 1500 points.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from chadet_core.data.synthetic.render import Renderer

# LiDAR axes (x forward, y left, z up) in camera axes (x right, y down, z forward).
_CAMERA_FROM_LIDAR_AXES = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class Lidar:
    """A spinning multi-beam LiDAR.

    Attributes:
        elevations_deg: (B,) beam elevations above the LiDAR's horizontal plane.
        azimuth_step_deg: horizontal angle between successive firings of a beam.
        min_range, max_range: metres; returns outside are dropped.
        camera_from_lidar: (4, 4) transform of LiDAR coordinates into camera coordinates.
    """

    elevations_deg: np.ndarray
    azimuth_step_deg: float
    min_range: float
    max_range: float
    camera_from_lidar: np.ndarray


def kitti_lidar() -> Lidar:
    """HDL-64E as mounted on the KITTI car: upper block of 32 beams +2 to -8.33 deg (1/3 deg
    apart), lower block of 32 from -8.83 to -24.8 deg (1/2 deg apart), 10 Hz (about 0.17 deg
    azimuth steps), 0.08 m above and 0.27 m behind the left colour camera."""
    elevations = np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.83, -24.8, 32)])
    camera_from_lidar = np.eye(4)
    camera_from_lidar[:3, :3] = _CAMERA_FROM_LIDAR_AXES
    camera_from_lidar[:3, 3] = (0.0, -0.08, -0.27)  # camera frame: y down, z forward
    return Lidar(elevations, azimuth_step_deg=0.17, min_range=0.9, max_range=120.0,
                 camera_from_lidar=camera_from_lidar)


def lidar_depth(
    renderer: Renderer,
    lidar: Lidar,
    camera_pose: np.ndarray,
    K: np.ndarray,
    height: int,
    width: int,
    rng: np.random.Generator,
    noise: float = 0.0,
) -> np.ndarray:
    """One LiDAR sweep projected into the camera, like KITTI's `velodyne_raw`.

    Only azimuths that can land in the image (plus a margin for the mounting offset) are cast.

    Args:
        camera_pose: (4, 4) camera-to-world.
        K: (3, 3) intrinsics of the (height, width) image.
        rng: draws the sweep's azimuth phase (the spin is not synchronised with the shutter)
            and the range noise.
        noise: standard deviation of Gaussian range noise, metres.
    Returns:
        (H, W) float32 z-depth in metres, 0 where no return landed.
    """
    fx, cx = K[0, 0], K[0, 2]
    margin = math.radians(6.0)
    left = math.atan2(cx + 0.5, fx) + margin  # image x = 0 lies towards LiDAR +y (left)
    right = math.atan2(width - 0.5 - cx, fx) + margin
    step = math.radians(lidar.azimuth_step_deg)
    phase = rng.uniform(0.0, step)
    azimuth = np.arange(-right + phase, left, step)
    elevation = np.radians(lidar.elevations_deg)
    ce = np.cos(elevation)[:, None]
    dirs = np.stack([
        ce * np.cos(azimuth)[None, :],
        ce * np.sin(azimuth)[None, :],
        np.broadcast_to(np.sin(elevation)[:, None], (elevation.size, azimuth.size)),
    ], axis=-1).reshape(-1, 3)

    world_from_lidar = camera_pose @ lidar.camera_from_lidar
    origin = world_from_lidar[:3, 3]
    world_dirs = cv2.transform(dirs.reshape(-1, 1, 3).astype(np.float32),
                               world_from_lidar[:3, :3].astype(np.float32)).reshape(-1, 3)
    t, _, _ = renderer.cast(origin.astype(np.float32), world_dirs)
    keep = np.isfinite(t) & (t >= lidar.min_range) & (t <= lidar.max_range)
    rng_t = t[keep].astype(np.float64)
    if noise > 0:
        rng_t = rng_t + rng.normal(0.0, noise, rng_t.shape)
    points_lidar = dirs[keep] * rng_t[:, None]
    points_cam = cv2.transform(points_lidar.reshape(-1, 1, 3), lidar.camera_from_lidar[:3]).reshape(-1, 3)
    return project_points(points_cam, K, height, width)


def project_points(points: np.ndarray, K: np.ndarray, height: int, width: int) -> np.ndarray:
    """Sparse (H, W) float32 z-depth from camera-frame points (N, 3); the nearest point wins
    where several land in one pixel (pixel (u, v) covers [u - 0.5, u + 0.5))."""
    z = points[:, 2]
    front = z > 0.1
    p, z = points[front], z[front]
    u = np.floor(K[0, 0] * p[:, 0] / z + K[0, 2] + 0.5).astype(np.int64)
    v = np.floor(K[1, 1] * p[:, 1] / z + K[1, 2] + 0.5).astype(np.int64)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    flat = np.full(height * width, np.inf)
    np.minimum.at(flat, v[inside] * width + u[inside], z[inside])
    flat[np.isinf(flat)] = 0.0
    return flat.reshape(height, width).astype(np.float32)


def vo_depth(rgb: np.ndarray, depth: np.ndarray, count: int, rng: np.random.Generator,
             noise: float = 0.0) -> np.ndarray:
    """Depth at up to `count` Shi-Tomasi corners of the image (where depth is valid).

    Args:
        rgb: (H, W, 3) uint8.
        depth: (H, W) float32 exact z-depth, 0 = invalid.
        noise: standard deviation of Gaussian depth noise, metres.
    Returns:
        (H, W) float32, 0 where there is no point.
    """
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    mask = (depth > 0).astype(np.uint8) * 255
    corners = cv2.goodFeaturesToTrack(gray, maxCorners=count, qualityLevel=1e-4, minDistance=3,
                                      mask=mask, blockSize=3)
    sparse = np.zeros_like(depth, dtype=np.float32)
    if corners is None:
        return sparse
    uv = np.round(corners.reshape(-1, 2)).astype(np.int64)
    u = np.clip(uv[:, 0], 0, depth.shape[1] - 1)
    v = np.clip(uv[:, 1], 0, depth.shape[0] - 1)
    z = depth[v, u].astype(np.float64)
    if noise > 0:
        z = np.maximum(z + rng.normal(0.0, noise, z.shape), 1e-3)
    sparse[v, u] = np.where(depth[v, u] > 0, z, 0.0)
    return sparse
