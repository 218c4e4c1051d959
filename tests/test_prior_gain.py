"""benchmarks/prior_gain.py: where the held-out error sits (`region_masks`, `metrics_mm`'s regions)."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "prior_gain.py"
spec = importlib.util.spec_from_file_location("prior_gain", SCRIPT)
prior_gain = importlib.util.module_from_spec(spec)
sys.modules["prior_gain"] = prior_gain
spec.loader.exec_module(prior_gain)


def street_frame() -> tuple[torch.Tensor, torch.Tensor]:
    """One 8x12 frame: 10 m on the left, 30 m from column 6 on (a boundary at columns 5-6), no
    ground truth in the top-left corner (sky); points on rows 3-7 only, one of them, at (5, 2),
    a see-through point with the background's 30 m on the foreground."""
    gt = torch.full((1, 1, 8, 12), 10.0)
    gt[..., 6:] = 30.0
    gt[..., 0, :2] = 0.0
    sparse = torch.zeros_like(gt)
    sparse[..., 3:, ::2] = gt[..., 3:, ::2]
    sparse[..., 5, 2] = 30.0
    return sparse, gt


def masks_of(sparse: torch.Tensor, gt: torch.Tensor) -> dict[str, torch.Tensor]:
    edge = torch.from_numpy(prior_gain.depth_edge_mask(gt[0]))[None, None]
    return prior_gain.region_masks(sparse, gt, edge)


def test_regions_split_at_the_top_point_row_and_the_boundary_and_find_the_wrong_point() -> None:
    sparse, gt = street_frame()
    masks = masks_of(sparse, gt)
    valid = gt > 0
    four = [masks[name] for name in prior_gain.REGIONS if name != "wrong_points"]
    assert torch.equal(sum(m.int() for m in four), valid.int())          # a partition of the valid pixels
    above = masks["above_boundary"] | masks["above_elsewhere"]
    assert above[..., :3, :][valid[..., :3, :]].all() and not above[..., 3:, :].any()
    boundary = masks["below_boundary"] | masks["above_boundary"]
    assert boundary[..., 5:7].all() and not boundary[..., :4].any() and not boundary[..., 8:].any()
    assert masks["wrong_points"].nonzero().tolist() == [[0, 0, 5, 2]]


def test_a_frame_without_points_is_all_above() -> None:
    _, gt = street_frame()
    masks = masks_of(torch.zeros_like(gt), gt)
    assert torch.equal(masks["above_boundary"] | masks["above_elsewhere"], gt > 0)
    assert not masks["wrong_points"].any()


class Offset(nn.Module):
    """Outputs the ground truth, `error` metres off at one pixel."""

    def __init__(self, gt: torch.Tensor, pixel: tuple[int, int], error: float) -> None:
        super().__init__()
        self.depth = gt.clone()
        self.depth[..., pixel[0], pixel[1]] += error

    def forward(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        return self.depth


def test_metrics_put_all_of_one_pixels_error_in_its_regions() -> None:
    sparse, gt = street_frame()
    data = (torch.zeros(1, 3, 8, 12), sparse, torch.eye(3)[None], gt)
    scores = prior_gain.metrics_mm(Offset(gt, (5, 2), -20.0), data)
    regions = scores["regions"]
    assert regions["wrong_points"]["RMSE"] == 20000.0
    assert regions["wrong_points"]["squared_error_share"] == 1.0
    assert regions["below_elsewhere"]["squared_error_share"] == 1.0
    assert regions["below_boundary"]["RMSE"] == 0.0
    assert abs(sum(regions[n]["pixel_share"] for n in prior_gain.REGIONS[:4]) - 1.0) < 1e-6
    assert scores["RMSE"] == pytest.approx(20000.0 / int((gt > 0).sum()) ** 0.5, rel=1e-6)
