"""A frame's object boundaries and what a reviewer asks of them: which pixels are boundary and
which interior, how much a change moves each, where the worst boundary pixels and region are.

With ground truth the boundaries are its depth jumps (`depth_edge_mask`) among the evaluated
pixels. Without it they are the prediction's own depth jumps: the overlay then shows where the
model put edges, and no boundary metric exists (nothing to score against).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from chadet_core.errors import UserInputError
from chadet_core.evaluation.metrics import depth_edge_mask, eval_mask

#: Where `frame_boundaries` found the boundaries.
FROM_GROUND_TRUTH = "ground truth"
FROM_PREDICTION = "prediction"


@dataclass(frozen=True)
class Boundaries:
    """Shapes: (H, W) bool each.

    Attributes:
        boundary: pixels within a pixel of a depth jump (a subset of `counted`).
        counted: the pixels scored: ground truth in the evaluation range, or without ground
            truth every pixel whose prediction lies in it.
        source: `FROM_GROUND_TRUTH` or `FROM_PREDICTION`.
    """

    boundary: np.ndarray
    counted: np.ndarray
    source: str

    @property
    def interior(self) -> np.ndarray:
        return self.counted & ~self.boundary

    @property
    def from_ground_truth(self) -> bool:
        return self.source == FROM_GROUND_TRUTH


def frame_boundaries(gt: np.ndarray | None, prediction: np.ndarray, min_depth: float, max_depth: float) -> Boundaries:
    """The object boundaries of a frame: from `gt` (H, W metres, 0 = none) when given, else from
    `prediction` (H, W metres), both inside [min_depth, max_depth]."""
    if gt is not None:
        counted = eval_mask(gt, min_depth, max_depth)
        return Boundaries(counted & depth_edge_mask(gt), counted, FROM_GROUND_TRUTH)
    counted = eval_mask(prediction, min_depth, max_depth)
    return Boundaries(counted & depth_edge_mask(np.where(counted, prediction, 0.0)), counted, FROM_PREDICTION)


def mean_change_mm(change: np.ndarray, boundaries: Boundaries) -> dict[str, float]:
    """Mean |change| (mm) of a (H, W) depth change in metres on the boundary and the interior
    pixels, as {"boundary": .., "interior": ..}; a region without a pixel is left out."""
    if change.shape != boundaries.boundary.shape:
        raise UserInputError(f"a depth change of shape {change.shape} does not fit the frame's "
                             f"{boundaries.boundary.shape} boundaries")
    means = {}
    for region, selected in (("boundary", boundaries.boundary), ("interior", boundaries.interior)):
        if selected.any():
            means[region] = 1000.0 * float(np.abs(change[selected]).mean())
    return means


def worst_boundary_pixels(score: np.ndarray, boundaries: Boundaries, count: int = 4,
                          separation: int = 32) -> list[tuple[int, int]]:
    """Up to `count` boundary pixels (u, v) of highest `score` (H, W), highest first, each at
    least `separation` pixels (Chebyshev) from those before it, so that they mark different
    places of the frame rather than one blob."""
    if count < 1 or separation < 0:
        raise UserInputError(f"need count >= 1 and separation >= 0, got {count}, {separation}")
    rows, cols = np.nonzero(boundaries.boundary)
    if rows.size == 0:
        return []
    values = score[rows, cols]
    # The best few thousand are enough to find `count` separated ones; sorting all is not needed.
    keep = min(values.size, 4096)
    best = np.argpartition(-values, keep - 1)[:keep]
    best = best[np.argsort(-values[best], kind="stable")]
    chosen: list[tuple[int, int]] = []
    for i in best:
        u, v = int(cols[i]), int(rows[i])
        if all(max(abs(u - a), abs(v - b)) >= separation for a, b in chosen):
            chosen.append((u, v))
            if len(chosen) == count:
                break
    return chosen


def worst_region(score: np.ndarray, boundaries: Boundaries, size: int) -> tuple[int, int, int, int]:
    """The `size` x `size` box (x0, y0, x1, y1; x1, y1 exclusive; clipped to the image) whose
    boundary pixels hold the largest sum of `score` (H, W), e.g. the squared error."""
    h, w = score.shape
    bh, bw = min(size, h), min(size, w)
    if bh < 1:
        raise UserInputError(f"a region needs size >= 1, got {size}")
    weights = np.where(boundaries.boundary, score, 0.0).astype(np.float64)
    total = cv2.integral(weights)                                   # (h + 1, w + 1)
    sums = total[bh:, bw:] - total[:-bh, bw:] - total[bh:, :-bw] + total[:-bh, :-bw]
    y0, x0 = np.unravel_index(int(np.argmax(sums)), sums.shape)
    return int(x0), int(y0), int(x0) + bw, int(y0) + bh
