"""Shared test fixtures."""
from __future__ import annotations

import numpy as np
import pytest

from chadet_core.data.frame import Frame, FrameId


def _quantised(depth: np.ndarray) -> np.ndarray:
    """Depth on the uint16/256 grid, so a PNG round trip is exact."""
    return (np.round(depth * 256.0) / 256.0).astype(np.float32)


@pytest.fixture
def make_frames():
    """`make(n, height=40, width=128, gt=True, pose=False, seed=0) -> list[Frame]`: random small
    frames sharing one K; ~5 % sparse points, dense ground truth, poses walking along z."""

    def make(n: int, height: int = 40, width: int = 128, *, gt: bool = True, pose: bool = False,
             seed: int = 0) -> list[Frame]:
        rng = np.random.default_rng(seed)
        K = np.array([[0.8 * width, 0.0, width / 2 - 0.5], [0.0, 0.8 * width, height / 2 + 0.25], [0.0, 0.0, 1.0]])
        frames = []
        for i in range(n):
            dense = _quantised(rng.uniform(1.0, 80.0, (height, width)))
            sparse = np.where(rng.random((height, width)) < 0.05, dense, 0).astype(np.float32)
            T = np.eye(4)
            T[2, 3] = 0.1 * i
            frames.append(Frame(
                rgb=rng.integers(0, 256, (height, width, 3), dtype=np.uint8),
                sparse_depth=sparse,
                K=K,
                id=FrameId("synthetic", "s", f"{i}"),
                gt_depth=dense if gt else None,
                pose=T if pose else None,
            ))
        return frames

    return make
