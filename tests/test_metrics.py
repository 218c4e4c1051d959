"""Metrics against values worked out by hand on tiny arrays."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from chadet_core.datasets import DATASETS
from chadet_core.errors import UserInputError
from chadet_core.evaluation.metrics import (
    ERROR_REGIONS,
    REGION_METRIC_NAMES,
    MetricAccumulator,
    compute_metrics,
    depth_edge_mask,
    error_regions,
    eval_range,
    region_metrics,
)


def test_hand_example_2x2() -> None:
    gt = np.array([[1.0, 2.0], [0.0, 4.0]], dtype=np.float32)
    pred = np.array([[1.1, 1.8], [5.0, 4.4]], dtype=np.float32)
    m = compute_metrics(pred, gt, *eval_range("kitti"))
    # The gt = 0 pixel is ignored; errors 0.1, 0.2, 0.4 m.
    assert m["MAE"] == pytest.approx((100 + 200 + 400) / 3, rel=1e-5)
    assert m["RMSE"] == pytest.approx(math.sqrt((100**2 + 200**2 + 400**2) / 3), rel=1e-5)
    inv = [1000 * (1 / 1.1 - 1), 1000 * (1 / 1.8 - 1 / 2), 1000 * (1 / 4.4 - 1 / 4)]
    assert m["iMAE"] == pytest.approx(sum(abs(e) for e in inv) / 3, rel=1e-5)
    assert m["iRMSE"] == pytest.approx(math.sqrt(sum(e * e for e in inv) / 3), rel=1e-5)


def test_indoor_range_bounds_are_inclusive() -> None:
    gt = np.array([[0.1, 0.2], [5.0, 6.0]])
    pred = np.array([[9.0, 0.3], [4.9, 9.0]])  # the out-of-range pixels carry large errors
    m = compute_metrics(pred, gt, *eval_range("void"))
    assert m["MAE"] == pytest.approx(100.0)
    assert m["RMSE"] == pytest.approx(100.0)


def test_accumulator_averages_over_images_not_pixels() -> None:
    acc = MetricAccumulator.for_dataset("kitti")
    a = acc.add(np.array([[3.0, 0.0]]), np.array([[2.0, 0.0]]), frame="a")  # 1 pixel, 1 m off
    b = acc.add(np.full((1, 3), 2.0), np.full((1, 3), 2.0), frame="b")  # 3 pixels, exact
    assert a is not None and a["MAE"] == pytest.approx(1000.0)
    assert b is not None and b["MAE"] == 0.0
    mean = acc.mean()
    assert mean["MAE"] == pytest.approx(500.0)  # pooling the pixels would give 250
    assert mean["iMAE"] == pytest.approx((1000 * (1 / 2 - 1 / 3)) / 2)
    assert acc.count == 2 and acc.frames == ["a", "b"]


def test_frames_without_ground_truth_are_skipped_and_reported() -> None:
    acc = MetricAccumulator.for_dataset("nyuv2")
    assert acc.add(np.ones((2, 2)), np.zeros((2, 2)), frame="empty") is None
    assert acc.add(np.ones((2, 2)), np.full((2, 2), 9.0)) is None  # all beyond 5 m
    with pytest.raises(ValueError, match="2 skipped"):
        acc.mean()
    acc.add(np.ones((2, 2)), np.ones((2, 2)), frame="ok")
    assert acc.count == 1
    assert acc.skipped == ["empty", "#1"]
    assert acc.mean()["RMSE"] == 0.0


def test_torch_tensors_match_numpy() -> None:
    rng = np.random.default_rng(0)
    gt = rng.uniform(1, 50, (4, 5)).astype(np.float32)
    gt[0, 0] = 0
    pred = gt + rng.normal(0, 0.5, gt.shape).astype(np.float32)
    from_numpy = compute_metrics(pred, gt, 0.0, 100.0)
    from_torch = compute_metrics(torch.from_numpy(pred)[None, None], torch.from_numpy(gt)[None], 0.0, 100.0)
    assert from_torch == pytest.approx(from_numpy)


def test_invalid_predictions_and_shapes_are_errors() -> None:
    gt = np.ones((2, 2))
    with pytest.raises(ValueError, match="f7: prediction is not a finite positive depth at 1"):
        compute_metrics(np.array([[1.0, 0.0], [1.0, 1.0]]), gt, 0.0, 100.0, frame="f7")
    with pytest.raises(ValueError, match="finite positive"):
        compute_metrics(np.array([[1.0, np.nan], [1.0, 1.0]]), gt, 0.0, 100.0)
    with pytest.raises(ValueError, match=r"\(2, 3\)"):
        compute_metrics(np.ones((2, 3)), gt, 0.0, 100.0)
    with pytest.raises(ValueError, match="one \\(H, W\\) depth map"):
        compute_metrics(np.ones((2, 1, 2, 2)), np.ones((2, 1, 2, 2)), 0.0, 100.0)


def test_each_dataset_is_scored_on_its_benchmarks_depth_range() -> None:
    """The accumulator of each dataset keeps exactly the pixels its benchmark counts: KITTI and
    the street every depth up to 100 m, the indoor sets 0.2-5 m (VOID's and NYUv2's protocol)."""
    gt = np.array([[0.1, 0.2], [5.0, 90.0]])
    errors = np.array([[1.0, 2.0], [4.0, 8.0]])      # each pixel's error tells it apart
    expected_mae_mm = {"kitti": 3750.0, "synthetic-street": 3750.0,         # all four pixels
                       "void": 3000.0, "nyuv2": 3000.0, "synthetic-room": 3000.0}   # 0.2 and 5.0 m
    assert set(expected_mae_mm) <= set(DATASETS)
    for dataset, mae in expected_mae_mm.items():
        metrics = MetricAccumulator.for_dataset(dataset).add(gt + errors, gt, frame="f")
        assert metrics["MAE"] == pytest.approx(mae), dataset
    with pytest.raises(ValueError, match="known: kitti"):
        MetricAccumulator.for_dataset("kitty")


def test_depth_edges_are_jumps_between_valid_neighbours_not_slopes_or_holes() -> None:
    """A car (10 m) against a wall (30 m) is a boundary; a road sloping 5 % a pixel is not, nor is
    the rim of a hole in the ground truth. `radius` widens the band by whole pixels."""
    gt = np.tile(10.0 * 1.05 ** np.arange(8), (5, 1))      # a smooth slope
    gt[:, 5:] = 30.0                                        # the jump between columns 4 and 5
    gt[0, 1] = 0.0                                          # a hole: not an edge
    assert np.flatnonzero(depth_edge_mask(gt, radius=0).any(axis=0)).tolist() == [4, 5]
    assert np.flatnonzero(depth_edge_mask(gt).all(axis=0)).tolist() == [3, 4, 5, 6]
    assert not depth_edge_mask(gt)[0, 1]                    # holes are never in the mask
    vertical = depth_edge_mask(torch.from_numpy(gt.T.copy())[None], radius=0)
    assert vertical.shape == (8, 5) and np.flatnonzero(vertical.any(axis=1)).tolist() == [4, 5]
    with pytest.raises(ValueError, match="relative_jump > 0"):
        depth_edge_mask(gt, relative_jump=0.0)


def street_frame() -> tuple[np.ndarray, np.ndarray]:
    """An 8x12 frame: 10 m on the left, 30 m from column 6 on (a boundary at columns 5-6), no
    ground truth in the top-left corner (sky); points on rows 3-7 only, one of them, at (5, 2),
    a see-through point with the background's 30 m on the foreground."""
    gt = np.full((8, 12), 10.0, np.float32)
    gt[:, 6:] = 30.0
    gt[0, :2] = 0.0
    sparse = np.zeros_like(gt)
    sparse[3:, ::2] = gt[3:, ::2]
    sparse[5, 2] = 30.0
    return gt, sparse


