"""benchmarks/prior_gain.py: its networks, and where the held-out error sits (`metrics_mm`'s regions)."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

from chadet_core.evaluation.metrics import ERROR_REGIONS
from chadet_core.model import Chadet, ChadetConfig

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "prior_gain.py"
spec = importlib.util.spec_from_file_location("prior_gain", SCRIPT)
prior_gain = importlib.util.module_from_spec(spec)
sys.modules["prior_gain"] = prior_gain
spec.loader.exec_module(prior_gain)


class Fixed(nn.Module):
    """Outputs the same depth maps whatever the input."""

    def __init__(self, depth: torch.Tensor) -> None:
        super().__init__()
        self.depth = depth

    def forward(self, image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        return self.depth


def test_metrics_put_all_of_one_pixels_error_in_its_regions() -> None:
    """Two 8x12 frames, 10 m left of column 6 and 30 m right of it, points on rows 3-7; the second
    frame's point at (5, 2) sees through to the background. The network is 20 m off there only."""
    gt = torch.full((2, 1, 8, 12), 10.0)
    gt[..., 6:] = 30.0
    sparse = torch.zeros_like(gt)
    sparse[..., 3:, ::2] = gt[..., 3:, ::2]
    sparse[1, 0, 5, 2] = 30.0
    data = (torch.zeros(2, 3, 8, 12), sparse, torch.eye(3).expand(2, 3, 3), gt)
    depth = gt.clone()
    depth[1, 0, 5, 2] -= 20.0
    assert prior_gain.metrics_mm(Fixed(gt), data)["RMSE"] == 0.0
    scores = prior_gain.metrics_mm(Fixed(depth), data)
    regions = scores["regions"]
    assert set(regions) == set(ERROR_REGIONS)
    assert regions["wrong_points"]["RMSE"] == 20000.0
    assert regions["wrong_points"]["squared_error_share"] == 1.0
    assert regions["below_elsewhere"]["squared_error_share"] == 1.0
    assert regions["below_boundary"]["RMSE"] == 0.0 and regions["above_elsewhere"]["RMSE"] == 0.0
    assert sum(regions[n]["pixel_share"] for n in ERROR_REGIONS[:4]) == pytest.approx(1.0)
    # rows 0-2 are above the points; columns 4-7 are the boundary (a pixel either side of the jump)
    assert regions["above_elsewhere"]["pixel_share"] == pytest.approx(3 / 8 * 8 / 12)
    assert scores["RMSE"] == pytest.approx(20000.0 / (2 * 96) ** 0.5, rel=1e-6)
    assert scores["boundary_RMSE"] == 0.0


def test_the_benchmark_sets_the_shipped_network_against_two_unets() -> None:
    assert list(prior_gain.NETWORKS) == ["chadet", "unet", "unet-same-time"]
    for domain in ("outdoor", "indoor"):
        config = ChadetConfig.for_domain(domain)
        net = prior_gain.NETWORKS["chadet"](config)
        assert isinstance(net, Chadet) and net.config == config
    config = ChadetConfig.for_domain("outdoor")
    params = {name: sum(p.numel() for p in build(config).parameters()) for name, build in prior_gain.NETWORKS.items()}
    assert params["unet"] == pytest.approx(params["chadet"], rel=0.05)     # the U-Net of CHADET's size
    assert params["unet-same-time"] < params["unet"]
