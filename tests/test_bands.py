"""Error by distance: band edges per dataset, per-band MAE / RMSE on hand-made frames whose errors
are known band by band, their mean over frames, and the evaluator and `eval` command carrying them."""
from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from chadet_core.data.frame import Frame, FrameId
from chadet_core.errors import UserInputError
from chadet_core.evaluation.bands import band_label, band_metrics, depth_bands, mean_band_metrics
from chadet_core.evaluation.evaluate import evaluate
from chadet_core.evaluation.metrics import EmptyMaskError, eval_mask

STREET = tuple(float(v) for v in range(0, 101, 10))
ROOM = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0)


def test_street_datasets_have_10_m_bands_and_room_datasets_1_m_bands_over_the_eval_range() -> None:
    for name in ("kitti", "kitti-val-selection", "synthetic-street", "street", "outdoor"):
        assert depth_bands(name) == STREET, name
    for name in ("void", "nyuv2", "synthetic-room", "room", "indoor"):
        assert depth_bands(name) == ROOM, name
    with pytest.raises(UserInputError, match="no depth bands for 'moon'"):
        depth_bands("moon")


#: One row of ground truth (m): two pixels in 0-10, three in 10-20, one on 20 (so in 20-30), one on
#: 100 (the closed top of 90-100), one invalid (0) and one beyond the range (120).
RAMP_GT = np.array([[2.0, 9.5, 10.0, 15.0, 19.99, 20.0, 100.0, 0.0, 120.0]])
#: The prediction's error (m) at each pixel: large where nothing is evaluated.
RAMP_ERROR = np.array([[1.0, -1.0, 2.0, -4.0, 2.0, 0.5, -3.0, 50.0, 50.0]])


def test_each_band_scores_exactly_its_pixels_and_the_top_band_is_closed() -> None:
    bands = band_metrics(RAMP_GT + RAMP_ERROR, RAMP_GT, 0.0, 100.0, STREET)
    assert [b["band"] for b in bands] == [[lo, hi] for lo, hi in zip(STREET[:-1], STREET[1:])]
    assert [b["pixels"] for b in bands] == [2, 3, 1, 0, 0, 0, 0, 0, 0, 1]
    first, second, third, top = bands[0], bands[1], bands[2], bands[-1]
    assert first["MAE"] == pytest.approx(1000.0) and first["RMSE"] == pytest.approx(1000.0)
    assert second["MAE"] == pytest.approx(8000.0 / 3)                       # 10 m lies in 10-20, not 0-10
    assert second["RMSE"] == pytest.approx(1000 * math.sqrt((4 + 16 + 4) / 3))
    assert third["MAE"] == pytest.approx(500.0) and third["RMSE"] == pytest.approx(500.0)
    assert top["MAE"] == pytest.approx(3000.0) and top["RMSE"] == pytest.approx(3000.0)    # 100 m is scored
    for empty in bands[3:-1]:
        assert empty == {"band": empty["band"], "pixels": 0}                 # no MAE / RMSE keys


def test_a_ramp_with_a_known_offset_per_band() -> None:
    gt = np.linspace(0.25, 4.75, 19)[None, :].repeat(2, axis=0)              # 0.25 m steps: 1 m opens 1-2
    offset = np.floor(gt) * 0.1 + 0.05                                       # band k: (0.1 k + 0.05) m too far
    bands = band_metrics(gt + offset, gt, 0.2, 5.0, ROOM)
    for k, band in enumerate(bands):
        assert band["band"] == [float(k), float(k + 1)]
        assert band["pixels"] == 2 * int(((gt[0] >= k) & (gt[0] < k + 1)).sum())
        assert band["MAE"] == pytest.approx(100 * k + 50) and band["RMSE"] == pytest.approx(100 * k + 50)


def test_bands_partition_the_evaluated_pixels_and_torch_scores_like_numpy() -> None:
    rng = np.random.default_rng(0)
    gt = rng.uniform(0.0, 6.0, (12, 16))
    gt[0, :4] = 0.0
    pred = gt + rng.normal(0, 0.2, gt.shape) ** 2 + 0.01
    bands = band_metrics(pred, gt, 0.2, 5.0, ROOM)
    assert sum(b["pixels"] for b in bands) == int(eval_mask(gt, 0.2, 5.0).sum())
    pooled_sq = sum(b["pixels"] * b["RMSE"] ** 2 for b in bands) / sum(b["pixels"] for b in bands)
    mask = eval_mask(gt, 0.2, 5.0)
    assert math.sqrt(pooled_sq) == pytest.approx(1000 * np.sqrt(np.mean((pred - gt)[mask] ** 2)))
    as_torch = band_metrics(torch.from_numpy(pred)[None, None], torch.from_numpy(gt)[None], 0.2, 5.0, ROOM)
    for t, n in zip(as_torch, bands, strict=True):
        assert t["band"] == n["band"] and t["pixels"] == n["pixels"]
        assert (t.get("MAE"), t.get("RMSE")) == pytest.approx((n.get("MAE"), n.get("RMSE")))


def test_a_bad_prediction_or_bad_edges_is_refused() -> None:
    gt = np.array([[5.0, 15.0, 0.0]])
    pred = np.array([[5.0, np.nan, np.nan]])                 # NaN on an evaluated pixel (and an invalid one)
    with pytest.raises(UserInputError, match="not a finite positive depth at 1 evaluated pixels"):
        band_metrics(pred, gt, 0.0, 100.0, STREET, frame="f7")
    pred[0, 1] = 15.0
    assert band_metrics(pred, gt, 0.0, 100.0, STREET)[1]["pixels"] == 1      # NaN off the mask is fine
    with pytest.raises(UserInputError, match="prediction is"):
        band_metrics(pred[:, :2], gt, 0.0, 100.0, STREET)
    with pytest.raises(EmptyMaskError):
        band_metrics(pred, np.zeros_like(gt), 0.0, 100.0, STREET)
    for edges, message in (((0.0, 10.0, 10.0), "strictly increasing"), ((10.0, 0.0), "strictly increasing"),
                           ((5.0,), "at least two"), ((), "at least two"), ((-1.0, 10.0), ">= 0"),
                           ((0.0, float("nan")), "finite"), ((0.0, float("inf")), "finite"),
                           (("a", "b"), "numbers")):
        with pytest.raises(UserInputError, match=message):
            band_metrics(pred, gt, 0.0, 100.0, edges)