def test_error_regions_split_at_the_top_point_row_and_boundaries_and_find_wrong_points() -> None:
    gt, sparse = street_frame()
    regions = error_regions(gt, sparse)
    assert set(regions) == set(ERROR_REGIONS)
    valid = gt > 0
    four = sum(regions[name].astype(int) for name in ERROR_REGIONS if name != "wrong_points")
    assert np.array_equal(four, valid.astype(int))                    # a partition of the valid pixels
    above = regions["above_boundary"] | regions["above_elsewhere"]
    assert above[:3][valid[:3]].all() and not above[3:].any()
    boundary = regions["below_boundary"] | regions["above_boundary"]
    assert boundary[:, 5:7].all() and not boundary[:, :4].any() and not boundary[:, 8:].any()
    assert np.argwhere(regions["wrong_points"]).tolist() == [[5, 2]]


def test_error_regions_without_points_and_with_an_evaluation_mask() -> None:
    gt, sparse = street_frame()
    regions = error_regions(torch.from_numpy(gt), torch.zeros(1, 1, 8, 12))
    assert np.array_equal(regions["above_boundary"] | regions["above_elsewhere"], gt > 0)
    assert not regions["wrong_points"].any()
    near = gt < 20.0
    regions = error_regions(gt, sparse, near)
    assert not any(mask[~near].any() for mask in regions.values())


