"""Sparse depth inputs drawn from dense depth, for datasets without a sparse sensor (NYUv2).

Two protocols, both seeded so an evaluation can be repeated exactly:

- "corners": the strongest Shi-Tomasi corners of the grey image (`cv2.goodFeaturesToTrack`,
  quality level 0.001, at least 4 px apart, only where depth is valid). Points at image corners
  imitate what a visual-inertial system tracks (how VOID's sparse points arise), which peers use
  on NYUv2 (~1500 points). Texture-poor images have fewer corners; the remainder is drawn
  uniformly from the other valid pixels, so every frame gets `num_points` when it can.
- "uniform": `num_points` pixels drawn uniformly without replacement from the valid ones.

Either way a frame with fewer valid pixels than `num_points` keeps all of them. The corner
detector itself is deterministic; the seed drives the uniform draws.
"""
from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from chadet_core.errors import UserInputError

METHODS = ("corners", "uniform")
_QUALITY_LEVEL = 0.001
_MIN_DISTANCE_PX = 4


def sample_sparse(
    rgb: np.ndarray, depth: np.ndarray, num_points: int = 1500, method: str = "corners", seed: int | Sequence[int] = 0
) -> np.ndarray:
    """(H, W) float32 metres: `depth` at about `num_points` pixels, 0 elsewhere.

    Args:
        rgb: (H, W, 3) uint8 (used by "corners").
        depth: (H, W) dense depth in metres, 0 (or non-finite) where invalid.
        num_points: points wanted.
        method: "corners" or "uniform".
        seed: an int or a sequence such as (seed, frame index), so frames differ but repeat.
    """
    if method not in METHODS:
        raise UserInputError(f"sparse sampling method {method!r}: expected one of {', '.join(METHODS)}")
    if num_points < 1:
        raise UserInputError(f"num_points must be >= 1, got {num_points}")
    valid = np.isfinite(depth) & (depth > 0)
    rng = np.random.default_rng(seed)
    chosen = _corners(rgb, valid, num_points) if method == "corners" else np.zeros(depth.shape, dtype=bool)
    missing = num_points - int(chosen.sum())
    candidates = np.flatnonzero(valid & ~chosen)
    if missing > 0 and candidates.size:
        chosen.flat[rng.choice(candidates, size=min(missing, candidates.size), replace=False)] = True
    return np.where(chosen, depth, 0).astype(np.float32)


def _corners(rgb: np.ndarray, valid: np.ndarray, num_points: int) -> np.ndarray:
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    corners = cv2.goodFeaturesToTrack(
        grey, maxCorners=num_points, qualityLevel=_QUALITY_LEVEL, minDistance=_MIN_DISTANCE_PX,
        mask=valid.astype(np.uint8) * 255,
    )
    chosen = np.zeros(valid.shape, dtype=bool)
    if corners is not None:
        xy = np.rint(corners.reshape(-1, 2)).astype(int)
        x = np.clip(xy[:, 0], 0, valid.shape[1] - 1)
        y = np.clip(xy[:, 1], 0, valid.shape[0] - 1)
        chosen[y, x] = True
    return chosen & valid
