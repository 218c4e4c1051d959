"""Object boundaries on scenes whose edges are known: where they come from, the worst boundary
pixels and region, and mean changes split at them."""
from __future__ import annotations

import numpy as np
import pytest

from chadet_core.errors import UserInputError
from chadet_core.evaluation.boundaries import (FROM_GROUND_TRUTH, FROM_PREDICTION, frame_boundaries, mean_change_mm,
                                               worst_boundary_pixels, worst_region)


def _step_scene() -> np.ndarray:
    """20x40: 10 m left of column 20, 30 m from it on (one vertical edge between 19 and 20)."""
    depth = np.full((20, 40), 10.0, np.float32)
    depth[:, 20:] = 30.0
    return depth


def test_ground_truth_edges_win_and_the_prediction_is_the_fallback():
    gt = _step_scene()
    gt[0] = 0.0                                                  # a row without ground truth
    flat = np.full_like(gt, 12.0)                                # a prediction without any edge
    from_gt = frame_boundaries(gt, flat, 0.0, 100.0)
    assert from_gt.source == FROM_GROUND_TRUTH and from_gt.from_ground_truth
    cols = np.flatnonzero(from_gt.boundary.any(axis=0))
    assert cols.tolist() == [18, 19, 20, 21]                     # the jump, dilated by one pixel
    assert not from_gt.boundary[0].any() and not from_gt.counted[0].any()
    assert (from_gt.interior == (from_gt.counted & ~from_gt.boundary)).all()
    from_prediction = frame_boundaries(None, _step_scene(), 0.0, 100.0)
    assert from_prediction.source == FROM_PREDICTION and not from_prediction.from_ground_truth
    assert np.flatnonzero(from_prediction.boundary.any(axis=0)).tolist() == [18, 19, 20, 21]
    assert from_prediction.counted.all()
    assert not frame_boundaries(None, flat, 0.0, 100.0).boundary.any()
    # Predicted depth outside the range is not scored, and makes no edge.
    beyond = _step_scene()
    beyond[:, 20:] = 150.0
    outside = frame_boundaries(None, beyond, 0.0, 100.0)
    assert not outside.counted[:, 20:].any() and not outside.boundary.any()


def test_mean_change_splits_boundary_from_interior():
    boundaries = frame_boundaries(_step_scene(), _step_scene(), 0.0, 100.0)
    change = np.where(boundaries.boundary, 0.5, 0.1) * np.where(np.arange(40) % 2, 1, -1)   # signs do not cancel
    means = mean_change_mm(change.astype(np.float32), boundaries)
    assert means == {"boundary": pytest.approx(500.0), "interior": pytest.approx(100.0)}
    with pytest.raises(UserInputError, match="does not fit"):
        mean_change_mm(np.zeros((3, 3)), boundaries)


def test_worst_boundary_pixels_are_the_highest_scores_kept_apart():
    boundaries = frame_boundaries(_step_scene(), _step_scene(), 0.0, 100.0)
    score = np.zeros((20, 40))
    score[5, 19], score[6, 20], score[15, 18] = 9.0, 8.0, 7.0    # the 8 is beside the 9
    score[10, 30] = 100.0                                        # not on a boundary: never chosen
    assert worst_boundary_pixels(score, boundaries, count=2, separation=4) == [(19, 5), (18, 15)]
    assert worst_boundary_pixels(score, boundaries, count=2, separation=0) == [(19, 5), (20, 6)]
    nothing = frame_boundaries(None, np.full((20, 40), 5.0), 0.0, 100.0)
    assert worst_boundary_pixels(score, nothing) == []
    with pytest.raises(UserInputError):
        worst_boundary_pixels(score, boundaries, count=0)


def test_worst_region_is_the_box_with_the_largest_boundary_score():
    boundaries = frame_boundaries(_step_scene(), _step_scene(), 0.0, 100.0)
    score = np.ones((20, 40))
    score[12:16, 18:22] = 50.0                                   # a hot patch on the edge
    score[0:4, 0:4] = 1000.0                                     # hotter, but off the edge
    x0, y0, x1, y1 = worst_region(score, boundaries, 8)
    assert (x1 - x0, y1 - y0) == (8, 8) and x0 <= 18 and x1 >= 22 and y0 <= 12 and y1 >= 16
    assert worst_region(score, boundaries, 100) == (0, 0, 40, 20)    # clipped to the image