def test_error_regions_refuse_maps_of_different_sizes() -> None:
    gt, sparse = street_frame()
    with pytest.raises(UserInputError, match="sparse depth is 8x11, ground truth 8x12"):
        error_regions(gt, sparse[:, :11])


def step_edge() -> tuple[np.ndarray, np.ndarray]:
    """A 6x8 wall at 10 m on the left, 30 m from column 4 on: `depth_edge_mask` marks columns
    2-5 (the jump between 3 and 4, widened by one pixel). The prediction is 2 m off on those
    columns (+2 and -2 in turn) and 0.1 / 0.3 m off on the interior's left and right halves."""
    gt = np.full((6, 8), 10.0)
    gt[:, 4:] = 30.0
    error = np.where(np.arange(6)[:, None] % 2 == 0, 2.0, -2.0) * np.ones((6, 8))
    error[:, :2], error[:, 6:] = 0.1, 0.3
    return gt + error, gt


def test_region_metrics_split_a_step_edge_into_its_boundary_and_interior() -> None:
    pred, gt = step_edge()
    assert np.flatnonzero(depth_edge_mask(gt).all(axis=0)).tolist() == [2, 3, 4, 5]
    m = region_metrics(pred, gt, *eval_range("kitti"))
    assert set(m) == set(REGION_METRIC_NAMES)
    assert m["MAE_boundary"] == pytest.approx(2000.0) and m["RMSE_boundary"] == pytest.approx(2000.0)
    assert m["MAE_interior"] == pytest.approx(200.0)
    assert m["RMSE_interior"] == pytest.approx(1000 * math.sqrt((0.1**2 + 0.3**2) / 2))
    # The two regions partition the frame's evaluated pixels (24 each).
    whole = compute_metrics(pred, gt, *eval_range("kitti"))
    assert whole["MAE"] == pytest.approx((m["MAE_boundary"] + m["MAE_interior"]) / 2)


def test_region_metrics_leave_out_a_region_without_pixels_and_keep_to_the_range() -> None:
    flat = np.full((4, 4), 3.0)
    assert set(region_metrics(flat + 0.5, flat, 0.0, 100.0)) == {"MAE_interior", "RMSE_interior"}
    pred, gt = step_edge()
    # With a 20 m range the 30 m side is out: only the 10 m side's pixels count, in both regions.
    m = region_metrics(pred, gt, 0.0, 20.0)
    assert m["MAE_interior"] == pytest.approx(100.0) and m["MAE_boundary"] == pytest.approx(2000.0)
    with pytest.raises(UserInputError, match="finite positive"):
        region_metrics(np.zeros_like(gt), gt, 0.0, 100.0)
