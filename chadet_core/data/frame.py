"""The one frame type every reader yields."""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from chadet_core.errors import UserInputError


@dataclass(frozen=True)
class FrameId:
    """Where a frame comes from: dataset name, sequence and frame name (file stem)."""

    dataset: str
    sequence: str
    frame: str

    def __str__(self) -> str:
        return f"{self.dataset}/{self.sequence}/{self.frame}"


@dataclass
class Frame:
    """One RGB-D sample.

    Attributes:
        rgb: (H, W, 3) uint8.
        sparse_depth: (H, W) float32 metres, 0 where there is no measurement.
        K: (3, 3) float64 pinhole intrinsics of `rgb`.
        id: dataset / sequence / frame.
        gt_depth: (H, W) float32 metres (0 = invalid) or None.
        pose: (4, 4) float64 camera-to-world or None.
        neighbours: frames at t-1 and t+1 (for the photometric loss), same camera, may be empty.
    """

    rgb: np.ndarray
    sparse_depth: np.ndarray
    K: np.ndarray
    id: FrameId
    gt_depth: np.ndarray | None = None
    pose: np.ndarray | None = None
    neighbours: list["Frame"] = field(default_factory=list)

    def __post_init__(self) -> None:
        h, w = self.sparse_depth.shape[:2]
        if self.rgb.dtype != np.uint8 or self.rgb.ndim != 3 or self.rgb.shape[2] != 3:
            raise UserInputError(f"{self.id}: rgb must be HxWx3 uint8, got {self.rgb.shape} {self.rgb.dtype}")
        if self.rgb.shape[:2] != (h, w):
            raise UserInputError(f"{self.id}: rgb is {self.rgb.shape[:2]} but sparse depth is {(h, w)}")
        if self.sparse_depth.dtype != np.float32 or self.sparse_depth.ndim != 2:
            raise UserInputError(f"{self.id}: sparse_depth must be HxW float32 metres")
        if self.gt_depth is not None and self.gt_depth.shape != (h, w):
            raise UserInputError(f"{self.id}: ground truth is {self.gt_depth.shape} but sparse depth is {(h, w)}")
        if np.shape(self.K) != (3, 3):
            raise UserInputError(f"{self.id}: K must be 3x3, got {np.shape(self.K)}")
        self.K = np.asarray(self.K, dtype=np.float64)

    @property
    def size(self) -> tuple[int, int]:
        """(height, width)."""
        return self.sparse_depth.shape[0], self.sparse_depth.shape[1]

    def crop(self, top: int, left: int, height: int, width: int) -> "Frame":
        """Crop every image (and the neighbours, without theirs) to the window; the principal
        point moves with it."""
        h, w = self.size
        if top < 0 or left < 0 or top + height > h or left + width > w:
            raise UserInputError(f"{self.id}: crop {height}x{width} at ({top},{left}) outside the {h}x{w} frame")
        sl = (slice(top, top + height), slice(left, left + width))
        K = self.K.copy()
        K[0, 2] -= left
        K[1, 2] -= top
        return replace(
            self,
            rgb=np.ascontiguousarray(self.rgb[sl]),
            sparse_depth=np.ascontiguousarray(self.sparse_depth[sl]),
            gt_depth=None if self.gt_depth is None else np.ascontiguousarray(self.gt_depth[sl]),
            K=K,
            # Neighbours may link back to this frame (a rendered sequence shares Frame objects):
            # crop them one level deep only.
            neighbours=[replace(n, neighbours=[]).crop(top, left, height, width) for n in self.neighbours],
        )

    def resize(self, height: int, width: int) -> "Frame":
        """This frame (and its neighbours, without theirs) as a camera of `height` x `width`
        pixels would see it: the image area-averaged (or bilinear when enlarging), every sparse
        point moved to the pixel its ray falls in (the nearest one kept where several land on
        one), ground truth sampled at the new pixel centres (a depth is never blended with its
        neighbours or with invalid pixels), and K scaled with pixel centres kept aligned."""
        h, w = self.size
        if height < 1 or width < 1:
            raise UserInputError(f"{self.id}: cannot resize to {height}x{width}")
        sx, sy = width / w, height / h
        K = self.K.copy()
        K[0] *= sx
        K[1] *= sy
        K[0, 2] += 0.5 * sx - 0.5
        K[1, 2] += 0.5 * sy - 0.5
        shrinking = height * width < h * w
        rgb = cv2.resize(self.rgb, (width, height), interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)
        gt = None if self.gt_depth is None else cv2.resize(self.gt_depth, (width, height),
                                                            interpolation=cv2.INTER_NEAREST)
        return replace(self, rgb=rgb, sparse_depth=resize_sparse_depth(self.sparse_depth, height, width), gt_depth=gt,
                       K=K, neighbours=[replace(n, neighbours=[]).resize(height, width) for n in self.neighbours])

    def crop_bottom_center(self, height: int, width: int) -> "Frame":
        """KITTI's usual crop: keep the bottom rows (where the LiDAR is) and the centre columns."""
        h, w = self.size
        if height > h or width > w:
            raise UserInputError(f"{self.id}: cannot crop {height}x{width} from a {h}x{w} frame")
        return self.crop(h - height, (w - width) // 2, height, width)

    def crop_center(self, height: int, width: int) -> "Frame":
        h, w = self.size
        if height > h or width > w:
            raise UserInputError(f"{self.id}: cannot crop {height}x{width} from a {h}x{w} frame")
        return self.crop((h - height) // 2, (w - width) // 2, height, width)


def resize_sparse_depth(sparse: np.ndarray, height: int, width: int) -> np.ndarray:
    """Sparse depth for an image resized to `height` x `width`: each point (> 0) moves to the new
    pixel that contains its old pixel's centre; where several land on one pixel the nearest
    wins (what a sensor at that resolution would see of an edge). Never interpolates.

    Shapes: (H, W) float32 metres, 0 = no point -> (height, width) float32.
    """
    h, w = sparse.shape
    rows, cols = np.nonzero(sparse > 0)
    new_rows = np.minimum(((rows + 0.5) * (height / h)).astype(np.int64), height - 1)
    new_cols = np.minimum(((cols + 0.5) * (width / w)).astype(np.int64), width - 1)
    out = np.full((height, width), np.inf, dtype=np.float32)
    np.minimum.at(out, (new_rows, new_cols), sparse[rows, cols])
    out[np.isinf(out)] = 0.0
    return out