def test_the_mean_is_per_image_over_the_frames_with_pixels_in_the_band() -> None:
    edges = (0.0, 10.0, 20.0, 30.0)
    a = band_metrics(np.array([[3.0, 0.0]]), np.array([[2.0, 0.0]]), 0.0, 100.0, edges)       # 1 pixel, 1 m off
    b = band_metrics(np.array([[2.0, 2.0, 2.0, 14.0]]), np.array([[2.0, 2.0, 2.0, 12.0]]), 0.0, 100.0, edges)
    means = mean_band_metrics([a, b])
    assert means[0] == {"band": [0.0, 10.0], "frames": 2, "pixels": 4, "MAE": pytest.approx(500.0),
                        "RMSE": pytest.approx(500.0)}                      # pooling the 4 pixels: 250
    assert means[1] == {"band": [10.0, 20.0], "frames": 1, "pixels": 1, "MAE": pytest.approx(2000.0),
                        "RMSE": pytest.approx(2000.0)}                     # frame a has none there
    assert means[2] == {"band": [20.0, 30.0], "frames": 0, "pixels": 0}
    assert mean_band_metrics([]) == []
    other = band_metrics(np.array([[3.0]]), np.array([[2.0]]), 0.0, 100.0, (0.0, 5.0, 30.0))
    with pytest.raises(UserInputError, match="other depth bands"):
        mean_band_metrics([a, other])
    assert band_label([0.0, 10.0]) == "0-10 m" and band_label([0.5, 1.0]) == "0.5-1 m"


def _two_band_frame(seed: int, index: int, far: float) -> Frame:
    """A 4x6 street frame of world `seed`: 5 m on the left half, `far` m on the right."""
    gt = np.full((4, 6), 5.0, np.float32)
    gt[:, 3:] = far
    return Frame(rgb=np.zeros((4, 6, 3), np.uint8), sparse_depth=gt.copy(), K=np.eye(3),
                 id=FrameId("synthetic-street", f"seed{seed}", f"{index:010d}"), gt_depth=gt)


class BandOffsetPredictor:
    """Stands in for `Predictor`: the ground truth `near` m off below 10 m and `far` m off beyond."""

    name = "band offsets"

    def __init__(self, near: float, far: float) -> None:
        self.near, self.far = near, far

    def predict(self, frame: Frame) -> SimpleNamespace:
        gt = frame.gt_depth
        return SimpleNamespace(depth=gt + np.where(gt < 10, self.near, self.far), latency_s=0.001)


def test_evaluate_reports_each_frames_bands_and_their_mean() -> None:
    frames = [_two_band_frame(1, 0, 25.0), _two_band_frame(1, 1, 95.0), _two_band_frame(2, 0, 25.0)]
    predictor = BandOffsetPredictor(near=0.5, far=-2.0)
    report = evaluate(predictor, frames, "synthetic-street", params=0)
    edges = depth_bands("synthetic-street")
    direct = [band_metrics(predictor.predict(f).depth, f.gt_depth, 0.0, 100.0, edges) for f in frames]
    assert [f["bands"] for f in report.per_frame] == direct
    assert report.bands == mean_band_metrics(direct)
    by_band = {tuple(b["band"]): b for b in report.bands}
    assert by_band[(0.0, 10.0)] == {"band": [0.0, 10.0], "frames": 3, "pixels": 36, "MAE": pytest.approx(500.0),
                                    "RMSE": pytest.approx(500.0)}
    assert by_band[(20.0, 30.0)]["frames"] == 2 and by_band[(20.0, 30.0)]["RMSE"] == pytest.approx(2000.0)
    assert by_band[(90.0, 100.0)]["frames"] == 1 and by_band[(90.0, 100.0)]["pixels"] == 12
    assert by_band[(10.0, 20.0)] == {"band": [10.0, 20.0], "frames": 0, "pixels": 0}
    # The other metrics are untouched and the report still goes to JSON.
    assert report.metrics["MAE"] == pytest.approx(1250.0)
    assert json.loads(json.dumps(report.to_dict()))["bands"] == report.bands


def test_eval_prints_a_table_by_depth_band_and_writes_the_bands(tmp_path) -> None:
    from typer.testing import CliRunner

    from chadet_viz.cli import app

    out = tmp_path / "eval.json"
    result = CliRunner().invoke(app, ["eval", "--dataset", "synthetic-room", "--seeds", "1000005", "--frames-per-seed",
                                      "1", "--ckpt", "nearest", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "by depth band" in result.output and "nearest RMSE mm" in result.output
    assert all(f"{k}-{k + 1} m" in result.output for k in range(5))
    report = json.loads(out.read_text())["reports"][0]
    assert [b["band"] for b in report["bands"]] == [[float(k), float(k + 1)] for k in range(5)]
    assert report["bands"] == mean_band_metrics([f["bands"] for f in report["per_frame"]])
    scored = [b for b in report["bands"] if b["frames"]]
    assert scored and all(b["RMSE"] >= b["MAE"] > 0 for b in scored)
    assert sum(b["pixels"] for b in report["bands"]) > 0
