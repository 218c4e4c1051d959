"""Classical completion baselines: exactness where it is defined, density, call signature."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from chadet_core.baselines import (
    BASELINES,
    MorphologicalParams,
    complete_morphological,
    fill_nearest,
    interpolate_linear,
    make_baseline,
)


def _street_scene() -> tuple[np.ndarray, np.ndarray]:
    """KITTI-like 352x1216 ground truth (road, facade, a car) and a 56-line LiDAR pattern on it."""
    rng = np.random.default_rng(0)
    h, w = 352, 1216
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    gt = 30.0 + 10.0 * u / w
    road = v > 190
    gt[road] = np.minimum(gt[road], 721 * 1.65 / (v[road] - 176))
    car = (u > 400) & (u < 600) & (v > 150) & (v < 260)
    gt[car] = 8.0
    sparse = np.zeros((h, w), np.float32)
    for row in np.linspace(110, h - 1, 56).astype(int):
        cols = np.nonzero(rng.random(w) < 0.3)[0]
        rows = np.clip(row + np.round(2 * np.sin(cols / 200)).astype(int), 0, h - 1)  # curved scan lines
        sparse[rows, cols] = gt[rows, cols]
    return gt.astype(np.float32), sparse


def _room_sparse(count: int = 1500) -> np.ndarray:
    """640x480 indoor pattern: `count` scattered points on a wall and a box."""
    rng = np.random.default_rng(1)
    gt = np.full((480, 640), 4.0, np.float32)
    gt[180:380, 200:350] = 1.5
    sparse = np.zeros_like(gt)
    idx = rng.choice(gt.size, count, replace=False)
    sparse.flat[idx] = gt.flat[idx]
    return sparse


def test_nearest_keeps_points_and_splits_two_points_at_the_bisector() -> None:
    sparse = np.zeros((5, 10), np.float32)
    sparse[2, 0], sparse[2, 9] = 1.0, 3.0
    out = fill_nearest(sparse)
    assert (out[:, :5] == 1.0).all() and (out[:, 5:] == 3.0).all()
    _, street = _street_scene()
    known = street > 0
    assert np.array_equal(fill_nearest(street)[known], street[known])


def test_linear_reproduces_a_planar_depth_field_inside_the_hull() -> None:
    rng = np.random.default_rng(2)
    h, w = 60, 80
    v, u = np.mgrid[0:h, 0:w]
    plane = (0.02 * u + 0.05 * v + 3.0).astype(np.float32)
    sparse = np.zeros_like(plane)
    pts = np.stack([rng.integers(5, w - 5, 200), rng.integers(5, h - 5, 200)], axis=1)
    sparse[pts[:, 1], pts[:, 0]] = plane[pts[:, 1], pts[:, 0]]
    hull = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(hull, cv2.convexHull(pts.astype(np.int32)), 1)
    inside = cv2.erode(hull, np.ones((3, 3), np.uint8)).astype(bool)  # stay off the hull's edge pixels
    out = interpolate_linear(sparse)
    np.testing.assert_allclose(out[inside], plane[inside], atol=1e-4)
    assert (out > 0).all()  # outside the hull: nearest fill


def test_linear_falls_back_to_nearest_when_points_are_collinear() -> None:
    sparse = np.zeros((6, 8), np.float32)
    sparse[3, [1, 4, 6]] = [1.0, 2.0, 3.0]
    np.testing.assert_array_equal(interpolate_linear(sparse), fill_nearest(sparse))


def test_linear_on_lidar_lines_is_dense_and_keeps_points() -> None:
    # Scan lines make long runs of collinear points, the degenerate case for triangulation.
    _, sparse = _street_scene()
    out = interpolate_linear(sparse)
    known = sparse > 0
    assert (out > 0).all() and np.isfinite(out).all()
    np.testing.assert_allclose(out[known], sparse[known], atol=1e-4)


def test_morphological_is_dense_and_keeps_points_close_on_lidar_pattern() -> None:
    gt, sparse = _street_scene()
    out = complete_morphological(sparse, MorphologicalParams.for_dataset("kitti"))
    known = sparse > 0
    assert out.shape == sparse.shape and out.dtype == np.float32
    assert (out > 0).all() and np.isfinite(out).all()
    err = np.abs(out[known] - sparse[known])
    assert np.median(err) < 0.05 and np.percentile(err, 90) < 0.5
    # Beyond the points, it should beat nearest fill on this piecewise-smooth scene.
    assert np.abs(out - gt).mean() < np.abs(fill_nearest(sparse) - gt).mean()


def test_morphological_indoor_preset_is_dense_with_1500_points() -> None:
    sparse = _room_sparse()
    out = complete_morphological(sparse, MorphologicalParams.for_dataset("void"))
    known = sparse > 0
    assert (out > 0).all() and np.isfinite(out).all()
    assert np.median(np.abs(out[known] - sparse[known])) < 0.01


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_baselines_take_the_network_signature(name: str) -> None:
    baseline = make_baseline(name, dataset="void")
    sparse = torch.from_numpy(np.stack([_room_sparse(300), _room_sparse(600)])).unsqueeze(1).double()
    out = baseline(torch.rand(2, 3, 480, 640), sparse, torch.eye(3).expand(2, 3, 3))
    assert out.shape == (2, 1, 480, 640) and out.dtype == torch.float64
    assert (out > 0).all()
    known = sparse > 0
    assert (out[known] - sparse[known]).abs().median() < 0.01


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_empty_sparse_map_is_an_error(name: str) -> None:
    sparse = torch.zeros(2, 1, 8, 8)
    sparse[0, 0, 3, 3] = 2.0
    with pytest.raises(ValueError, match="batch item 1: sparse depth is empty"):
        make_baseline(name)(torch.zeros(2, 3, 8, 8), sparse, torch.eye(3).expand(2, 3, 3))


def test_registry_and_parameters_are_checked() -> None:
    assert set(BASELINES) == {"nearest", "linear", "morphological", "pullpush"}
    with pytest.raises(ValueError, match="valid names: nearest, linear, morphological, pullpush"):
        make_baseline("bicubic")
    for name in BASELINES:
        with pytest.raises(ValueError, match="known: kitti"):
            make_baseline(name, dataset="mars")
    with pytest.raises(ValueError, match="median"):
        MorphologicalParams(median=7)
    assert make_baseline("morphological", dataset="nyuv2").params == MorphologicalParams.for_dataset("void")


def test_pullpush_baseline_is_the_networks_prior_for_the_domain() -> None:
    from chadet_core.model import ChadetConfig
    from chadet_core.model.sparse_to_dense import pull_push

    rng = np.random.default_rng(0)
    sparse = np.where(rng.random((48, 64)) < 0.05, rng.uniform(1.0, 9.0, (48, 64)), 0).astype(np.float32)
    for dataset, domain in (("kitti", "outdoor"), ("synthetic-room", "indoor")):
        baseline = make_baseline("pullpush", dataset)
        cfg = ChadetConfig.for_domain(domain)
        assert (baseline.confidence, baseline.planes) == (cfg.pull_push_confidence, cfg.pull_push_planes)
        dense = baseline.complete(sparse)
        expected = pull_push(torch.from_numpy(sparse)[None, None], cfg.pull_push_confidence, cfg.pull_push_planes)
        assert np.array_equal(dense, expected[0, 0].numpy())
        assert (dense > 0).all() and np.allclose(dense[sparse > 0], sparse[sparse > 0], atol=1e-4)
    assert make_baseline("pullpush", "nyuv2").planes and not make_baseline("pullpush", "kitti").planes
