"""Classical depth completion, callable like the network: (image, sparse, K) -> dense depth.

Four methods, all ignoring the image and K (they take them so the evaluator and the app can
swap a baseline for the network):
- nearest: every pixel takes the depth of its nearest sparse point;
- linear: barycentric interpolation over a Delaunay triangulation of the points;
- morphological: Ku et al. 2018, "In Defense of Classical Image Processing" (IP-Basic, fast);
- pullpush: the pull-push interpolation inside CHADET's sparse-to-dense module (its prior).

An empty sparse map raises ValueError: there is nothing to complete, and a zero map would
look like a (terrible) prediction downstream.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from typing import Literal

import cv2
import numpy as np
import torch
import torch.nn as nn

from chadet_core.datasets import dataset_spec
from chadet_core.errors import UserInputError
from chadet_core.model import ChadetConfig
from chadet_core.model.sparse_to_dense import pull_push


def _valid_points(sparse: np.ndarray) -> np.ndarray:
    """(H, W) bool of usable sparse points; raises on an empty map."""
    if sparse.ndim != 2:
        raise UserInputError(f"sparse depth must be (H, W), got {sparse.shape}")
    valid = sparse > 0
    if not valid.any():
        raise UserInputError("sparse depth is empty: no point to complete from")
    return valid


def fill_nearest(sparse: np.ndarray) -> np.ndarray:
    """Nearest-point fill.

    Distances are OpenCV's 5x5 chamfer approximation of Euclidean distance (its exact mode cannot
    return labels), so pixels almost equidistant from two points may take either one.

    Args:
        sparse: (H, W) metres, 0 = no point.
    Returns:
        (H, W) float32 metres; known points are returned unchanged.
    """
    valid = _valid_points(sparse)
    _, labels = cv2.distanceTransformWithLabels(
        (~valid).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_5, labelType=cv2.DIST_LABEL_PIXEL
    )
    # Every known point (a zero of the input) owns one label; look its depth up by label.
    depth_of_label = np.zeros(int(labels.max()) + 1, dtype=np.float32)
    depth_of_label[labels[valid]] = sparse[valid]
    return depth_of_label[labels]


def _delaunay(u: np.ndarray, v: np.ndarray, height: int, width: int) -> np.ndarray:
    """(T, 3) vertex indices into (u, v) of the Delaunay triangles of integer pixel points."""
    subdiv = cv2.Subdiv2D((0, 0, width, height))
    subdiv.insert(np.stack([u, v], axis=1).astype(np.float32))
    corners = np.asarray(subdiv.getTriangleList(), dtype=np.float32).reshape(-1, 3, 2)  # () when none
    # Subdiv2D works with three virtual vertices far outside the image; drop their triangles.
    inside = ((corners >= 0) & (corners < (width, height))).all(axis=(1, 2))
    corners = np.rint(corners[inside]).astype(np.int64)
    index_of_pixel = np.full((height, width), -1, dtype=np.int64)
    index_of_pixel[v, u] = np.arange(u.size)
    return index_of_pixel[corners[..., 1], corners[..., 0]]


def _rasterise(
    triangles: np.ndarray, u: np.ndarray, v: np.ndarray, z: np.ndarray, out: np.ndarray, chunk_pixels: int = 1 << 22
) -> None:
    """Write the barycentric interpolation of z into `out` at every pixel inside a triangle.

    Vectorised over each triangle's bounding box; chunks bound the memory on long hull slivers.
    Pixels on a shared edge are written twice with the same value (interpolation is continuous).
    """
    x, y, zt = u[triangles].astype(np.float64), v[triangles].astype(np.float64), z[triangles]
    det = (y[:, 1] - y[:, 2]) * (x[:, 0] - x[:, 2]) + (x[:, 2] - x[:, 1]) * (y[:, 0] - y[:, 2])
    keep = np.abs(det) > 1e-9  # collinear triples cover no area
    if not keep.any():
        return
    x, y, zt, det = x[keep], y[keep], zt[keep], det[keep]
    # Barycentric weights are affine in the pixel: l_i = a_i px + b_i py + c_i (l_3 = 1 - l_1 - l_2),
    # and so is depth: z = za px + zb py + zc.
    a1, b1 = (y[:, 1] - y[:, 2]) / det, (x[:, 2] - x[:, 1]) / det
    a2, b2 = (y[:, 2] - y[:, 0]) / det, (x[:, 0] - x[:, 2]) / det
    c1, c2 = -(a1 * x[:, 2] + b1 * y[:, 2]), -(a2 * x[:, 2] + b2 * y[:, 2])
    dz1, dz2 = zt[:, 0] - zt[:, 2], zt[:, 1] - zt[:, 2]
    za, zb, zc = a1 * dz1 + a2 * dz2, b1 * dz1 + b2 * dz2, c1 * dz1 + c2 * dz2 + zt[:, 2]
    x0, y0 = x.min(axis=1).astype(np.int64), y.min(axis=1).astype(np.int64)
    box_w = x.max(axis=1).astype(np.int64) - x0 + 1
    area = box_w * (y.max(axis=1).astype(np.int64) - y0 + 1)
    ends = np.cumsum(area)
    for chunk in np.split(np.arange(area.size), np.searchsorted(ends, np.arange(chunk_pixels, ends[-1], chunk_pixels))):
        if chunk.size == 0:
            continue
        t = np.repeat(chunk, area[chunk])
        offset = np.arange(t.size) - np.repeat(np.cumsum(area[chunk]) - area[chunk], area[chunk])
        px = x0[t] + offset % box_w[t]
        py = y0[t] + offset // box_w[t]
        l1 = a1[t] * px + b1[t] * py + c1[t]
        l2 = a2[t] * px + b2[t] * py + c2[t]
        inside = (l1 >= -1e-9) & (l2 >= -1e-9) & (l1 + l2 <= 1 + 1e-9)
        t, px, py = t[inside], px[inside], py[inside]
        out[py, px] = za[t] * px + zb[t] * py + zc[t]


def interpolate_linear(sparse: np.ndarray) -> np.ndarray:
    """Piecewise-linear interpolation of depth over the Delaunay triangulation of the points.

    Outside the convex hull (e.g. above KITTI's LiDAR) interpolation is undefined, so those
    pixels take the nearest point's depth, as with the `nearest` baseline.

    Args:
        sparse: (H, W) metres, 0 = no point.
    Returns:
        (H, W) float32 metres, exact for depth linear in (u, v) inside the hull.
    """
    out = fill_nearest(sparse)
    v, u = np.nonzero(sparse > 0)
    if u.size >= 3:
        triangles = _delaunay(u, v, *sparse.shape)
        _rasterise(triangles, u, v, sparse[v, u].astype(np.float64), out)
    return out


def _diamond(size: int) -> np.ndarray:
    """(size, size) uint8 diamond (L1 ball), Ku et al.'s best dilation kernel."""
    r = size // 2
    i, j = np.mgrid[-r : r + 1, -r : r + 1]
    return (np.abs(i) + np.abs(j) <= r).astype(np.uint8)


def _square(size: int) -> np.ndarray:
    return np.ones((size, size), dtype=np.uint8)


@dataclass(frozen=True)
class MorphologicalParams:
    """Parameters of Ku et al.'s fast completion; kernel sizes in pixels (odd).

    Defaults are the paper's KITTI settings. Indoors (a few hundred to a few thousand scattered
    points) there is no empty band at the top to extend into, and large foreground-wins kernels
    swallow the background around objects; `for_dataset` gives smaller kernels there.

    Attributes:
        max_depth: metres; depth is inverted as (max_depth + 1) - z so dilation (a max filter)
            lets near surfaces win over far ones; deeper points are clipped to max_depth.
        dilation: diamond kernel of the first dilation.
        closing: square kernel closing small holes.
        fill: square kernel of the dilation filling the remaining empty pixels.
        extend_to_top: copy each column's top-most depth upwards (LiDAR sees no sky).
        large_fill: square kernel of the last dilation for what is still empty; anything left
            after it takes the nearest filled depth, so the output is always dense.
        median: median blur kernel, 3 or 5 (OpenCV's float limit); 0 disables it.
        blur: "bilateral" (edge-preserving), "gaussian" or "none".
        blur_kernel: kernel of that blur.
        bilateral_sigma_depth: bilateral range sigma, metres.
        bilateral_sigma_space: bilateral spatial sigma, pixels.
    """

    max_depth: float = 100.0
    dilation: int = 5
    closing: int = 5
    fill: int = 7
    extend_to_top: bool = True
    large_fill: int = 31
    median: int = 5
    blur: Literal["bilateral", "gaussian", "none"] = "bilateral"
    blur_kernel: int = 5
    bilateral_sigma_depth: float = 1.5
    bilateral_sigma_space: float = 2.0

    def __post_init__(self) -> None:
        if self.max_depth <= 0:
            raise UserInputError(f"max_depth must be > 0, got {self.max_depth}")
        for name in ("dilation", "closing", "fill", "large_fill", "blur_kernel"):
            size = getattr(self, name)
            if size < 1 or size % 2 == 0:
                raise UserInputError(f"{name} kernel must be a positive odd size, got {size}")
        if self.median not in (0, 3, 5):
            raise UserInputError(f"median kernel must be 0 (off), 3 or 5 for float depth, got {self.median}")
        if self.blur not in ("bilateral", "gaussian", "none"):
            raise UserInputError(f"blur must be 'bilateral', 'gaussian' or 'none', got {self.blur!r}")

    @classmethod
    def for_dataset(cls, name: str) -> "MorphologicalParams":
        return MORPHOLOGICAL_PRESETS[dataset_spec(name).world]


_OUTDOOR = MorphologicalParams()
# Indoors the KITTI kernels bloat near objects over the background (a 31 px foreground-wins
# fill roughly doubles MAE on a synthetic room with 1500 points); small kernels plus the nearest
# fallback did best there.
_INDOOR = replace(
    _OUTDOOR, max_depth=10.0, dilation=7, closing=5, fill=5, extend_to_top=False, large_fill=7, bilateral_sigma_depth=0.5
)
#: Per world (`chadet_core.datasets`).
MORPHOLOGICAL_PRESETS: dict[str, MorphologicalParams] = {"street": _OUTDOOR, "room": _INDOOR}


def complete_morphological(sparse: np.ndarray, params: MorphologicalParams = _OUTDOOR) -> np.ndarray:
    """Ku et al.'s fast morphological completion.

    Args:
        sparse: (H, W) metres, 0 = no point.
        params: see `MorphologicalParams`.
    Returns:
        (H, W) float32 metres, dense (> 0 everywhere).
    """
    valid = _valid_points(sparse)
    offset = np.float32(params.max_depth + 1.0)
    # Inverted depth lies in [1, max_depth + 1) at points and is 0 at empty pixels; dilation and
    # closing only pick existing values, so "empty" stays exactly 0 until the blurs.
    inv = np.where(valid, offset - np.minimum(sparse, params.max_depth), 0).astype(np.float32)
    inv = cv2.dilate(inv, _diamond(params.dilation))
    inv = cv2.morphologyEx(inv, cv2.MORPH_CLOSE, _square(params.closing))
    empty = inv == 0
    inv[empty] = cv2.dilate(inv, _square(params.fill))[empty]
    if params.extend_to_top:
        filled = inv > 0
        top = np.argmax(filled, axis=0)
        above = (np.arange(inv.shape[0])[:, None] < top[None, :]) & filled.any(axis=0)[None, :]
        inv = np.where(above, inv[top, np.arange(inv.shape[1])][None, :], inv)
    empty = inv == 0
    inv[empty] = cv2.dilate(inv, _square(params.large_fill))[empty]
    if (inv == 0).any():
        # Densify before smoothing so the blurs never mix empty zeros into real depths.
        inv = fill_nearest(inv)
    if params.median:
        inv = cv2.medianBlur(inv, params.median)
    if params.blur == "bilateral":
        inv = cv2.bilateralFilter(inv, params.blur_kernel, params.bilateral_sigma_depth, params.bilateral_sigma_space)
    elif params.blur == "gaussian":
        inv = cv2.GaussianBlur(inv, (params.blur_kernel, params.blur_kernel), 0)
    return (offset - inv).astype(np.float32)


class ClassicalBaseline(nn.Module, ABC):
    """A parameter-free completion with the network's call signature (torch in, torch out)."""

    @classmethod
    def for_dataset(cls, name: str) -> "ClassicalBaseline":
        """The baseline configured for a dataset; only the morphological one has per-dataset settings."""
        dataset_spec(name)
        return cls()

    @abstractmethod
    def complete(self, sparse: np.ndarray) -> np.ndarray:
        """(H, W) float32 metres (0 = no point) -> (H, W) float32 dense metres."""

    def forward(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        """Complete each sparse map of the batch.

        Args:
            image: (B, 3, H, W), unused.
            sparse: (B, 1, H, W) metres, 0 = no point.
            K: (B, 3, 3), unused.
        Returns:
            (B, 1, H, W) metres, on sparse's device and dtype.
        Raises:
            ValueError: a sparse map of the batch has no point.
        """
        if sparse.ndim != 4 or sparse.shape[1] != 1:
            raise UserInputError(f"sparse depth must be (B, 1, H, W), got {tuple(sparse.shape)}")
        maps = sparse[:, 0].detach().to(device="cpu", dtype=torch.float32).numpy()
        dense = []
        for i, m in enumerate(maps):
            try:
                dense.append(self.complete(m))
            except ValueError as e:
                raise UserInputError(f"batch item {i}: {e}") from e
        return torch.from_numpy(np.stack(dense)).unsqueeze(1).to(device=sparse.device, dtype=sparse.dtype)


class NearestBaseline(ClassicalBaseline):
    def complete(self, sparse: np.ndarray) -> np.ndarray:
        return fill_nearest(sparse)


class LinearBaseline(ClassicalBaseline):
    def complete(self, sparse: np.ndarray) -> np.ndarray:
        return interpolate_linear(sparse)


class MorphologicalBaseline(ClassicalBaseline):
    def __init__(self, params: MorphologicalParams = _OUTDOOR) -> None:
        super().__init__()
        self.params = params

    @classmethod
    def for_dataset(cls, name: str) -> "MorphologicalBaseline":
        return cls(MorphologicalParams.for_dataset(name))

    def complete(self, sparse: np.ndarray) -> np.ndarray:
        return complete_morphological(sparse, self.params)


class PullPushBaseline(ClassicalBaseline):
    """The project's own pull-push interpolation (`sparse_to_dense.pull_push`) with the settings
    the network's sparse-to-dense module uses for the domain: weighted means outdoors, planes
    indoors. What the network must beat to show that it learned more than its prior."""

    def __init__(self, indoor: bool = False) -> None:
        super().__init__()

        config = ChadetConfig.for_domain("indoor" if indoor else "outdoor")
        self.confidence, self.planes = config.pull_push_confidence, config.pull_push_planes

    @classmethod
    def for_dataset(cls, name: str) -> "PullPushBaseline":
        return cls(indoor=dataset_spec(name).world == "room")

    def complete(self, sparse: np.ndarray) -> np.ndarray:
        _valid_points(sparse)
        dense = pull_push(torch.from_numpy(sparse)[None, None], self.confidence, self.planes)
        return dense[0, 0].numpy()


BASELINES: dict[str, type[ClassicalBaseline]] = {
    "nearest": NearestBaseline,
    "linear": LinearBaseline,
    "morphological": MorphologicalBaseline,
    "pullpush": PullPushBaseline,
}


def make_baseline(name: str, dataset: str | None = None) -> ClassicalBaseline:
    """A baseline by name; `dataset` selects per-dataset settings (default: KITTI's)."""
    if name not in BASELINES:
        raise UserInputError(f"unknown baseline {name!r}; valid names: {', '.join(BASELINES)}")
    cls = BASELINES[name]
    return cls() if dataset is None else cls.for_dataset(name=dataset)
